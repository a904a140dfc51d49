# Microsoft 7-Scenes, raw download (oca_bench.data.seven_scenes): <root>/<scene>/seq-XX/
# frame-NNNNNN.{color.png,depth.png,pose.txt} + <scene>/{TrainSplit,TestSplit}.txt.
# Depth-camera intrinsics 585/585/320/240 for both images (7-Scenes colour is not registered
# to its depth; see the module doc). Pairs are built from the frames and cached.
format: seven_scenes
synthetic: false
root: ???                   # e.g. source.root=/data/7scenes
split_protocol: official    # the official TrainSplit / TestSplit sequences
on_bad_frame: skip
pairs: {}
