# 2D3D-MATR's preprocessed benchmark (oca_bench.data.formats.matr_pkl): <root>/metadata/*.pkl,
# <root>/data/<scene>/{camera-intrinsics.txt, images, depth, .npy clouds}; the official pairs
# are used as they are (no fragments are built).
format: matr_pkl
dataset: seven_scenes       # which of 2D3D-MATR's datasets root holds: seven_scenes | rgbd_v2
synthetic: false
root: ???                   # e.g. source.root=/data/2D3DMATR/7Scenes
split_protocol: auto        # auto: official (the metadata's train / val / test), but all
                            # (the three in test) for a target of a zero_shot experiment;
                            # finetune: test cut 1:10
on_bad_frame: skip
pairs:
  # auto = 2D3D-MATR's own metadata filter for `dataset`: keep pairs with overlap >= 0.5 for
  # seven_scenes, all of them (null) for rgbd_v2; a number or null overrides it
  overlap_threshold: auto
