# Model dead time over-estimated (the plant leads by 12 s)
scenario: dead_time_over
description: "Model dead time over-estimated (the plant leads by 12 s)"
scan_period_s: 1.0
duration_s: 2000
seed: 7
loop:
  tag: TIC200
  model: {type: fopdt, k: 1.0, tau_s: 40.0, theta_s: 20.0}
  dmc: {p: 100, m: 10, move_suppression: 1.0}
plant:
  model: {type: fopdt, k: 1.0, tau_s: 40.0, theta_s: 8.0}
setpoints:
  - {t_s: 50, sp: 1.0}
  - {t_s: 450, sp: 0.0}
  - {t_s: 850, sp: 1.0}
  - {t_s: 1250, sp: 0.0}
  - {t_s: 1650, sp: 1.0}
