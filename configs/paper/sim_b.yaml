# Paper section V.B (Fig. 7): second-order plant and model; stop updating once overshoot is acceptable.
scenario: sim_b
description: "Model 3.4/(40s+1)^2, plant 4/(32s+1)^2"
scan_period_s: 1.0
duration_s: 1500
seed: 1
loop:
  tag: LIC102
  model: {type: sopdt, k: 3.4, tau_s: 40.0}
  dmc: {p: 100, m: 10, move_suppression: 1.0, output_weight: 1.0}
plant:
  model: {type: sopdt, k: 4.0, tau_s: 32.0}
setpoints:
  - {t_s: 50, sp: 1.0}
  - {t_s: 350, sp: 0.0}
  - {t_s: 650, sp: 1.0}
  - {t_s: 950, sp: 0.0}
  - {t_s: 1250, sp: 1.0}
paper: {figure: "Fig. 7"}
