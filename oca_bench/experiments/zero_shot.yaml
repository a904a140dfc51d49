# Published numbers of the OCA paper (An et al., "OCA: ODE-Driven Cross-Attention for Image-to-Point-Cloud Registration"), Table 5, LaTeX label table:exp_5.
name: zero_shot
paper_label: Table 5
tex_label: "table:exp_5"
caption: Zero-shot evaluation, four baselines x {X+Ref, X+OCA, X+Zero-OCA}, trained on 7-Scenes, tested on ScanNet.
experiment: zero_shot
command: python -m oca_bench +experiment=zero_shot
protocol: zero_shot
source: seven_scenes
target: scannet
metrics:
  - {name: IR, unit: fraction, better: higher, description: "inlier ratio, 5 cm threshold"}
  - {name: RR, unit: fraction, better: higher, description: "registration recall, RMSE < 10 cm"}
units: {IR: fraction, RR: fraction}
rows:
  baselines: [matr, flow_i2p, bridge, ldf_i2p]
  variants: [ref, oca, zero_oca]
values:
  - {baseline: matr, variant: ref, IR: 0.259, RR: 0.184}
  - {baseline: matr, variant: oca, IR: 0.253, RR: 0.217}
  - {baseline: matr, variant: zero_oca, IR: 0.215, RR: 0.276}
  - {baseline: flow_i2p, variant: ref, IR: 0.310, RR: 0.263}
  - {baseline: flow_i2p, variant: oca, IR: 0.287, RR: 0.342}
  - {baseline: flow_i2p, variant: zero_oca, IR: 0.210, RR: 0.414}
  - {baseline: bridge, variant: ref, IR: 0.330, RR: 0.224}
  - {baseline: bridge, variant: oca, IR: 0.307, RR: 0.342}
  - {baseline: bridge, variant: zero_oca, IR: 0.295, RR: 0.316}
  - {baseline: ldf_i2p, variant: ref, IR: 0.304, RR: 0.309}
  - {baseline: ldf_i2p, variant: oca, IR: 0.293, RR: 0.349}
  - {baseline: ldf_i2p, variant: zero_oca, IR: 0.210, RR: 0.428}
printed_gains:
  - {baseline: matr, variant: oca, metric: RR, relative_to: ref, gain_pct: 3}
  - {baseline: matr, variant: zero_oca, metric: RR, relative_to: ref, gain_pct: 9}
  - {baseline: flow_i2p, variant: oca, metric: RR, relative_to: ref, gain_pct: 8}
  - {baseline: flow_i2p, variant: zero_oca, metric: RR, relative_to: ref, gain_pct: 15}
  - {baseline: bridge, variant: oca, metric: RR, relative_to: ref, gain_pct: 12}
  - {baseline: bridge, variant: zero_oca, metric: RR, relative_to: ref, gain_pct: 9}
  - {baseline: ldf_i2p, variant: oca, metric: RR, relative_to: ref, gain_pct: 4}
  - {baseline: ldf_i2p, variant: zero_oca, metric: RR, relative_to: ref, gain_pct: 12}
# The IR decreases, which carry no superscript: IR(X+OCA or X+Zero-OCA) - IR(X+Ref) of the
# printed cells, in points (negative). The text (Sec. 5.2, Zero-shot comparisons) states them
# (quote: its words; "and thus IR is dropping"); the bold +Ref IR cells mark X+Ref as each
# block's best IR.
  - {baseline: matr, variant: oca, metric: IR, relative_to: ref, gain_pct: -0.6, quote: &t5 "It is also found that inlier ratios of OCA and Zero-OCA are smaller than the baseline."}
  - {baseline: matr, variant: zero_oca, metric: IR, relative_to: ref, gain_pct: -4.4, quote: *t5}
  - {baseline: flow_i2p, variant: oca, metric: IR, relative_to: ref, gain_pct: -2.3, quote: *t5}
  - {baseline: flow_i2p, variant: zero_oca, metric: IR, relative_to: ref, gain_pct: -10.0, quote: *t5}
  - {baseline: bridge, variant: oca, metric: IR, relative_to: ref, gain_pct: -2.3, quote: *t5}
  - {baseline: bridge, variant: zero_oca, metric: IR, relative_to: ref, gain_pct: -3.5, quote: *t5}
  - {baseline: ldf_i2p, variant: oca, metric: IR, relative_to: ref, gain_pct: -1.1, quote: *t5}
  - {baseline: ldf_i2p, variant: zero_oca, metric: IR, relative_to: ref, gain_pct: -9.4, quote: *t5}
notes: >-
  IR and RR printed as fractions in [0, 1]. The table is laid out as four 2x3 blocks (baseline
  name in the corner, rows IR and RR, columns +Ref, +OCA, +Zero-OCA); the plain baseline X is not
  reported, and CA-I2P is not part of this table. TYPO in the tex: the second metric row of the
  LDF-I2P block is labelled "IR" again; it is the RR row (it carries the RR gain superscripts and
  the text's "+12 %"), recorded here as RR. The Flow-I2P block's citation points to 2D3D-MATR
  (a citation typo, no effect on numbers). X+Zero-OCA is the X+Ref model with OCA inserted at test
  time only.
