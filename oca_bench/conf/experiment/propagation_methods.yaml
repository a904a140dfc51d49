# @package _global_
# Table 6: other propagation methods in the OCA slot, on TUM under the fine-tuning protocol
# (pretrained on the source, fine-tuned on TUM's training split (1:10), tested on its test split;
# Matr+OCA's numbers are Table 3's). Rows: Matr+OCA, Matr+Simple DDPM, Matr+Simple FM (the OCA
# chain with oca.form=simple_ddpm | simple_fm: conf/variant/simple_*.yaml, oca_bench/oca_forms.py)
# and Diff-Reg (the U-Net-only modification of Appendix E: models/baselines/diff_reg.py).
#   python -m oca_bench +experiment=propagation_methods [targets.tum.root=/data/tum]
defaults:
  - /data@targets.tum: synthetic

targets:
  tum:
    format: tum
    domain: tum_like

experiment:
  name: propagation_methods
  protocol: fine_tuning
  baselines: [matr, diff_reg]
  variants: [oca, simple_ddpm, simple_fm, base]
  cells: [matr/oca, matr/simple_ddpm, matr/simple_fm, diff_reg/base]   # Table 6's four rows
  targets: [tum]
  tables: [propagation_methods]
  seeds: null              # training seeds, one chain each (e.g. [0,1,2]); null = the run's seed
  min_test_pairs: 1        # each target's test pairs at least, checked before anything trains
