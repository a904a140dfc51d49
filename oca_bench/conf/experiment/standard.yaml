# @package _global_
# Table 1: the standard protocol. Train and test on the source (7-Scenes; synthetic by default).
experiment:
  name: standard
  protocol: standard
  baselines: [matr, flow_i2p, bridge, ca_i2p, ldf_i2p]
  variants: [base, ref, oca]
  targets: [source]
  tables: [standard]
  seeds: null              # training seeds, one chain each (e.g. [0,1,2]); null = the run's seed
  min_test_pairs: 1        # each target's test pairs at least, checked before anything trains
