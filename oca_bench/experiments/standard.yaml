# Published numbers of the OCA paper (An et al., "OCA: ODE-Driven Cross-Attention for Image-to-Point-Cloud Registration"), Table 1, LaTeX label table:exp_1.
name: standard
paper_label: Table 1
tex_label: "table:exp_1"
caption: Standard evaluation, five baselines x {X, X+Ref, X+OCA}, trained and tested on 7-Scenes.
experiment: standard
command: python -m oca_bench +experiment=standard
protocol: standard
source: seven_scenes
target: seven_scenes
metrics:
  - {name: IR, unit: fraction, better: higher, description: "inlier ratio, 5 cm threshold, mean over the 7 scenes"}
  - {name: RR, unit: fraction, better: higher, description: "registration recall, RMSE < 10 cm, mean over the 7 scenes"}
units: {IR: fraction, RR: fraction}
rows:
  baselines: [matr, flow_i2p, bridge, ca_i2p, ldf_i2p]
  variants: [base, ref, oca]
values:
  - {baseline: matr, variant: base, IR: 0.453, RR: 0.472}
  - {baseline: matr, variant: ref, IR: 0.475, RR: 0.501}
  - {baseline: matr, variant: oca, IR: 0.501, RR: 0.552}
  - {baseline: flow_i2p, variant: base, IR: 0.469, RR: 0.511}
  - {baseline: flow_i2p, variant: ref, IR: 0.459, RR: 0.562}
  - {baseline: flow_i2p, variant: oca, IR: 0.530, RR: 0.596}
  - {baseline: bridge, variant: base, IR: 0.460, RR: 0.505}
  - {baseline: bridge, variant: ref, IR: 0.501, RR: 0.520}
  - {baseline: bridge, variant: oca, IR: 0.529, RR: 0.550}
  - {baseline: ca_i2p, variant: base, IR: 0.459, RR: 0.495}
  - {baseline: ca_i2p, variant: ref, IR: 0.503, RR: 0.534}
  - {baseline: ca_i2p, variant: oca, IR: 0.524, RR: 0.565}
  - {baseline: ldf_i2p, variant: base, IR: 0.446, RR: 0.541}
  - {baseline: ldf_i2p, variant: ref, IR: 0.487, RR: 0.551}
  - {baseline: ldf_i2p, variant: oca, IR: 0.525, RR: 0.591}
# The blue superscripts on the X+OCA RR cells: RR(X+OCA) - RR(X+Ref), in percentage points, rounded.
printed_gains:
  - {baseline: matr, variant: oca, metric: RR, relative_to: ref, gain_pct: 5}
  - {baseline: flow_i2p, variant: oca, metric: RR, relative_to: ref, gain_pct: 3}
  - {baseline: bridge, variant: oca, metric: RR, relative_to: ref, gain_pct: 3}
  - {baseline: ca_i2p, variant: oca, metric: RR, relative_to: ref, gain_pct: 3}
  - {baseline: ldf_i2p, variant: oca, metric: RR, relative_to: ref, gain_pct: 4}
# The IR gains, which carry no superscript: IR(X+OCA) - IR(X+Ref) of the printed cells, in
# points. The text (Sec. 5.2, Standard comparisons) claims them (quote: its words); the bold
# X+OCA IR cells mark them as each block's best.
  - {baseline: matr, variant: oca, metric: IR, relative_to: ref, gain_pct: +2.6, quote: &t1 "With the help of the OCA module, the IR and RR metrics of baselines are significantly improved."}
  - {baseline: flow_i2p, variant: oca, metric: IR, relative_to: ref, gain_pct: +7.1, quote: *t1}
  - {baseline: bridge, variant: oca, metric: IR, relative_to: ref, gain_pct: +2.8, quote: *t1}
  - {baseline: ca_i2p, variant: oca, metric: IR, relative_to: ref, gain_pct: +2.1, quote: *t1}
  - {baseline: ldf_i2p, variant: oca, metric: IR, relative_to: ref, gain_pct: +3.8, quote: *t1}
notes: >-
  The paper prints IR and RR as fractions in [0, 1] (0.552 means 55.2 %); its text and the blue
  gain superscripts speak in percent (percentage points). Only the mean over the seven scenes is
  published: there are no per-scene columns, so every value has scene = null. RRE and RTE are not
  reported in this table. Bridge and CA-I2P were re-implemented by the OCA authors on top of the
  2D3D-MATR architecture; Matr, Flow-I2P and LDF-I2P use the released code.
