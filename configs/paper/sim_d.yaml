# Paper section V.D (Fig. 9): a stirring process; gain, time constant and dead time all off.
# The model's settling time is ~300 s, so the setpoint interval is 400 s.
scenario: sim_d
description: "Model 0.88·e^-40s/(57s+1), plant 1.056·e^-30s/(51s+1)"
scan_period_s: 1.0
duration_s: 2000
seed: 1
loop:
  tag: XIC104
  model: {type: fopdt, k: 0.88, tau_s: 57.0, theta_s: 40.0}
  dmc: {p: 100, m: 10, move_suppression: 1.0, output_weight: 1.0}
plant:
  model: {type: fopdt, k: 1.056, tau_s: 51.0, theta_s: 30.0}
setpoints:
  - {t_s: 50, sp: 1.0}
  - {t_s: 450, sp: 0.0}
  - {t_s: 850, sp: 1.0}
  - {t_s: 1250, sp: 0.0}
  - {t_s: 1650, sp: 1.0}
paper: {a: 0.7396, b: 1.0, n: 9, figure: "Fig. 9"}
