# Flow-I2P (An et al., IJCV 2025): 4 C-flow layers on the fine features, two-stage training.
# oca_bench/models/baselines/flow_i2p.py; reference/baselines.md §1. OCA protocol: RGB + plain
# points (the original's normal / gradient inputs are dropped).
name: flow_i2p
label: Flow-I2P
schedule: two_stage   # stage 1 = Matr's pretraining (shared), then ceil(E1/2) epochs with C-flow on
adapter:
  num_layers: 4
  tau: 0.2
  eps: 1.0e-4         # demo: 1e-6 with an explicit inverse (fragile); here a float64 solve
  self_term: true     # false = the lighter CovDiFF (cross term only)
