# 2D3D-MATR's preprocessed benchmark (oca_bench.data.matr_pkl): <root>/metadata/*.pkl,
# <root>/data/<scene>/{camera-intrinsics.txt, images, depth, .npy clouds}; the official pairs
# are used as they are (no fragments are built).
format: matr_pkl
synthetic: false
root: ???                   # e.g. source.root=/data/2D3DMATR/7Scenes
split_protocol: official    # the metadata's train / val / test (finetune: test cut 1:10)
on_bad_frame: skip
pairs:
  overlap_threshold: null   # 2D3D-MATR filters 7-Scenes at 0.5 (set 0.5 there), RGB-D V2 not at all
