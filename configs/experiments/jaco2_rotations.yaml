# Jaco-2 (simulated) at 90, 140, 165 and 180 deg about the optical axis, with the Tables 8-9
# setup (0.177 m of depth error, tag 0.096 m, SPJASM adp (4.5, 0.3, 30), alpha 1 on joint 7,
# epsilon 30 deg), rendered camera vs the analytic one.
#   spjctl batch configs/experiments/jaco2_rotations.yaml      (8 episodes -> out/jaco2_rotations/)
name: jaco2_rotations
title: "Jaco-2 (simulated): SPJASM at 90-180 deg with 0.18 m depth error, rendered vs analytic camera"
description: |
  Base: configs/jaco2_tables8_9.yaml (start depth 0.561 m, desired 0.384 m). The rendered camera
  renders the AprilTag plate with TinyRenderer and detects it with pupil-apriltags; convergence is
  |e|_2 < 1e-3 for both variants (the rendered camera's residual is ~2-6e-4). The paper's Table 8
  (real arm, 180 deg): 0.81 rad/s (q6), energy 0.66, 349 (43 RFM) iterations, retreat 0.
base: ../jaco2_tables8_9.yaml
grid:
  scenario.roll_deg: [90, 140, 165, 180]
variants:
  - name: rendered camera
    id: rendered
    set: {camera.kind: rendered}
    paper:
      "180": {qdot: 0.81, energy: 0.66, iterations: "349 (43)", retreat_cm: 0}
  - name: analytic camera
    id: analytic
    set: {camera.kind: analytic}
