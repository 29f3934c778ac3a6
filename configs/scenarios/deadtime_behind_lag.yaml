# Why: the reverse — a dead-time-dominant plant behind a lag-dominant model. The plant lags the
# model (a dead-time shift cannot help) and then rises steeply.
scenario: deadtime_behind_lag
description: "Dead-time-dominant plant 1·e^-14s/(20s+1) behind lag-dominant model 1·e^-6s/(40s+1)"
scan_period_s: 1.0
duration_s: 2000
seed: 14
loop:
  tag: FIC221
  model: {type: fopdt, k: 1.0, tau_s: 40.0, theta_s: 6.0}
  dmc: {p: 100, m: 10, move_suppression: 3.0}
plant:
  model: {type: fopdt, k: 1.0, tau_s: 20.0, theta_s: 14.0}
setpoints:
  - {t_s: 50, sp: 1.0}
  - {t_s: 450, sp: 0.0}
  - {t_s: 850, sp: 1.0}
  - {t_s: 1250, sp: 0.0}
  - {t_s: 1650, sp: 1.0}
