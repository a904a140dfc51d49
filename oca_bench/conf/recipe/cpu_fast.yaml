# @package _global_
# recipe=cpu_fast: a recipe for short CPU schedules (a few hundred steps per stage), the
# default of scale=cpu. Not MATR's: its fine loss, fine threshold, learning rate and decay, PnP
# method, and Bridge / CA-I2P trained as second stages. Every key of recipe/matr.yaml is set
# (see there for what each means).
recipe: cpu_fast
scale:
  train:
    lr: 6.0e-4
    lr_decay: 0.3             # per epoch; with E1 = 2 the last epoch runs at 0.3x the first, as
                              # the paper's 25th at 0.95^24 = 0.29x; later stages resume it
    weight_decay: 1.0e-6      # as MATR
    start_from_matr: [bridge, ca_i2p]   # these start from Matr's pretraining stage and train
                                        # ceil(E1 / 2) more epochs, as Flow-I2P does
  model:
    grayscale: false          # OCA protocol: RGB input
    loss:
      coarse_weight: 1.0
      fine_weight: 1.0
      coarse:                 # as MATR
        kind: circle
        positive_overlap: 0.3
        negative_overlap: 0.2
        log_scale: 40.0
        pos_margin: 0.1
        neg_margin: 1.4
        temperature: 0.1          # infonce only
        matr_overlap_bug: false
      fine:                   # unused: fine_patches replaces MATR's fine term (its radii stay)
        kind: circle
        max_correspondences: 256
        log_scale: 24.0
        pos_margin: 0.1
        neg_margin: 1.4
        temperature: 0.1
      # the fine term: InfoNCE over the pixels x points of up to max_patches GT patch pairs
      # (the test-time fine-matching task; losses.FinePatchLoss) instead of MATR's image-wide
      # GT pairs; its radii are scale.model.loss.fine's
      fine_patches:
        kind: infonce
        max_patches: 128
        temperature: 0.05
        min_overlap: 0.3          # GT patch pairs overlapping at least this
        log_scale: 24.0           # circle kind only
        pos_margin: 0.1           # circle kind only
        neg_margin: 1.4           # circle kind only
  eval:
    coarse_topk: 3            # as MATR
    coarse_threshold: 0.75    # as MATR
    num_correspondences: 256  # coarse-to-fine matches per pair (MATR: 96)
    fine_topk: 1              # as MATR
    fine_threshold: 0.6       # (cos + 1) / 2; MATR: 0.75
    pnp_method: usac          # OpenCV USAC (P3P + MSAC); MATR: ransac
    pnp_refine: true          # Levenberg-Marquardt on the inliers after the robust fit
