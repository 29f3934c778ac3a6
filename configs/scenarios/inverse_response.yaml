# Why: a non-minimum-phase plant (a right-half-plane zero: the PV first moves the wrong way)
# behind the usual FOPDT model, whose dead time stands in for the inverse response. The derivative
# the detector sees starts negative: onsets and first peaks are of the wrong shape.
scenario: inverse_response
description: "Inverse response: plant 1.2·(1 − 8s)/((20s+1)(10s+1)) behind FOPDT 1·e^-10s/(30s+1)"
scan_period_s: 1.0
duration_s: 2000
seed: 15
loop:
  tag: LIC230
  model: {type: fopdt, k: 1.0, tau_s: 30.0, theta_s: 10.0}
  dmc: {p: 100, m: 10, move_suppression: 2.0}
plant:
  model: {type: tf, num: [-9.6, 1.2], den: [200.0, 30.0, 1.0]}
setpoints:
  - {t_s: 50, sp: 1.0}
  - {t_s: 450, sp: 0.0}
  - {t_s: 850, sp: 1.0}
  - {t_s: 1250, sp: 0.0}
  - {t_s: 1650, sp: 1.0}
