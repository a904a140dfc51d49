# Published numbers of the OCA paper (An et al., "OCA: ODE-Driven Cross-Attention for Image-to-Point-Cloud Registration"), Table 6, LaTeX label table:exp_6.
name: propagation_methods
paper_label: Table 6
tex_label: "table:exp_6"
caption: Comparison with other propagation-based methods (simple DDPM, simple flow matching, Diff-Reg) on TUM.
experiment: propagation_methods
command: python -m oca_bench +experiment=propagation_methods
protocol: fine_tuning
source: seven_scenes
target: tum
metrics:
  - {name: IR, unit: fraction, better: higher, description: "inlier ratio, 5 cm threshold"}
  - {name: RR, unit: fraction, better: higher, description: "registration recall, RMSE < 10 cm"}
units: {IR: fraction, RR: fraction}
rows:
  baselines: [matr, diff_reg]
  variants: [oca, simple_ddpm, simple_fm, base]
cells: [matr/oca, matr/simple_ddpm, matr/simple_fm, diff_reg/base]
# every alternative against Matr+OCA on the same test pairs (Diff-Reg across baselines)
gains_over: {"matr/simple_ddpm": "matr/oca", "matr/simple_fm": "matr/oca", "diff_reg/base": "matr/oca"}
values:
  - {method: "Matr+OCA", baseline: matr, variant: oca, IR: 0.703, RR: 0.705}
  - {method: "Matr+Simple DDPM", baseline: matr, variant: simple_ddpm, IR: 0.465, RR: 0.460}
  - {method: "Matr+Simple FM", baseline: matr, variant: simple_fm, IR: 0.448, RR: 0.459}
  - {method: "Diff-Reg", baseline: diff_reg, variant: base, IR: 0.623, RR: 0.602}
# The paper's claim, read off its values (Table 6 prints no gains): each alternative lies below
# Matr+OCA, by these differences of the printed numbers (points); quote: the words of Sec. 5.2
# ("Comparisons with other propagating methods") that claim it.
printed_gains:
  - {baseline: matr, variant: simple_ddpm, metric: IR, relative_to: matr/oca, gain_pct: -23.8, quote: &t6 "the proposed OCA module is more effective than the lightweight DDPM and FM models as well as Diff-Reg."}
  - {baseline: matr, variant: simple_ddpm, metric: RR, relative_to: matr/oca, gain_pct: -24.5, quote: *t6}
  - {baseline: matr, variant: simple_fm, metric: IR, relative_to: matr/oca, gain_pct: -25.5, quote: *t6}
  - {baseline: matr, variant: simple_fm, metric: RR, relative_to: matr/oca, gain_pct: -24.6, quote: *t6}
  - {baseline: diff_reg, variant: base, metric: IR, relative_to: matr/oca, gain_pct: -8.0, quote: *t6}
  - {baseline: diff_reg, variant: base, metric: RR, relative_to: matr/oca, gain_pct: -10.3, quote: *t6}
notes: >-
  The protocol is not stated; Matr+OCA's numbers are identical to Table 3 (fine-tuned on TUM), so
  the fine-tuning protocol is assumed. The paper gives no equations for its "simple" DDPM and
  flow matching ("as OCA is non-parametric, we implement the simple versions"): oca_bench's
  simple_ddpm / simple_fm forms are reconstructions (oca_bench/oca_forms.py). Diff-Reg was
  modified by the authors to denoise A with a U-Net only, without metric depth (Appendix E);
  oca_bench's diff_reg adapter is a reconstruction of that modification (no code is public).
  Gains of the three alternatives are over Matr+OCA on the same test pairs; the paper's
  "gains" are differences of its printed values.
