# The paper's real-arm scenario (section IV-G, Tables 8-9: 180 deg about the optical axis plus
# 0.177 m of depth error, SPJASM adp (4.5, 0.3, 30), alpha = 1 on joint 7, epsilon = 30 deg)
# rehearsed on the Kortex FAKE with the Jaco-2's kinematics (robot.model: jaco2), the analytic
# camera on a virtual target. It exercises the Kortex adapter end to end; it drives no real arm.
# A real Jaco-2 speaks Kinova's Gen2 SDK (Kinova.API.USBCommandLayerUbuntu / kinova-ros), not
# Kortex: spjctl does not drive it. For a real Kortex arm use configs/kortex_gen3.yaml.
#   spjctl run configs/kortex_fake_jaco2_tables8_9.yaml
driver: kortex-fake
scenario:
  roll_deg: 180.0
  translation: [0.0, 0.0, 0.177]
target:
  half_size: 0.048                 # the paper's AprilTag: 0.096 m black square
  desired_depth: 0.384
controller:
  law: spjasm
  gain: {kind: adaptive, lam0: 4.5, lam_inf: 0.3, slope0: 30.0}
  alpha: 1.0                       # on the model's roll joint: joint 7 of the Jaco-2
  epsilon_deg: 30.0
robot:
  model: jaco2                     # Jaco-2 kinematics, limits (36/48 deg/s) and start pose
  speed_limit: 0.35                # rad/s per joint, below the Jaco-2's 36/48 deg/s
camera:
  kind: analytic
loop:
  dt: 0.04
  deadline_factor: 2.0
safety:
  accel_limit: 2.0                 # rad/s^2 per joint
  position_margin_deg: 5.0
