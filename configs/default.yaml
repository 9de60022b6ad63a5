# The paper's headline case (Table 1, last row): simulated Viper850, 180 deg about
# the optical axis, SPJASM alpha = 1, epsilon = 45 deg, adaptive gain (3.0, 0.3, 10),
# 4-point square +-0.045 m at a desired depth of 1 m, dt = 0.04 s.
# Every field not written here takes its default: `spjctl config show` prints them all.
driver: viper850-sim
scenario:
  roll_deg: 180
target:
  half_size: 0.045
  desired_depth: 1.0
controller:
  law: spjasm
  alpha: 1.0
  epsilon_deg: 45
  gain: {kind: adaptive, lam0: 3.0, lam_inf: 0.3, slope0: 10.0, input: joint_command}
loop:
  dt: 0.04
