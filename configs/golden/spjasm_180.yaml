# Golden: the headline case (SPJASM, 180 deg about the optical axis).
scenario: {roll_deg: 180}
controller: {law: spjasm, alpha: 1.0, epsilon_deg: 45, gain: {kind: adaptive, lam0: 3.0, lam_inf: 0.3, slope0: 10.0}}
