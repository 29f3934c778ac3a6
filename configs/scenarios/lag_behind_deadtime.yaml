# Why: a lag-dominant plant behind a dead-time-dominant model. The plant responds early (its
# onset leads) but slowly; n and a see the onset and the first slope, not the long lag.
scenario: lag_behind_deadtime
description: "Lag-dominant plant 1·e^-3s/(60s+1) behind dead-time-dominant model 1·e^-20s/(15s+1)"
scan_period_s: 1.0
duration_s: 2000
seed: 13
loop:
  tag: FIC220
  model: {type: fopdt, k: 1.0, tau_s: 15.0, theta_s: 20.0}
  dmc: {p: 100, m: 10, move_suppression: 1.0}
plant:
  model: {type: fopdt, k: 1.0, tau_s: 60.0, theta_s: 3.0}
setpoints:
  - {t_s: 50, sp: 1.0}
  - {t_s: 450, sp: 0.0}
  - {t_s: 850, sp: 1.0}
  - {t_s: 1250, sp: 0.0}
  - {t_s: 1650, sp: 1.0}
