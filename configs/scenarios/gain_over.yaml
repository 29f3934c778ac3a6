# Model gain over-estimated 2x (sluggish loop)
scenario: gain_over
description: "Model gain over-estimated 2x (sluggish loop)"
scan_period_s: 1.0
duration_s: 2000
seed: 7
loop:
  tag: TIC200
  model: {type: fopdt, k: 3.0, tau_s: 40.0, theta_s: 10.0}
  dmc: {p: 100, m: 10, move_suppression: 1.0}
plant:
  model: {type: fopdt, k: 1.5, tau_s: 40.0, theta_s: 10.0}
setpoints:
  - {t_s: 50, sp: 1.0}
  - {t_s: 450, sp: 0.0}
  - {t_s: 850, sp: 1.0}
  - {t_s: 1250, sp: 0.0}
  - {t_s: 1650, sp: 1.0}
