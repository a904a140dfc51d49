# scale=cpu (the default): sized for a 2-core laptop CPU, as the OCA demo (12x16 coarse grid).
# Sections: data.* (owned by the data layer), model.* (the skeleton), train.* (stages/experiments).
name: cpu
data:
  image_hw: [120, 160]
  max_points: 4096
train:
  epochs_pretrain: 6     # E1 (paper: 25)
  epochs_continue: 2     # E2 (paper: 7)
  epochs_finetune: 2
  max_train_pairs: null
  max_test_pairs: null
model: {}
