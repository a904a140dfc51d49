# Diff-Reg (Wu et al., 2024) as the OCA paper's Table 6 compares it: modified by the OCA authors
# to denoise the attention matrix with a U-Net only, without metric depth (Appendix E). Our
# reconstruction: a small 2D U-Net over the coarse attention, T DDIM steps, MATR's losses.
# oca_bench/models/baselines/diff_reg.py.
# name = this file's stem = the adapter's registry name; label, schedule and note are the
# adapter class's (oca_bench.models.baselines); this file holds its keyword arguments only.
name: diff_reg
adapter:
  steps: 3          # reverse-diffusion (DDIM) steps T (guess)
  channels: 8       # U-Net width at full resolution (2x at the lower one) (guess)
