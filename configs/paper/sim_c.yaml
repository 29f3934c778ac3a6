# Paper section V.C (Fig. 8): the gain is over-estimated, so plain DMC is sluggish; a > 1.
scenario: sim_c
description: "Model 2·e^-10s/(60s+1), plant 1.4·e^-10s/(60s+1)"
scan_period_s: 1.0
duration_s: 1500
seed: 1
loop:
  tag: PIC103
  model: {type: fopdt, k: 2.0, tau_s: 60.0, theta_s: 10.0}
  dmc: {p: 100, m: 10, move_suppression: 1.0, output_weight: 1.0}
plant:
  model: {type: fopdt, k: 1.4, tau_s: 60.0, theta_s: 10.0}
setpoints:
  - {t_s: 50, sp: 1.0}
  - {t_s: 350, sp: 0.0}
  - {t_s: 650, sp: 1.0}
  - {t_s: 950, sp: 0.0}
  - {t_s: 1250, sp: 1.0}
paper: {a: 1.43, b: 1.0, figure: "Fig. 8"}
