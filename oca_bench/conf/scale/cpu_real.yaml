# scale=cpu_real: scale=cpu's sizes with a training budget for real images (7-Scenes-like
# frames): the pretraining sees every training pair for 4 epochs (a one-sequence 7-Scenes copy:
# ~500 pairs, ~2000 steps) instead of 300 pairs for 2. Its recipe, cpu_real, is cpu_fast with a
# learning rate and decay sized for those 4 epochs. Synthetic data learns within scale=cpu's
# budget; real images do not (README "Real datasets").
defaults:
  - cpu
  - override /recipe@_global_.recipe: cpu_real
  - _self_

name: cpu_real
train:
  seeds: null                 # zero_shot's experiment.seeds (null: one chain, the run's seed)
  epochs_pretrain: 4          # E1
  max_train_pairs: null       # every training pair
