base:
  driver: viper850-sim
  seed: 0
  scenario:
    roll_deg: 180.0
    translation:
    - 0.0
    - 0.0
    - 0.0
    tilt_deg: 0.0
  target:
    half_size: 0.045
    desired_depth: 1.0
  controller:
    law: spjasm
    gain:
      kind: adaptive
      lam: 0.5
      lam0: 3.0
      lam_inf: 0.3
      slope0: 10.0
      input: joint_command
    part_jacobian: null
    alpha: 1.0
    epsilon_deg: 45.0
    switching: latched
    hysteresis_deg: 5.0
    tie_break:
      kappa: 0.05
      band_deg: 0.5
      direction: 1
    fast_path: true
  robot:
    model: null
    joint_limits: hardware
    q0: null
    speed_limit: null
    saturate: true
    ip: 192.168.1.10
    port: 10000
    username: admin
    password: admin
    session_timeout_ms: 1000
    connection_timeout_ms: 2000
    fake:
      ip: 192.168.1.10
      actuators: null
      fault_at_s: null
      estop_at_s: null
      drop_at_s: null
      delay_at_s: null
      delay_s: 0.0
      journal: null
  camera:
    kind: analytic
    width: 640
    height: 480
    px: null
    py: null
    u0: null
    v0: null
    noise_px: 0.0
    fov: ignore
    pose_source: pnp
    depth: null
    tag_size: 0.09
    min_decision_margin: 30.0
    hold_frames: 5
    device: '0'
    calibration: null
  loop:
    dt: 0.04
    max_iterations: 3000
    threshold: 1.0e-05
    coarse_threshold: 0.01
    divergence_factor: 10.0
    settle_factor: 2.0
    settle_iterations: 25
    realtime: false
    deadline_factor: 2.0
  record:
    enabled: false
    dir: logs/runs
    path: null
    flush_period_s: 1.0
    image_every: 5
    writer: process
  safety:
    accel_limit: null
    position_margin_deg: null
    watchdog: true
  inject:
    depth_scale: 1.0
    fx: 0.0
    fy: 0.0
    cx: 0.0
    cy: 0.0
    eMc_rot_deg: 0.0
    eMc_trans_mm: 0.0
    latency_frames: 0
    drop_rate: 0.0
  dry_run: false
x:
  field: scenario.roll_deg
  values:
  - 0.0
  - 10.0
  - 20.0
  - 30.0
  - 40.0
  - 50.0
  - 60.0
  - 70.0
  - 80.0
  - 90.0
  - 100.0
  - 110.0
  - 120.0
  - 130.0
  - 140.0
  - 150.0
  - 160.0
  - 170.0
  - 180.0
y:
  field: scenario.tilt_deg
  values:
  - 0.0
  - 2.3529411764705883
  - 4.705882352941177
  - 7.0588235294117645
  - 9.411764705882353
  - 11.764705882352942
  - 14.117647058823529
  - 16.47058823529412
  - 18.823529411764707
  - 21.176470588235293
  - 23.529411764705884
  - 25.88235294117647
  - 28.235294117647058
  - 30.58823529411765
  - 32.94117647058824
  - 35.294117647058826
  - 37.64705882352941
  - 40.0
laws:
- name: esm
  set:
    controller.law: esm
    controller.gain.kind: constant
    controller.gain.lam: 0.5
- name: spjesm
  set:
    controller.law: spjesm
    controller.gain.kind: constant
    controller.gain.lam: 0.5
    controller.alpha: 0.75
- name: spjasm
  set:
    controller.law: spjasm
    controller.gain.kind: adaptive
