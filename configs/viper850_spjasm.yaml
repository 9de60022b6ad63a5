# SPJASM on the Viper850 (paper Table 1, right block). Pick the angle with
#   spjctl run configs/viper850_spjasm.yaml --set scenario.roll_deg=165
driver: viper850-sim
scenario: {roll_deg: 180}
controller:
  law: spjasm
  alpha: 1.0
  epsilon_deg: 45
  gain: {kind: adaptive, lam0: 3.0, lam_inf: 0.3, slope0: 10.0}
