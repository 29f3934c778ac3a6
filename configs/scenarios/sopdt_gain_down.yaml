# Why: the same structural mismatch with the plant's gain lower than the model's: a sluggish
# loop whose slopes say "speed up" while the second-order lag says "careful".
scenario: sopdt_gain_down
description: "Structural: SOPDT plant 1.2·e^-4s/(20s+1)² behind FOPDT model 2·e^-8s/(40s+1)"
scan_period_s: 1.0
duration_s: 2000
seed: 12
loop:
  tag: TIC211
  model: {type: fopdt, k: 2.0, tau_s: 40.0, theta_s: 8.0}
  dmc: {p: 100, m: 10, move_suppression: 1.0}
plant:
  model: {type: sopdt, k: 1.2, tau_s: 20.0, theta_s: 4.0}
setpoints:
  - {t_s: 50, sp: 1.0}
  - {t_s: 450, sp: 0.0}
  - {t_s: 850, sp: 1.0}
  - {t_s: 1250, sp: 0.0}
  - {t_s: 1650, sp: 1.0}
