# Why: the commonest structural mismatch — a second-order plant identified as FOPDT — with the
# plant's gain also higher than the model's. The initial slopes (what a measures) under-read the
# second-order plant, so the slope ratio and the loop's overshoot can disagree.
scenario: sopdt_gain_up
description: "Structural: SOPDT plant 1.5·e^-4s/(20s+1)² behind FOPDT model 1·e^-8s/(40s+1)"
scan_period_s: 1.0
duration_s: 2000
seed: 11
loop:
  tag: TIC210
  model: {type: fopdt, k: 1.0, tau_s: 40.0, theta_s: 8.0}
  dmc: {p: 100, m: 10, move_suppression: 1.0}
plant:
  model: {type: sopdt, k: 1.5, tau_s: 20.0, theta_s: 4.0}
setpoints:
  - {t_s: 50, sp: 1.0}
  - {t_s: 450, sp: 0.0}
  - {t_s: 850, sp: 1.0}
  - {t_s: 1250, sp: 0.0}
  - {t_s: 1650, sp: 1.0}
