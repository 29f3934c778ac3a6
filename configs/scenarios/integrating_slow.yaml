# Why: an integrating-like, very slow plant (τ = 1000 s: within a transient it is a ramp) behind
# a model with a tenth of its time constant. Its initial slope matches the model's nearly, but it
# never levels off inside the window: the gain and the time constant cannot be told apart.
scenario: integrating_slow
description: "Integrating-like plant 10·e^-5s/(1000s+1) behind model 1·e^-5s/(100s+1)"
scan_period_s: 1.0
duration_s: 4000
seed: 16
loop:
  tag: LIC240
  model: {type: fopdt, k: 1.0, tau_s: 100.0, theta_s: 5.0}
  dmc: {p: 150, m: 10, move_suppression: 1.0}
plant:
  model: {type: fopdt, k: 10.0, tau_s: 1000.0, theta_s: 5.0}
setpoints:
  - {t_s: 50, sp: 1.0}
  - {t_s: 850, sp: 0.0}
  - {t_s: 1650, sp: 1.0}
  - {t_s: 2450, sp: 0.0}
  - {t_s: 3250, sp: 1.0}
