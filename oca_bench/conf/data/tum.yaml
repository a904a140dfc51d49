# TUM RGB-D (oca_bench.data.formats.tum): <root>/<sequence>/{rgb.txt,depth.txt,groundtruth.txt,rgb/,depth/}.
# Colour / depth associated within 0.02 s, poses interpolated at the colour time (see the module doc).
format: tum
dataset: tum                # which dataset (the runs' oca_bench.target tag); format: its reader
synthetic: false
root: ???                   # e.g. targets.tum.root=/data/tum
split_protocol: auto        # auto: official (no official split: by sequence, see
                            # oca_bench.data.pairs), but all (every pair in test) for a target
                            # of a zero_shot experiment, never trained on; or temporal
on_bad_frame: skip
# K of the sequences (a sequence's camera-intrinsics.txt wins): by_camera = TUM's advice, the ROS
# default 525/525/319.5/239.5 for fr1/fr2 (depth registered by OpenNI's factory calibration,
# colour distorted), fr3's calibrated pinhole for fr3 | calibrated = each camera's calibrated
# colour K (fr1 517.3/516.5/318.6/255.3, fr2 520.9/521.0/325.1/249.7) | ros_default = 525 for all.
# It enters the data identity and the pair index key (docs/datasets.md#tum-intrinsics).
intrinsics: by_camera
pairs: {}
