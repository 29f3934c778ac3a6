# Why: an unmeasured output disturbance that steps in while a transient is still rising (t = 75 s,
# 25 s after the first setpoint change, and again at 1290 s): that transient's slopes and peaks are
# not the plant's alone, and must not be learned from as if they were.
scenario: disturbance_in_transient
description: "Gain mismatch (plant 1.4·e^-8s/(30s+1), model 1·e^-8s/(30s+1)); output steps inside transients"
scan_period_s: 1.0
duration_s: 2000
seed: 19
loop:
  tag: PIC270
  model: {type: fopdt, k: 1.0, tau_s: 30.0, theta_s: 8.0}
  dmc: {p: 100, m: 10, move_suppression: 1.0}
plant:
  model: {type: fopdt, k: 1.4, tau_s: 30.0, theta_s: 8.0}
  disturbances:
    - {type: step, t_s: 75, magnitude: 0.3}
    - {type: step, t_s: 1290, magnitude: -0.3}
setpoints:
  - {t_s: 50, sp: 1.0}
  - {t_s: 450, sp: 0.0}
  - {t_s: 850, sp: 1.0}
  - {t_s: 1250, sp: 0.0}
  - {t_s: 1650, sp: 1.0}
