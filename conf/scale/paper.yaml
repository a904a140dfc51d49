# scale=paper: 2D3D-MATR's published settings (reference/matr.md) and OCA's 25 + 7 epochs.
name: paper
data:
  image_hw: [480, 640]
  max_points: 30000
train:
  epochs_pretrain: 25
  epochs_continue: 7
  epochs_finetune: 7
  max_train_pairs: null
  max_test_pairs: null
model: {}
