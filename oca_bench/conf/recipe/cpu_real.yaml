# @package _global_
# recipe=cpu_real: recipe=cpu_fast with twice its learning rate and a slower decay, for
# 4-epoch pretraining (scale=cpu_real's default): the last epoch runs at 0.6^3 = 0.22x the
# first, as cpu_fast's second at 0.3x.
defaults:
  - cpu_fast
  - _self_

recipe: cpu_real
scale:
  train:
    lr: 1.2e-3
    lr_decay: 0.6             # per epoch; later stages resume it
