# Paper Table 1: pure rotation about the optical axis, ESM vs SPJESM vs SPJASM.
#   spjctl batch configs/experiments/table1.yaml          (15 episodes -> out/table1/)
name: table1
title: "Table 1. Pure rotational error: ESM, SPJESM and SPJASM (Viper850 simulation)"
description: |
  Simulated Viper850, 4-point square ±0.045 m, desired depth 1 m, dt 0.04 s, start rotated about the
  optical axis. Saturation ON, like ViSP's vpSimulatorViper850 that the paper used: the paper's speed
  and energy columns (ESM 25.26 rad/s and 644 at 175°, SPJESM 1.69 rad/s, SPJASM 0.704 > 0.7 rad/s)
  are the COMMANDED ones, which are the same with or without saturation (the peak is the first
  command); they are compared with our commanded values, and what was sent is shown as "sent".
  The unsaturated run: add `--set robot.saturate=false --out out/table1_unsaturated`.
  SPJASM's adaptive gain uses ViSP's vpAdaptiveGain input (gain.input: visp), which reproduces the
  paper's SPJASM peaks (0.484 rad/s and 0.234 at 90°, 0.704 rad/s at 180°); table1_gain_input.yaml
  runs the other two inputs.
base:
  driver: viper850-sim
  robot: {saturate: true}   # ViSP simulator: the whole q̇ scaled so every |q̇i| <= 0.7 rad/s
  loop: {max_iterations: 1000}
grid:
  scenario.roll_deg: [90, 140, 165, 175, 180]
thresholds: [5.0e-5]
# Fig. 4 (ESM 180°), Fig. 5 (SPJASM 180°), Fig. 6 (140°, with the overlay of the three laws)
plots: [esm_180, spjasm_180, esm_140, spjesm_140, spjasm_140]
variants:
  - name: ESM λ=0.5
    id: esm
    set:
      controller.law: esm
      controller.gain: {kind: constant, lam: 0.5}
    paper:
      "90": {qdot: 1.18, cond: 202527, energy: 1.415, iterations: "176"}
      "140": {qdot: 3.18, cond: 207308, energy: 9.272, iterations: "198"}
      "165": {qdot: 8.37, cond: 155997, energy: 70.86, iterations: "unstable"}
      "175": {qdot: 25.26, cond: 194559, energy: 644.17, iterations: "unstable"}
      "180": {qdot: 3739, cond: 379286, energy: 1.4e7, iterations: "unstable"}
  - name: SPJESM λ=0.5 α=0.75 ε=45°
    id: spjesm
    set:
      controller.law: spjesm
      controller.gain: {kind: constant, lam: 0.5}
      controller.alpha: 0.75
      controller.epsilon_deg: 45
    paper:
      "90": {qdot: 1.04, cond: 5446, energy: 1.09, iterations: "185 (27)"}
      "140": {qdot: 1.694, cond: 4929, energy: 2.817, iterations: "190 (57)"}
      "165": {qdot: 1.584, cond: 5052, energy: 2.515, iterations: "209 (61)"}
      "175": {qdot: 1.565, cond: 5071, energy: 2.451, iterations: "213 (65)"}
      "180": {qdot: 1.565, cond: 5067, energy: 2.445, iterations: "297 (183)"}
  - name: SPJASM α=1 ε=45° adp(3, 0.3, 10)
    id: spjasm
    set:
      controller.law: spjasm
      controller.gain: {kind: adaptive, lam0: 3.0, lam_inf: 0.3, slope0: 10.0, input: visp}
      controller.alpha: 1.0
      controller.epsilon_deg: 45
    paper:
      "90": {qdot: 0.484, cond: 5430, energy: 0.234, iterations: "102 (42)", retreat_cm: 0}
      "140": {qdot: 0.672, cond: 4930, energy: 0.455, iterations: "119 (56)", retreat_cm: 0}
      "165": {qdot: 0.677, cond: 5052, energy: 0.501, iterations: "121 (65)", retreat_cm: 0}
      "175": {qdot: 0.680, cond: 5071, energy: 0.507, iterations: "130 (75)", retreat_cm: 0}
      "180": {qdot: 0.704, cond: 5073, energy: 0.510, iterations: "178 (137)", retreat_cm: 0}
