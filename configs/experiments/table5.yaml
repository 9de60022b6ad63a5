# Paper Table 5: target on a plane tilted 25 deg plus 180 deg about the optical axis, SPJASM.
#   spjctl batch configs/experiments/table5.yaml          (2 episodes -> out/table5/)
name: table5
title: "Table 5. Tilted plane (25° about the target's y axis) + 180° roll, SPJASM α = 1, ε = 60°"
description: |
  The goal of this task needs q2 ≈ −33.7°, q5 ≈ 114.8°, q6 ≈ −215.5° (SPEC §3): outside ViSP's
  simulator limits (q2 ≤ −40°, |q5| ≤ 110°, |q6| ≤ 184°), inside the Viper850's hardware limits.
  The feasible reading is the hardware limits (spjctl's default); the simulator-limit row is kept
  to show that every law must stop there. Gain input ViSP's, saturation on (does not bind).
base:
  driver: viper850-sim
  robot: {saturate: true}   # ViSP simulator: the whole q̇ scaled so every |q̇i| <= 0.7 rad/s
  loop: {max_iterations: 1000}
  scenario: {roll_deg: 180, tilt_deg: 25}
  controller:
    law: spjasm
    alpha: 1.0
    epsilon_deg: 60
    gain: {kind: adaptive, lam0: 3.0, lam_inf: 0.3, slope0: 10.0, input: visp}
cases:
  - name: hardware joint limits
    id: hardware
    set: {robot.joint_limits: hardware}
  - name: ViSP simulator joint limits
    id: simulator
    set: {robot.joint_limits: simulator}
variants:
  - name: SPJASM α=1 ε=60° adp(3, 0.3, 10)
    id: spjasm
    paper:
      "hardware joint limits": {qdot: -0.685, cond: 6365, energy: 0.47, iterations: "136 (78)"}
