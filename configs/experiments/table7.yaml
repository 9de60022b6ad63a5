# Paper Table 7, SPJASM column (adp (2.5, 0.25, 10), alpha 1, epsilon 45 deg). The AWPMJ column
# (the paper's reference [28]) is not defined in the paper and is not reproduced.
#   spjctl batch configs/experiments/table7.yaml          (5 episodes -> out/table7/)
name: table7
title: "Table 7 (SPJASM column). SPJASM α = 1, ε = 45°, adp (2.5, 0.25, 10)"
description: |
  Only the SPJASM side of Table 7: AWPMJ is not defined in the paper (SPEC §5). Gain input ViSP's,
  saturation on (does not bind).
base:
  driver: viper850-sim
  robot: {saturate: true}   # ViSP simulator: the whole q̇ scaled so every |q̇i| <= 0.7 rad/s
  loop: {max_iterations: 1000}
  controller:
    law: spjasm
    alpha: 1.0
    epsilon_deg: 45
    gain: {kind: adaptive, lam0: 2.5, lam_inf: 0.25, slope0: 10.0, input: visp}
grid:
  scenario.roll_deg: [95, 165, 175, 179, 180]
variants:
  - name: SPJASM α=1 ε=45° adp(2.5, 0.25, 10)
    id: spjasm
    paper:
      "95": {qdot: 0.513, cond: 5356, energy: 0.252, iterations: "105 (45)", retreat_cm: 0}
      "165": {qdot: 0.585, cond: 5052, energy: 0.342, iterations: "181 (107)", retreat_cm: 0}
      "175": {qdot: 0.587, cond: 5073, energy: 0.345, iterations: "191 (119)", retreat_cm: 0}
      "179": {qdot: 0.587, cond: 5073, energy: 0.355, iterations: "193 (135)", retreat_cm: 0}
      "180": {qdot: 0.587, cond: 5073, energy: 0.364, iterations: "198 (155)", retreat_cm: 0}
