# The paper's illustration (section IV, Fig. 4): gain over-, time constant under-estimated.
scenario: example
description: "Model 5·e^-10s/(42s+1), plant 6.5·e^-10s/(30s+1); unit square-wave setpoint"
scan_period_s: 1.0
duration_s: 1500
seed: 1
loop:
  tag: TIC100
  model: {type: fopdt, k: 5.0, tau_s: 42.0, theta_s: 10.0}
  dmc: {p: 100, m: 10, move_suppression: 1.0, output_weight: 1.0}
  sp_init: 0.0
  out_init: 0.0
plant:
  model: {type: fopdt, k: 6.5, tau_s: 30.0, theta_s: 10.0}
setpoints:
  - {t_s: 50, sp: 1.0}
  - {t_s: 350, sp: 0.0}
  - {t_s: 650, sp: 1.0}
  - {t_s: 950, sp: 0.0}
  - {t_s: 1250, sp: 1.0}
paper: {a: 0.626, b: 0.635, figure: "Fig. 4"}
