# Flow-I2P (An et al., IJCV 2025): 4 C-flow layers on the fine features, two-stage training.
# oca_bench/models/baselines/flow_i2p.py; docs/reference.md B1. OCA protocol: RGB + plain
# points (the original's normal / gradient inputs are dropped).
# FlowI2PAdapter.schedule = two_stage: stage 1 = Matr's pretraining (shared), then ceil(E1/2)
# epochs with C-flow on.
# name = this file's stem = the adapter's registry name; label, schedule and note are the
# adapter class's (oca_bench.models.baselines); this file holds its keyword arguments only.
name: flow_i2p
adapter:
  num_layers: 4
  tau: 0.2
  eps: 1.0e-4         # demo: 1e-6 with an explicit inverse (fragile); here a float64 solve
  self_term: true     # false = the lighter CovDiFF (cross term only)
