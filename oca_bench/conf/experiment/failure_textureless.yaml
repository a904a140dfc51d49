# @package _global_
# Fig. 8: OCA's failure case in texture-less scenes (the paper: the IR of Matr+OCA drops to
# 7.6 %). Matr, Matr+Ref and Matr+OCA are trained on the source (7-Scenes; synthetic 7-Scenes-
# like scenes by default: the standard experiment's own stages, reused where trained) and tested
# without fine-tuning on texture-less scenes: by default the synthetic `textureless` domain, the
# source's very rooms, camera paths and depth maps repainted with white walls and uniform
# furniture (oca_bench.data.synthetic.paint.plain_paint), so that the test pairs differ from the
# source's test split in texture only (oca_bench.data.texture measures it). Every eval run logs
# the correspondence overlays of the first tracking.overlay_pairs test pairs (plots/corr_*.png,
# inliers green, outliers red; the same pairs for each variant) and, for Matr+OCA, the attention
# evolution (plots/oca_attention.png).
#   python -m oca_bench +experiment=failure_textureless [targets.textureless.root=/data/white_rooms]
defaults:
  - /data@targets.textureless: synthetic
  - override /baseline: matr   # one baseline: baseline.adapter.* overrides apply to it

targets:
  textureless:
    format: seven_scenes        # a real texture-less set in 7-Scenes' layout: set its root
    domain: textureless

tracking:
  overlay_pairs: 4              # the paper's figure shows a few pairs

experiment:
  name: failure_textureless
  protocol: zero_shot           # trained on the source, tested on other scenes, no fine-tuning
  baselines: [matr]
  variants: [base, ref, oca]
  targets: [textureless]
  tables: [failure_textureless]
  seeds: null              # training seeds, one chain each (e.g. [0,1,2]); null = the run's seed
  min_test_pairs: 1        # each target's test pairs at least, checked before anything trains
