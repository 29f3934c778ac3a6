# Paper section V.A (Fig. 6): severe mismatch, plain DMC unstable at the reference tuning.
# The paper adds noise to u and y and an unmeasured output disturbance at t = 600 s without
# giving sizes; these are ours.
scenario: sim_a
description: "Model 2·e^-10s/(60s+1), plant 2.8·e^-10s/(36s+1); noise on u and y; output step at 600 s"
scan_period_s: 1.0
duration_s: 1500
seed: 1
loop:
  tag: FIC101
  model: {type: fopdt, k: 2.0, tau_s: 60.0, theta_s: 10.0}
  dmc: {p: 100, m: 10, move_suppression: 1.0, output_weight: 1.0}
plant:
  model: {type: fopdt, k: 2.8, tau_s: 36.0, theta_s: 10.0}
  measurement_noise_std: 0.005
  actuator_noise_std: 0.005
  disturbances:
    - {type: step, t_s: 600, magnitude: 0.2}
setpoints:
  - {t_s: 50, sp: 1.0}
  - {t_s: 350, sp: 0.0}
  - {t_s: 650, sp: 1.0}
  - {t_s: 950, sp: 0.0}
  - {t_s: 1250, sp: 1.0}
paper: {a: 0.31, b: 0.56, figure: "Fig. 6"}
