# Golden: target tilted 25 deg plus 180 deg about the optical axis (paper Table 5),
# alpha 1, epsilon 60 deg; needs the hardware joint limits (SPEC section 3).
scenario: {roll_deg: 180, tilt_deg: 25}
controller: {law: spjasm, alpha: 1.0, epsilon_deg: 60, gain: {kind: adaptive, lam0: 3.0, lam_inf: 0.3, slope0: 10.0}}
robot: {joint_limits: hardware}
