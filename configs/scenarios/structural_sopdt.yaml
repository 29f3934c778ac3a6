# Structural mismatch: a second-order plant behind a first-order-plus-dead-time model
scenario: structural_sopdt
description: "Structural mismatch: a second-order plant behind a first-order-plus-dead-time model"
scan_period_s: 1.0
duration_s: 2000
seed: 7
loop:
  tag: TIC200
  model: {type: fopdt, k: 2.0, tau_s: 50.0, theta_s: 15.0}
  dmc: {p: 100, m: 10, move_suppression: 1.0}
plant:
  model: {type: sopdt, k: 2.0, tau_s: 25.0, theta_s: 5.0}
setpoints:
  - {t_s: 50, sp: 1.0}
  - {t_s: 450, sp: 0.0}
  - {t_s: 850, sp: 1.0}
  - {t_s: 1250, sp: 0.0}
  - {t_s: 1650, sp: 1.0}
