# Published numbers of the OCA paper (An et al., "OCA: ODE-Driven Cross-Attention for Image-to-Point-Cloud Registration"), Table 3, LaTeX label table:exp_3.
name: fine_tuning_tum
paper_label: Table 3
tex_label: "table:exp_3"
caption: Fine-tuning evaluation, five baselines x {X, X+Ref, X+OCA}, pretrained on 7-Scenes, fine-tuned and tested on TUM.
experiment: fine_tuning
command: python -m oca_bench +experiment=fine_tuning
protocol: fine_tuning
source: seven_scenes
target: tum
metrics:
  - {name: IR, unit: fraction, better: higher, description: "inlier ratio, 5 cm threshold"}
  - {name: RR, unit: fraction, better: higher, description: "registration recall, RMSE < 10 cm"}
units: {IR: fraction, RR: fraction}
rows:
  baselines: [matr, flow_i2p, bridge, ca_i2p, ldf_i2p]
  variants: [base, ref, oca]
values:
  - {baseline: matr, variant: base, IR: 0.568, RR: 0.472}
  - {baseline: matr, variant: ref, IR: 0.629, RR: 0.647}
  - {baseline: matr, variant: oca, IR: 0.703, RR: 0.705}
  - {baseline: flow_i2p, variant: base, IR: 0.666, RR: 0.677}
  - {baseline: flow_i2p, variant: ref, IR: 0.703, RR: 0.732}
  - {baseline: flow_i2p, variant: oca, IR: 0.737, RR: 0.775}
  - {baseline: bridge, variant: base, IR: 0.653, RR: 0.716}
  - {baseline: bridge, variant: ref, IR: 0.716, RR: 0.761}
  - {baseline: bridge, variant: oca, IR: 0.744, RR: 0.806}
  - {baseline: ca_i2p, variant: base, IR: 0.668, RR: 0.705}
  - {baseline: ca_i2p, variant: ref, IR: 0.705, RR: 0.743}
  - {baseline: ca_i2p, variant: oca, IR: 0.744, RR: 0.778}
  - {baseline: ldf_i2p, variant: base, IR: 0.627, RR: 0.636}
  - {baseline: ldf_i2p, variant: ref, IR: 0.643, RR: 0.675}
  - {baseline: ldf_i2p, variant: oca, IR: 0.710, RR: 0.764}
printed_gains:
  - {baseline: matr, variant: oca, metric: RR, relative_to: ref, gain_pct: 8}
  - {baseline: flow_i2p, variant: oca, metric: RR, relative_to: ref, gain_pct: 4}
  - {baseline: bridge, variant: oca, metric: RR, relative_to: ref, gain_pct: 4}
  - {baseline: ca_i2p, variant: oca, metric: RR, relative_to: ref, gain_pct: 3}
  - {baseline: ldf_i2p, variant: oca, metric: RR, relative_to: ref, gain_pct: 9}
# The IR gains, which carry no superscript: IR(X+OCA) - IR(X+Ref) of the printed cells, in
# points. The text (Sec. 5.2, Fine-tuning comparisons) claims them (quote: its words); the bold
# X+OCA IR cells mark them as each block's best.
  - {baseline: matr, variant: oca, metric: IR, relative_to: ref, gain_pct: +7.4, quote: &t3 "On the TUM dataset, the improvements from the OCA module are significant."}
  - {baseline: flow_i2p, variant: oca, metric: IR, relative_to: ref, gain_pct: +3.4, quote: *t3}
  - {baseline: bridge, variant: oca, metric: IR, relative_to: ref, gain_pct: +2.8, quote: *t3}
  - {baseline: ca_i2p, variant: oca, metric: IR, relative_to: ref, gain_pct: +3.9, quote: *t3}
  - {baseline: ldf_i2p, variant: oca, metric: IR, relative_to: ref, gain_pct: +6.7, quote: *t3}
notes: >-
  IR and RR printed as fractions in [0, 1]. Train:test split of the target is 1:10. AMBIGUITY:
  the printed gain for Matr+OCA is +8 % (and the text says "exceeds 8%"), but the printed cells
  give RR(Matr+OCA) - RR(Matr+Ref) = 0.705 - 0.647 = 5.8 points; every other gain in Tables 1-5
  matches the OCA - Ref difference. Either a cell or the superscript is wrong; both are kept as
  printed. Matr and Matr+OCA reappear, identical, in Tables 6 and 12. Only dataset means are
  published (no per-scene columns).
