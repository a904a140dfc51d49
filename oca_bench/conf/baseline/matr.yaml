# 2D3D-MATR (Li et al., ICCV 2023): the shared skeleton itself, no change at any hook.
# oca_bench/models/baselines/matr.py, oca_bench/models/skeleton.py; reference/matr.md §2-§5.
name: matr
label: Matr
schedule: one_stage
adapter: {}
