# Published numbers of the OCA paper (An et al., "OCA: ODE-Driven Cross-Attention for Image-to-Point-Cloud Registration"), Table 4, LaTeX label table:exp_4.
name: fine_tuning_scannet
paper_label: Table 4
tex_label: "table:exp_4"
caption: Fine-tuning evaluation, five baselines x {X, X+Ref, X+OCA}, pretrained on 7-Scenes, fine-tuned and tested on ScanNet.
experiment: fine_tuning
command: python -m oca_bench +experiment=fine_tuning
protocol: fine_tuning
source: seven_scenes
target: scannet
metrics:
  - {name: IR, unit: fraction, better: higher, description: "inlier ratio, 5 cm threshold"}
  - {name: RR, unit: fraction, better: higher, description: "registration recall, RMSE < 10 cm"}
units: {IR: fraction, RR: fraction}
rows:
  baselines: [matr, flow_i2p, bridge, ca_i2p, ldf_i2p]
  variants: [base, ref, oca]
values:
  - {baseline: matr, variant: base, IR: 0.342, RR: 0.664}
  - {baseline: matr, variant: ref, IR: 0.376, RR: 0.691}
  - {baseline: matr, variant: oca, IR: 0.387, RR: 0.711}
  - {baseline: flow_i2p, variant: base, IR: 0.386, RR: 0.763}
  - {baseline: flow_i2p, variant: ref, IR: 0.391, RR: 0.770}
  - {baseline: flow_i2p, variant: oca, IR: 0.442, RR: 0.789}
  - {baseline: bridge, variant: base, IR: 0.382, RR: 0.724}
  - {baseline: bridge, variant: ref, IR: 0.385, RR: 0.733}
  - {baseline: bridge, variant: oca, IR: 0.395, RR: 0.745}
  - {baseline: ca_i2p, variant: base, IR: 0.383, RR: 0.730}
  - {baseline: ca_i2p, variant: ref, IR: 0.408, RR: 0.739}
  - {baseline: ca_i2p, variant: oca, IR: 0.439, RR: 0.743}
  - {baseline: ldf_i2p, variant: base, IR: 0.392, RR: 0.697}
  - {baseline: ldf_i2p, variant: ref, IR: 0.422, RR: 0.744}
  - {baseline: ldf_i2p, variant: oca, IR: 0.461, RR: 0.783}
printed_gains:
  - {baseline: matr, variant: oca, metric: RR, relative_to: ref, gain_pct: 2}
  - {baseline: flow_i2p, variant: oca, metric: RR, relative_to: ref, gain_pct: 2}
  - {baseline: bridge, variant: oca, metric: RR, relative_to: ref, gain_pct: 1}
  - {baseline: ca_i2p, variant: oca, metric: RR, relative_to: ref, gain_pct: 1}
  - {baseline: ldf_i2p, variant: oca, metric: RR, relative_to: ref, gain_pct: 4}
# The IR gains, which carry no superscript: IR(X+OCA) - IR(X+Ref) of the printed cells, in
# points. The text (Sec. 5.2, Fine-tuning comparisons) claims them (quote: its words); the bold
# X+OCA IR cells mark them as each block's best.
  - {baseline: matr, variant: oca, metric: IR, relative_to: ref, gain_pct: +1.1, quote: &t4 "In particular, X+OCA outperforms all other approaches and obtains state-of-the-art performance."}
  - {baseline: flow_i2p, variant: oca, metric: IR, relative_to: ref, gain_pct: +5.1, quote: *t4}
  - {baseline: bridge, variant: oca, metric: IR, relative_to: ref, gain_pct: +1.0, quote: *t4}
  - {baseline: ca_i2p, variant: oca, metric: IR, relative_to: ref, gain_pct: +3.1, quote: *t4}
  - {baseline: ldf_i2p, variant: oca, metric: IR, relative_to: ref, gain_pct: +3.9, quote: *t4}
notes: >-
  IR and RR printed as fractions in [0, 1]. Train:test split of the target is 1:10. The CA-I2P
  gain is printed +1 % although 0.743 - 0.739 = 0.4 points. Only dataset means are published
  (no per-scene columns).
