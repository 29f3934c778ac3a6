# Why: a valve with a dead zone around its rest position (|Δu| < 0.3 moves nothing): small moves
# are lost, so the plant looks slower and weaker than it is to the first slopes, while the model
# of the linear part is right.
scenario: input_dead_band
description: "Plant 1.3·e^-6s/(25s+1) behind a ±0.3 input dead zone; model 1·e^-6s/(25s+1)"
scan_period_s: 1.0
duration_s: 1500
seed: 17
loop:
  tag: FIC250
  model: {type: fopdt, k: 1.0, tau_s: 25.0, theta_s: 6.0}
  dmc: {p: 80, m: 8, move_suppression: 1.0}
plant:
  model: {type: fopdt, k: 1.3, tau_s: 25.0, theta_s: 6.0}
  input_nonlinearity:
    points: [[-20.0, -19.7], [-0.3, 0.0], [0.3, 0.0], [20.0, 19.7]]
setpoints:
  - {t_s: 50, sp: 1.0}
  - {t_s: 350, sp: 0.0}
  - {t_s: 650, sp: 1.0}
  - {t_s: 950, sp: 0.0}
  - {t_s: 1250, sp: 1.0}
