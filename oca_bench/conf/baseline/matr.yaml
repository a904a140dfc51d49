# 2D3D-MATR (Li et al., ICCV 2023): the shared skeleton itself, no change at any hook.
# oca_bench/models/baselines/matr.py, oca_bench/models/skeleton.py; docs/reference.md M2-M5.
# name = this file's stem = the adapter's registry name; label, schedule and note are the
# adapter class's (oca_bench.models.baselines); this file holds its keyword arguments only.
name: matr
adapter: {}
