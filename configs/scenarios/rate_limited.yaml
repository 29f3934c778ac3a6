# OUT rate limits make the first DMC moves rate-limited at every setpoint step; adaptation must
# still work (only position saturation freezes it).
scenario: rate_limited
description: "Model 1·e^-6s/(20s+1), plant 1.4·e^-4s/(15s+1), OUT rate limited to 0.5/s"
scan_period_s: 1.0
duration_s: 1000
seed: 3
loop:
  tag: FIC300
  model: {type: fopdt, k: 1.0, tau_s: 20.0, theta_s: 6.0}
  dmc: {p: 60, m: 8, move_suppression: 1.0}
  limits: {out_rate_up: 0.5, out_rate_dn: 0.5, out_hi_lim: 10.0, out_lo_lim: -10.0}
plant:
  model: {type: fopdt, k: 1.4, tau_s: 15.0, theta_s: 4.0}
setpoints:
  - {t_s: 20, sp: 1.0}
  - {t_s: 220, sp: 2.0}
  - {t_s: 420, sp: 1.0}
  - {t_s: 620, sp: 2.0}
  - {t_s: 820, sp: 1.0}
