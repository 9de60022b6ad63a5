# The paper's real-arm case (section IV-G, Tables 8-9) on a Kinova arm through the Kortex API.
#   spjctl run configs/kortex_jaco2.yaml --dry-run            # compute and log, send nothing
#   spjctl run configs/kortex_jaco2.yaml                      # servo (needs Kinova's kortex_api wheel)
#   spjctl run configs/kortex_jaco2.yaml --driver kortex-fake --set camera.kind=analytic   # rehearse on the fake
# Set robot.ip, camera.device and camera.calibration for your setup. The arm keeps executing a
# joint-speed command until it is stopped: the safety supervisor stops it on every exit path.
driver: kortex
scenario:
  roll_deg: 180.0
  translation: [0.0, 0.0, 0.177]   # only used by a virtual target (camera.kind: analytic)
target:
  half_size: 0.048                 # AprilTag tag36h11 id any, 0.096 m black square
  desired_depth: 0.384
controller:
  law: spjasm
  gain: {kind: adaptive, lam0: 4.5, lam_inf: 0.3, slope0: 30.0}
  alpha: 1.0
  epsilon_deg: 30.0
robot:
  ip: 192.168.1.10
  speed_limit: 0.35                # rad/s per joint, below the arm's 36/48 deg/s
  session_timeout_ms: 1000
  connection_timeout_ms: 2000
camera:
  kind: opencv
  device: 0                        # index, video file or URL
  calibration: calib/camera.yaml   # OpenCV calibration (camera_matrix, distortion_coefficients, image_width, image_height)
loop:
  dt: 0.04
  realtime: true
  deadline_factor: 2.0             # a moving arm never runs > 80 ms on one command
safety:
  accel_limit: 2.0                 # rad/s^2 per joint
  position_margin_deg: 5.0
  watchdog: true
