# Paper Table 2: effect of the part-Jacobian sensitivity alpha and the roll threshold epsilon on
# SPJESM (constant gain 1) at 165 deg.
#   spjctl batch configs/experiments/table2.yaml          (6 episodes -> out/table2/)
name: table2
title: "Table 2. SPJESM (λ = 1) at 165°: roll sensitivity α × roll threshold ε"
description: |
  Saturation ON (ViSP simulator): the paper's speeds (3.16, 2.35, 1.57 rad/s) and energies are the
  commanded ones; its roll-first counts barely move with α (56-62), as they do only when the roll
  joint runs at the 0.7 rad/s limit (unsaturated, RFM time grows with α). The paper prints 5 of the 6 combinations
  (α = 0.75 only with ε = 45°); we run all 6. Claim under test: v·α is nearly constant
  (v = max |q̇6|), because in roll-first mode the command is −2λ J_sp⁺ e and J_sp scales with α.
base:
  driver: viper850-sim
  robot: {saturate: true}   # ViSP simulator: the whole q̇ scaled so every |q̇i| <= 0.7 rad/s
  loop: {max_iterations: 1000}
  scenario: {roll_deg: 165}
  controller:
    law: spjesm
    gain: {kind: constant, lam: 1.0}
grid:
  controller.alpha: [0.75, 1.0, 1.5]
  controller.epsilon_deg: [45, 60]
thresholds: [1.0e-4]
variants:
  - name: SPJESM λ=1
    id: spjesm
    paper:
      "0.75, 45": {qdot: 3.16, cond: 5052, energy: 10.06, iterations: "157 (56)"}
      "1, 45": {qdot: 2.35, cond: 5052, energy: 5.56, iterations: "150 (58)"}
      "1, 60": {qdot: 2.37, cond: 5434, energy: 5.65, iterations: "153 (54)"}
      "1.5, 45": {qdot: 1.570, cond: 5052, energy: 2.515, iterations: "159 (62)"}
      "1.5, 60": {qdot: 1.585, cond: 5366, energy: 2.535, iterations: "155 (58)"}
