# Basin maps for every scheme of Table 10 (configs/experiments/table10.yaml's settings):
#   spjctl sweep docs/sweeps/table10.yaml --out out/table10_sweep
# roll 0–180° (20° steps) × target tilt −40–40° (10° steps) = 90 cells × 11 laws = 990 episodes,
# a few minutes on 2 cores. Field of view enforced: a point leaving the image loses the target.
base:
  driver: viper850-sim
  robot: {saturate: true, joint_limits: hardware}
  camera: {fov: enforce}
  loop: {max_iterations: 1000}
x: {field: scenario.roll_deg, values: "0:180:10"}
y: {field: scenario.tilt_deg, values: "-40:40:9"}
laws:
  - {name: jpc_current, set: {controller.law: jpc_current, controller.gain.kind: constant, controller.gain.lam: 0.5}}
  - {name: jpc_desired, set: {controller.law: jpc_desired, controller.gain.kind: constant, controller.gain.lam: 0.5}}
  - {name: esm, set: {controller.law: esm, controller.gain.kind: constant, controller.gain.lam: 0.5}}
  - {name: mesm, set: {controller.law: mesm, controller.gain.kind: constant, controller.gain.lam: 0.5}}
  - name: spjesm
    set: {controller.law: spjesm, controller.gain.kind: constant, controller.gain.lam: 0.5, controller.alpha: 0.75}
  - name: spjasm
    set: {controller.law: spjasm, controller.gain.kind: adaptive, controller.gain.input: visp}
  - {name: pbvs, set: {controller.law: pbvs, controller.gain.kind: constant, controller.gain.lam: 0.5}}
  - {name: ibvs_2half, set: {controller.law: ibvs_2half, controller.gain.kind: constant, controller.gain.lam: 0.5}}
  - name: ibvs_partitioned
    set: {controller.law: ibvs_partitioned, controller.gain.kind: constant, controller.gain.lam: 0.5}
  - name: ibvs_cylindrical
    set: {controller.law: ibvs_cylindrical, controller.gain.kind: constant, controller.gain.lam: 0.5}
  - name: hybrid_switched
    set: {controller.law: hybrid_switched, controller.gain.kind: constant, controller.gain.lam: 0.5}
