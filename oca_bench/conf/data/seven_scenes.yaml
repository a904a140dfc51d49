# Microsoft 7-Scenes, raw download (oca_bench.data.formats.seven_scenes): <root>/<scene>/seq-XX/
# frame-NNNNNN.{color.png,depth.png,pose.txt} + <scene>/{TrainSplit,TestSplit}.txt.
# Depth-camera intrinsics 585/585/320/240 for both images (7-Scenes colour is not registered
# to its depth; see the module doc). Pairs are built from the frames and cached.
format: seven_scenes
dataset: seven_scenes       # which dataset (the runs' oca_bench.target tag); format: its reader
synthetic: false
root: ???                   # e.g. source.root=/data/7scenes
split_protocol: auto        # auto: official, but all (every pair in test) for a target of a
                            # zero_shot experiment, never trained on.
                            # official: TrainSplit / TestSplit (none, as in 3DMatch copies: by
                            # sequence); temporal: each sequence cut in time, train 0.7 / test
                            # 0.3 (pairs.temporal_train_fraction / _test_fraction), e.g. for a
                            # flat folder of frames (tsdf-fusion-python's data/)
on_bad_frame: skip
pairs: {}
