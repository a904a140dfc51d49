# Published numbers of the OCA paper (An et al., "OCA: ODE-Driven Cross-Attention for Image-to-Point-Cloud Registration"), Table 12, LaTeX label table:exp_extend_1.
name: prior_knowledge
paper_label: Table 12
tex_label: "table:exp_extend_1"
caption: Comparison with the prior-knowledge-based Top-I2P (with and without OCA) on TUM (Appendix F).
experiment: null
command: null
protocol: fine_tuning
source: seven_scenes
target: tum
extra_names:
  baselines: [top_i2p]
metrics:
  - {name: IR, unit: fraction, better: higher, description: "inlier ratio, 5 cm threshold"}
  - {name: RR, unit: fraction, better: higher, description: "registration recall, RMSE < 10 cm"}
units: {IR: fraction, RR: fraction}
rows:
  baselines: [matr, top_i2p]
  variants: [base, oca]
values:
  - {method: "Matr", baseline: matr, variant: base, IR: 0.568, RR: 0.472}
  - {method: "Matr+OCA", baseline: matr, variant: oca, IR: 0.703, RR: 0.705}
  - {method: "Top-I2P", baseline: top_i2p, variant: base, IR: 0.683, RR: 0.732}
  - {method: "Top-I2P+OCA", baseline: top_i2p, variant: oca, IR: 0.742, RR: 0.764}
notes: >-
  Appendix table, not regenerated (Top-I2P needs 2D and 3D Segment Anything priors). The
  protocol is not stated; the Matr rows are identical to Table 3 (fine-tuned on TUM), so the
  fine-tuning protocol is assumed for them.
