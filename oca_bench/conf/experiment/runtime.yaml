# @package _global_
# Table 11: inference time per pair of Matr and Matr+OCA (forward + matching; PnP timed apart).
defaults:
  - override /baseline: matr   # one baseline: baseline.adapter.* overrides apply to it

experiment:
  name: runtime
  protocol: standard
  baselines: [matr]
  variants: [base, oca]
  targets: [source]
  tables: [runtime]
  seeds: null              # training seeds, one chain each (e.g. [0,1,2]); null = the run's seed
  min_test_pairs: 1        # each target's test pairs at least, checked before anything trains
