# ESM (lambda = 0.5) with the joint-velocity saturation switched off: what the paper's
# Table 1 left block shows (tan(theta/2) growth of the roll speed). Not for a real arm.
#   spjctl run configs/viper850_esm_unsaturated.yaml --set scenario.roll_deg=179
driver: viper850-sim
scenario: {roll_deg: 175}
controller:
  law: esm
  gain: {kind: constant, lam: 0.5}
robot:
  saturate: false
