# A real Kinova Gen3 (7-DoF) with its vision module, through the Kortex API.
#   spjctl run configs/kortex_gen3.yaml --dry-run                 # connect, compute and log, send nothing
#   spjctl run configs/kortex_gen3.yaml                           # servo (needs Kinova's kortex_api wheel)
#   spjctl run configs/kortex_gen3.yaml --driver kortex-fake --set camera.kind=analytic   # rehearse on the fake
# Needs: the kortex_api wheel (not on PyPI; see README), the arm at Kinova's Home
# (0, 15, 180, 230, 0, 55, 90) deg or near it, an AprilTag tag36h11 of 0.096 m in front of the camera,
# nobody else in control (the Web App's joystick/servoing: sub-code 130 otherwise).
# The camera is the vision module's colour stream (rtsp://<robot.ip>/color), its intrinsics read
# from the arm's VisionConfig service; set camera.calibration to use your own calibration file
# (ROS camera_info, OpenCV or Kalibr) instead. The arm keeps executing a joint-speed command until
# it is stopped: the safety supervisor stops it on every exit path.
driver: kortex
scenario:
  roll_deg: 180.0
  translation: [0.0, 0.0, 0.177]   # only used by a virtual target (camera.kind: analytic)
target:
  half_size: 0.048                 # AprilTag tag36h11, 0.096 m black square
  desired_depth: 0.384
controller:
  law: spjasm
  gain: {kind: adaptive, lam0: 4.5, lam_inf: 0.3, slope0: 30.0}
  alpha: 1.0                       # on the model's roll joint: joint 7 (the bracelet) of the Gen3
  epsilon_deg: 30.0
robot:
  model: gen3                      # Kinova's published kinematics, limits, 50 deg/s (drivers/models/gen3.py)
  ip: 192.168.1.10
  speed_limit: 0.35                # rad/s per joint (20 deg/s), below the arm's 0.8727 rad/s
  session_timeout_ms: 1000
  connection_timeout_ms: 2000
camera:
  kind: opencv
  width: 1280                      # the vision module's default colour resolution
  height: 720
loop:
  dt: 0.04
  realtime: true
  deadline_factor: 2.0             # a moving arm never runs > 80 ms on one command
  threshold: 1.0e-3                # an image-based camera: see configs/jaco2_tables8_9.yaml
safety:
  accel_limit: 1.0                 # rad/s^2: joint_limits.yaml's large-actuator maximum
  position_margin_deg: 5.0
  watchdog: true
