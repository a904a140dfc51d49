# @package _global_
# OCA's design choices (paper Sec. 4.2, strategies S1 and S2), Matr under the standard protocol:
# the paper's default (softmax(gamma A) on row-normalised features, variant oca) against
# top-K pruning of rho(A) (S1's naive scheme, variant oca_topk, k = 8) and A from the raw
# features (no S2, variant oca_raw). Every variant continues from the same tau = 0 pretraining;
# the table reports each one's paired gain over Matr+OCA (intervals, p-values). The paper
# prints no numbers for these (experiments/ablation_design.yaml: published: false).
#   python -m oca_bench +experiment=ablation_design [oca_topk's K: conf/variant/oca_topk.yaml]
experiment:
  name: ablation_design
  protocol: standard
  baselines: [matr]
  variants: [oca, oca_topk, oca_raw]
  targets: [source]
  tables: [ablation_design]
  seeds: null              # training seeds, one chain each (e.g. [0,1,2]); null = the run's seed
  min_test_pairs: 1        # each target's test pairs at least, checked before anything trains
