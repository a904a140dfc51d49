# Bridge / B2-3Dnet (Cheng et al., AAAI 2025): GRL domain classifier, uncertainty-aware sampled
# tokens through a shared cross-only transformer, element-wise max distance, entropy hinge.
# oca_bench/models/baselines/bridge.py; docs/reference.md B2 (7-Scenes code values).
# name = this file's stem = the adapter's registry name; label, schedule and note are the
# adapter class's (oca_bench.models.baselines); this file holds its keyword arguments only.
name: bridge
adapter:
  levels: [0, 1]            # sampled pyramid levels (q2, q3)
  real_levels: []           # RGB-D V2 code: [2] adds q4 from the real level-2 features
  grl_lambda: 0.01          # RGB-D V2 code: 0.003
  gamma: 15.0               # entropy hinge floor, per level
  domain_weight: 1.0        # unstated by the authors
  mu_dropout: 0.5
  variance_activation: softplus   # RGB-D V2 code: relu
  num_blocks: 6
  num_heads: 4
  eval_sampling: seeded     # seeded (faithful) | mean (deterministic z = mu)
  eval_seed: 0
  released_domain_quirk: false    # true = the released code: domain loss never back-propagates
