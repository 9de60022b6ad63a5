# Issue 13 part 6: the tie break at 180 deg (and next to it) with a tilted target, under the
# Viper850's hardware joint limits and ViSP's simulator limits (joint 6 +-184 deg), against kappa = 0.
#   spjctl batch configs/experiments/tie_break.yaml       (60 episodes -> out/tie_break/)
name: tie_break
title: "Tie break: SPJASM at 180 and +-179.5 deg with a tilted target, hardware vs ViSP-simulator limits"
description: |
  SPJASM (alpha 1, epsilon 45 deg, adp (3, 0.3, 10)), saturated at 0.7 rad/s. The tie break fires only at a
  round-off tie (|a.e| <= 1e-12 |a| |e|: exactly 180 deg, no tilt) or a goal tie (|delta| within 0.25 deg of
  180 deg) whose law direction cannot reach the goal within the joint limits (spjctl/tiebreak.py).
  "tie-break steps" counts the iterations it fired.
base:
  loop: {max_iterations: 1500}
grid:
  robot.joint_limits: [hardware, simulator]
  scenario.tilt_deg: [-10, -5, 0, 5, 10]
  scenario.roll_deg: [180, 179.5, -179.5]
variants:
  - name: "tie break (kappa 0.05)"
    id: tie
    set: {}
  - name: "kappa = 0"
    id: kappa0
    set: {controller.tie_break.kappa: 0}
