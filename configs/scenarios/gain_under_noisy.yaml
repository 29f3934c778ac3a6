# Model gain under-estimated by 40 %, with noise
scenario: gain_under_noisy
description: "Model gain under-estimated by 40 %, with noise"
scan_period_s: 1.0
duration_s: 2000
seed: 7
loop:
  tag: TIC200
  model: {type: fopdt, k: 1.0, tau_s: 40.0, theta_s: 10.0}
  dmc: {p: 100, m: 10, move_suppression: 1.0}
plant:
  model: {type: fopdt, k: 1.4, tau_s: 40.0, theta_s: 10.0}
  measurement_noise_std: 0.005
  actuator_noise_std: 0.005
setpoints:
  - {t_s: 50, sp: 1.0}
  - {t_s: 450, sp: 0.0}
  - {t_s: 850, sp: 1.0}
  - {t_s: 1250, sp: 0.0}
  - {t_s: 1650, sp: 1.0}
