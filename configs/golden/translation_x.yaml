# Golden: pure translation x = 0.15 m (paper Table 3), SPJASM with (2.5, 0.25, 10).
scenario: {roll_deg: 0, translation: [0.15, 0.0, 0.0]}
controller: {law: spjasm, alpha: 1.0, epsilon_deg: 45, gain: {kind: adaptive, lam0: 2.5, lam_inf: 0.25, slope0: 10.0}}
