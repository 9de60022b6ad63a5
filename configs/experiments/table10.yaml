# Paper Table 10, measured: every defined scheme on the same scenarios (Viper850 simulation).
#   spjctl batch configs/experiments/table10.yaml          (121 episodes -> out/table10/)
name: table10
title: "Table 10, measured. SPJASM against the classic remedies for the 180° problem (Viper850)"
description: |
  The paper's Table 10 compares the schemes in words only. Same arm, same target (4-point square
  ±0.045 m, desired depth 1 m), dt 0.04 s, saturation 0.7 rad/s (ViSP simulator), hardware joint limits,
  and the analytic camera's field of view enforced (camera.fov: enforce: a point leaving the 640×480
  image loses the target, as with a real camera). Scenarios: Table 1's pure rotations 90–180°, Table 3's
  reachable translations (the target 0.2 m farther, X 0.15, X 0.1 Y −0.1), Table 5's tilted plane 25° +
  180° (reachable with the hardware limits), a 30° tilt of the target plane alone (the paper: partitioned
  control "cannot handle objects on tilted plane"), and two calibration errors at 140° (focal lengths
  believed 10% long, which biases the PnP pose; hand-eye believed 3° / 10 mm off) since pose error matters
  most for PBVS-type laws. Classic laws and ESM/MESM/JPC use λ = 0.5 (Table 1's ESM), SPJESM and SPJASM
  Table 1's settings. AWPMJ (paper ref. [28]) is not defined in the paper and is not run.
base:
  driver: viper850-sim
  robot: {saturate: true, joint_limits: hardware}
  camera: {fov: enforce}
  loop: {max_iterations: 1000}
cases:
  - {name: "90", id: r90, set: {scenario.roll_deg: 90}}
  - {name: "140", id: r140, set: {scenario.roll_deg: 140}}
  - {name: "165", id: r165, set: {scenario.roll_deg: 165}}
  - {name: "175", id: r175, set: {scenario.roll_deg: 175}}
  - {name: "180", id: r180, set: {scenario.roll_deg: 180}}
  - name: "Z +0.2 (target 0.2 m farther)"
    id: z_far
    set: {scenario.roll_deg: 0, scenario.translation: [0.0, 0.0, 0.2]}
  - name: "X 0.15"
    id: x
    set: {scenario.roll_deg: 0, scenario.translation: [0.15, 0.0, 0.0]}
  - name: "X 0.1, Y -0.1"
    id: xy
    set: {scenario.roll_deg: 0, scenario.translation: [0.1, -0.1, 0.0]}
  - name: "tilt 25 + 180"
    id: tilt25_180
    set: {scenario.roll_deg: 180, scenario.tilt_deg: 25}
  - name: "tilt 30"
    id: tilt30
    set: {scenario.roll_deg: 0, scenario.tilt_deg: 30}
  - name: "140, focal +10%"
    id: r140_focal
    set: {scenario.roll_deg: 140, inject.fx: 0.1, inject.fy: 0.1}
  - name: "140, hand-eye 3° 10 mm"
    id: r140_handeye
    set: {scenario.roll_deg: 140, inject.eMc_rot_deg: 3.0, inject.eMc_trans_mm: 10.0}
variants:
  - name: JPC current λ=0.5
    id: jpc_current
    set: {controller.law: jpc_current, controller.gain: {kind: constant, lam: 0.5}}
  - name: JPC desired λ=0.5
    id: jpc_desired
    set: {controller.law: jpc_desired, controller.gain: {kind: constant, lam: 0.5}}
  - name: ESM λ=0.5
    id: esm
    set: {controller.law: esm, controller.gain: {kind: constant, lam: 0.5}}
  - name: MESM λ=0.5
    id: mesm
    set: {controller.law: mesm, controller.gain: {kind: constant, lam: 0.5}}
  - name: SPJESM λ=0.5 α=0.75 ε=45°
    id: spjesm
    set:
      controller.law: spjesm
      controller.gain: {kind: constant, lam: 0.5}
      controller.alpha: 0.75
      controller.epsilon_deg: 45
  - name: SPJASM α=1 ε=45° adp(3, 0.3, 10)
    id: spjasm
    set:
      controller.law: spjasm
      controller.gain: {kind: adaptive, lam0: 3.0, lam_inf: 0.3, slope0: 10.0, input: visp}
      controller.alpha: 1.0
      controller.epsilon_deg: 45
  - name: PBVS λ=0.5
    id: pbvs
    set: {controller.law: pbvs, controller.gain: {kind: constant, lam: 0.5}}
  - name: 2½D VS λ=0.5
    id: ibvs_2half
    set: {controller.law: ibvs_2half, controller.gain: {kind: constant, lam: 0.5}}
  - name: partitioned IBVS λ=0.5
    id: ibvs_partitioned
    set: {controller.law: ibvs_partitioned, controller.gain: {kind: constant, lam: 0.5}}
  - name: cylindrical IBVS λ=0.5
    id: ibvs_cylindrical
    set: {controller.law: ibvs_cylindrical, controller.gain: {kind: constant, lam: 0.5}}
  - name: switched IBVS/PBVS λ=0.5 γ=2
    id: hybrid_switched
    set: {controller.law: hybrid_switched, controller.gain: {kind: constant, lam: 0.5}}
