# Paper Table 3: pure translations, adaptive ESM vs SPJASM, adaptive gain (2.5, 0.25, 10).
#   spjctl batch configs/experiments/table3.yaml          (8 episodes -> out/table3/)
name: table3
title: "Table 3. Pure translational error: adaptive ESM vs SPJASM, adp (2.5, 0.25, 10)"
description: |
  scenario.translation moves the TARGET in the camera frame (cMo0 = Rz(roll)·T(t)·cdMo·Ry(tilt),
  SPEC §3). The paper's X(0.15) and (X, Y) = (0.1, −0.1) rows match this sign (their condition
  numbers 4383 and 5629 come out as 4382 and 5630; the opposite signs give 4335 and 3770). Read the
  same way, "Z(−0.2)" brings the target 0.2 m closer: that start needs q5 ≈ 128°, beyond the
  Viper850's limits (hardware 120°, simulator 110°), so it stops at the joint limit — the row is
  kept to show it. The reachable reading, target 0.2 m farther (camera starts 0.2 m back), is the
  one compared with the paper. With no roll error SPJASM never enters roll-first mode and is the
  adaptive ESM step for step. Gain input: ViSP's (as in table1.yaml). Saturation on (it does not
  bind: every speed stays below 0.7 rad/s).
base:
  driver: viper850-sim
  robot: {saturate: true}   # ViSP simulator: the whole q̇ scaled so every |q̇i| <= 0.7 rad/s
  loop: {max_iterations: 1000}
  scenario: {roll_deg: 0}
  controller:
    alpha: 1.0
    epsilon_deg: 45
    gain: {kind: adaptive, lam0: 2.5, lam_inf: 0.25, slope0: 10.0, input: visp}
cases:
  - name: "Z +0.2 (target 0.2 m farther)"
    id: z_far
    set: {scenario.translation: [0.0, 0.0, 0.2]}
  - name: "X 0.15"
    id: x
    set: {scenario.translation: [0.15, 0.0, 0.0]}
  - name: "X 0.1, Y -0.1"
    id: xy
    set: {scenario.translation: [0.1, -0.1, 0.0]}
  - name: "Z -0.2 as written (target 0.2 m closer)"
    id: z_near
    set: {scenario.translation: [0.0, 0.0, -0.2]}
thresholds: [5.0e-5]
variants:
  - name: adaptive ESM
    id: aesm
    set: {controller.law: esm}
    paper:
      "Z +0.2 (target 0.2 m farther)": {qdot: 0.251, cond: 2533, energy: 0.1236, iterations: "63"}
      "X 0.15": {qdot: -0.2543, cond: 4383, energy: 0.128, iterations: "59"}
      "X 0.1, Y -0.1": {qdot: 0.354, cond: 5629, energy: 0.378, iterations: "54"}
  - name: SPJASM α=1 ε=45°
    id: spjasm
    set: {controller.law: spjasm}
    paper:
      "Z +0.2 (target 0.2 m farther)": {qdot: 0.25, cond: 2533, energy: 0.1236, iterations: "63"}
      "X 0.15": {qdot: -0.25, cond: 4383, energy: 0.128, iterations: "59"}
      "X 0.1, Y -0.1": {qdot: 0.35, cond: 5629, energy: 0.378, iterations: "54"}
