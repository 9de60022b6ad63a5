# Which x feeds the adaptive gain (24)? SPJASM of Table 1 with the three inputs spjctl offers
# (SPEC section 2): the paper's text (|e|_inf), |J_sm^+ e|_inf (spjctl's default) and ViSP's
# vpAdaptiveGain input 2|J_sm^+ e|_inf, which the paper's C++ code used.
#   spjctl batch configs/experiments/table1_gain_input.yaml     (15 episodes -> out/table1_gain_input/)
name: table1_gain_input
title: "Table 1 (SPJASM column) under the three readings of the adaptive gain's input x"
description: |
  Same scenario as table1.yaml (saturation on). Only gain.input changes. The paper's SPJASM
  numbers are repeated for each reading.
base:
  driver: viper850-sim
  robot: {saturate: true}   # ViSP simulator: the whole q̇ scaled so every |q̇i| <= 0.7 rad/s
  loop: {max_iterations: 1000}
  controller:
    law: spjasm
    alpha: 1.0
    epsilon_deg: 45
    gain: {kind: adaptive, lam0: 3.0, lam_inf: 0.3, slope0: 10.0}
grid:
  scenario.roll_deg: [90, 140, 165, 175, 180]
variants:
  - name: "x = |e|∞ (paper's text)"
    id: feature_error
    set: {controller.gain.input: feature_error}
    paper: &paper_spjasm
      "90": {qdot: 0.484, cond: 5430, energy: 0.234, iterations: "102 (42)", retreat_cm: 0}
      "140": {qdot: 0.672, cond: 4930, energy: 0.455, iterations: "119 (56)", retreat_cm: 0}
      "165": {qdot: 0.677, cond: 5052, energy: 0.501, iterations: "121 (65)", retreat_cm: 0}
      "175": {qdot: 0.680, cond: 5071, energy: 0.507, iterations: "130 (75)", retreat_cm: 0}
      "180": {qdot: 0.704, cond: 5073, energy: 0.510, iterations: "178 (137)", retreat_cm: 0}
  - name: "x = |J⁺e|∞ (spjctl default)"
    id: joint_command
    set: {controller.gain.input: joint_command}
    paper: *paper_spjasm
  - name: "x = 2|J_sm⁺e|∞ (ViSP vpAdaptiveGain)"
    id: visp
    set: {controller.gain.input: visp}
    paper: *paper_spjasm
