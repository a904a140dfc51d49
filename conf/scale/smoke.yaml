# scale=smoke: tiny images and clouds for tests; a whole experiment table in about a minute.
name: smoke
data:
  image_hw: [48, 64]
  max_points: 1024
train:
  epochs_pretrain: 1
  epochs_continue: 1
  epochs_finetune: 1
  max_train_pairs: 4
  max_test_pairs: 3
model: {}
