# Golden: ESM lambda = 0.5 at 140 deg, unsaturated (paper Table 1, left block).
scenario: {roll_deg: 140}
controller: {law: esm, gain: {kind: constant, lam: 0.5}}
robot: {saturate: false}
