# Why: the structural mismatch of structural_sopdt under measurement and actuator noise: noise
# must neither make a peak nor make the predictive check trust a model it should not.
scenario: sopdt_noisy
description: "Structural: SOPDT plant behind FOPDT model, measurement noise 0.01, actuator noise 0.01"
scan_period_s: 1.0
duration_s: 2000
seed: 18
loop:
  tag: TIC260
  model: {type: fopdt, k: 2.0, tau_s: 50.0, theta_s: 15.0}
  dmc: {p: 100, m: 10, move_suppression: 1.0}
plant:
  model: {type: sopdt, k: 2.0, tau_s: 25.0, theta_s: 5.0}
  measurement_noise_std: 0.01
  actuator_noise_std: 0.01
setpoints:
  - {t_s: 50, sp: 1.0}
  - {t_s: 450, sp: 0.0}
  - {t_s: 850, sp: 1.0}
  - {t_s: 1250, sp: 0.0}
  - {t_s: 1650, sp: 1.0}
