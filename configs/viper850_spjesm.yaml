# SPJESM (constant gain) on the Viper850: paper Table 1, middle block.
driver: viper850-sim
scenario: {roll_deg: 180}
controller:
  law: spjesm
  alpha: 0.75
  epsilon_deg: 45
  gain: {kind: constant, lam: 0.5}
