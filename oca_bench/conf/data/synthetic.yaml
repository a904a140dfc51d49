# Synthetic indoor scenes (oca_bench.data.synthetic.generator) written in a real dataset's raw format and
# read back by that format's reader. With `root` set to a real dataset folder, the same node
# reads the real data in `format` instead (nothing is generated): e.g. source.root=/data/7scenes.
format: seven_scenes        # seven_scenes | tum | scannet | rgbd_v2 (the files written)
dataset: ${.format}         # which dataset it stands for (runs are tagged with it)
synthetic: true
domain: seven_scenes_like   # seven_scenes_like | scannet_like | tum_like | rgbd_v2_like | textureless
root: null                  # null = generate under ${paths.data}/<domain>-<format>-<scale>
# generation sizes come from the scale (conf/scale/*.yaml, data.synthetic_*)
scenes: ${scale.data.synthetic_scenes}
sequences_per_scene: ${scale.data.synthetic_sequences}
frames: ${scale.data.synthetic_frames}   # per sequence
seed: 0                     # generator seed (the scenes); the run's seed drives sampling
split_protocol: auto        # auto: official, also for a zero_shot target: generated data keeps
                            # its fixed test split (the default tables' numbers, keys and time
                            # rest on it); with a root (real data) a zero_shot target is all.
                            # official (7-Scenes split files / by sequence) | temporal (each
                            # sequence cut in time, 0.7 / 0.3) | finetune (1:10) | all (every
                            # pair in test)
on_bad_frame: skip          # skip (counted, logged, reported) | raise
# Overrides of oca_bench.data.pair_dataset.build_pair_datasets arguments; the defaults come from the
# scale's data section (fragment_frames, fragment_voxel_m, image_stride, max_image_offset,
# overlap_threshold, corr_radius_3d_m, corr_radius_2d_px, ...).
pairs: {}
