# RGB-D Scenes Dataset v2 (oca_bench.data.formats.rgbd_v2): <root>/imgs/scene_XX/NNNNN-{color,depth}.png
# and <root>/pc/XX.pose (qw qx qy qz tx ty tz per frame). Kinect intrinsics 570.3/320/240.
format: rgbd_v2
dataset: rgbd_v2            # which dataset (the runs' oca_bench.target tag); format: its reader
synthetic: false
root: ???                   # e.g. targets.rgbd_v2.root=/data/rgbd-scenes-v2
split_protocol: auto        # auto: official (by sequence: scenes 01-08 train, 09-10 val,
                            # 11-14 test), but all (every pair in test) for a target of a
                            # zero_shot experiment, never trained on; or temporal
on_bad_frame: skip
pairs: {}
