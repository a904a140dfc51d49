# TUM RGB-D (oca_bench.data.formats.tum): <root>/<sequence>/{rgb.txt,depth.txt,groundtruth.txt,rgb/,depth/}.
# Colour / depth associated within 0.02 s, poses interpolated at the colour time; intrinsics by
# freiburg camera (ROS default 525 for fr1/fr2, calibrated for fr3; see the module doc).
format: tum
dataset: tum                # which dataset (the runs' oca_bench.target tag); format: its reader
synthetic: false
root: ???                   # e.g. targets.tum.root=/data/tum
split_protocol: official    # no official split: by sequence (oca_bench.data.pairs); or temporal
on_bad_frame: skip
pairs: {}
