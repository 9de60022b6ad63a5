# Paper Table 6: MESM (lambda 0.5) vs SPJASM, 60 to 180 deg about the optical axis.
#   spjctl batch configs/experiments/table6.yaml          (14 episodes -> out/table6/)
name: table6
title: "Table 6. MESM (λ = 0.5) vs SPJASM (α = 1, ε = 45°, adp (3, 0.3, 10))"
description: |
  MESM's T comes from the pose estimate (cv2.solvePnP on the image points). Saturation ON (ViSP
  simulator); the paper's MESM speeds (8.37, 25.26, 126.41 rad/s) and energies (70.86, 645, 16129)
  are commanded values, compared with ours. SPJASM as in table1.yaml (gain input ViSP's).
base:
  driver: viper850-sim
  robot: {saturate: true}   # ViSP simulator: the whole q̇ scaled so every |q̇i| <= 0.7 rad/s
  loop: {max_iterations: 1000}
grid:
  scenario.roll_deg: [60, 90, 140, 165, 175, 179, 180]
thresholds: [5.0e-5]
# Fig. 10: SPJASM and MESM at 165° (panels and the overlay of energy and condition number)
plots: [mesm_165, spjasm_165]
variants:
  - name: MESM λ=0.5
    id: mesm
    set:
      controller.law: mesm
      controller.gain: {kind: constant, lam: 0.5}
    paper:
      "60": {qdot: 0.636, cond: 4326, energy: 0.409, iterations: "186"}
      "90": {qdot: 1.10, cond: 4534, energy: 1.22, iterations: "190"}
      "140": {qdot: 3.03, cond: 5071, energy: 9.27, iterations: "200"}
      "165": {qdot: 8.37, cond: 5071, energy: 70.86, iterations: "209"}
      "175": {qdot: 25.26, cond: 5071, energy: 645, iterations: "222"}
      "179": {qdot: 126.41, cond: 5071, energy: 16129, iterations: "NC"}
      "180": {qdot: INF, cond: INF, energy: INF, iterations: "NC"}
  - name: SPJASM α=1 ε=45° adp(3, 0.3, 10)
    id: spjasm
    set:
      controller.law: spjasm
      controller.alpha: 1.0
      controller.epsilon_deg: 45
      controller.gain: {kind: adaptive, lam0: 3.0, lam_inf: 0.3, slope0: 10.0, input: visp}
    paper:
      "60": {qdot: 0.38, cond: 5580, energy: 0.132, iterations: "87 (20)", retreat_cm: 0}
      "90": {qdot: 0.484, cond: 5430, energy: 0.234, iterations: "102 (42)", retreat_cm: 0}
      "140": {qdot: 0.672, cond: 4930, energy: 0.455, iterations: "119 (56)", retreat_cm: 0}
      "165": {qdot: 0.677, cond: 5052, energy: 0.501, iterations: "121 (65)", retreat_cm: 0}
      "175": {qdot: 0.680, cond: 5071, energy: 0.507, iterations: "130 (75)", retreat_cm: 0}
      "179": {qdot: 0.682, cond: 5073, energy: 0.507, iterations: "141 (76)", retreat_cm: 0}
      "180": {qdot: 0.704, cond: 5073, energy: 0.510, iterations: "178 (137)", retreat_cm: 0}
