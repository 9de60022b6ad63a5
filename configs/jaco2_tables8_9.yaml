# Paper Tables 8-9 on the simulated Kinova Jaco-2 (section IV-G): 180 deg about the optical
# axis plus 0.18 m of depth error, AprilTag 0.096 m seen by the rendered camera
# (TinyRenderer + pupil-apriltags), SPJASM adp gain (4.5, 0.3, 30), alpha = 1 on joint 7,
# epsilon = 30 deg.
#   spjctl run configs/jaco2_tables8_9.yaml
driver: jaco2-sim
scenario:
  # cMo0 = Rz(roll) . T(translation) . cdMo . Ry(tilt): start depth 0.384 + 0.177 = 0.561 m.
  roll_deg: 180.0
  translation: [0.0, 0.0, 0.177]
target:
  half_size: 0.048    # tag 0.096 m (black square edge); desired x, y = +-0.125 as in Table 9
  desired_depth: 0.384
controller:
  law: spjasm
  gain: {kind: adaptive, lam0: 4.5, lam_inf: 0.3, slope0: 30.0}
  alpha: 1.0          # on the driver's roll joint: joint 7 of the Jaco-2
  epsilon_deg: 30.0
camera:
  kind: rendered
  width: 640
  height: 480         # intrinsics: the driver's D415-like 615 px, centred
loop:
  # Detected corners are good to a few hundredths of a pixel, but their small errors are not
  # all a camera motion can explain: the part of e outside the task Jacobian's range stays,
  # |e|_2 ~ 2-6e-4 here at 640x480 (~1-2e-3 at 320x240). |e|_2 < 1e-5 (0.004 px) is for the
  # analytic camera; 1e-3 is ~0.2 px rms per coordinate. Use 2e-3 at 320x240.
  threshold: 1.0e-3
  # The paper's real loop ran ~90 ms an iteration; dt 0.09 gives 50 RFM iterations (paper 43).
  dt: 0.04
