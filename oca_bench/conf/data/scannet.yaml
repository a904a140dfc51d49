# ScanNet v2 as exported by SensReader (oca_bench.data.formats.scannet): <root>/sceneXXXX_XX/
# {color/,depth/,pose/,intrinsic/intrinsic_depth.txt}. Colour resized to the depth resolution;
# frames with -inf / NaN poses are skipped and counted.
format: scannet
dataset: scannet            # which dataset (the runs' oca_bench.target tag); format: its reader
synthetic: false
root: ???                   # e.g. targets.scannet.root=/data/scannet/exported
split_protocol: auto        # auto: official (by sequence), but all (every pair in test) for a
                            # target of a zero_shot experiment, never trained on; or temporal
on_bad_frame: skip
pairs: {}
