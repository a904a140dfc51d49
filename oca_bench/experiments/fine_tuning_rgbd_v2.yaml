# Published numbers of the OCA paper (An et al., "OCA: ODE-Driven Cross-Attention for Image-to-Point-Cloud Registration"), Table 2, LaTeX label table:exp_2.
name: fine_tuning_rgbd_v2
paper_label: Table 2
tex_label: "table:exp_2"
caption: Fine-tuning evaluation, five baselines x {X, X+Ref, X+OCA}, pretrained on 7-Scenes, fine-tuned and tested on RGB-D Scenes v2.
experiment: fine_tuning
command: python -m oca_bench +experiment=fine_tuning
protocol: fine_tuning
source: seven_scenes
target: rgbd_v2
metrics:
  - {name: IR, unit: fraction, better: higher, description: "inlier ratio, 5 cm threshold"}
  - {name: RR, unit: fraction, better: higher, description: "registration recall, RMSE < 10 cm"}
units: {IR: fraction, RR: fraction}
rows:
  baselines: [matr, flow_i2p, bridge, ca_i2p, ldf_i2p]
  variants: [base, ref, oca]
values:
  - {baseline: matr, variant: base, IR: 0.341, RR: 0.457}
  - {baseline: matr, variant: ref, IR: 0.372, RR: 0.498}
  - {baseline: matr, variant: oca, IR: 0.375, RR: 0.537}
  - {baseline: flow_i2p, variant: base, IR: 0.361, RR: 0.547}
  - {baseline: flow_i2p, variant: ref, IR: 0.379, RR: 0.573}
  - {baseline: flow_i2p, variant: oca, IR: 0.387, RR: 0.580}
  - {baseline: bridge, variant: base, IR: 0.333, RR: 0.490}
  - {baseline: bridge, variant: ref, IR: 0.350, RR: 0.510}
  - {baseline: bridge, variant: oca, IR: 0.354, RR: 0.529}
  - {baseline: ca_i2p, variant: base, IR: 0.349, RR: 0.533}
  - {baseline: ca_i2p, variant: ref, IR: 0.335, RR: 0.546}
  - {baseline: ca_i2p, variant: oca, IR: 0.362, RR: 0.583}
  - {baseline: ldf_i2p, variant: base, IR: 0.325, RR: 0.501}
  - {baseline: ldf_i2p, variant: ref, IR: 0.340, RR: 0.527}
  - {baseline: ldf_i2p, variant: oca, IR: 0.370, RR: 0.540}
printed_gains:
  - {baseline: matr, variant: oca, metric: RR, relative_to: ref, gain_pct: 4}
  - {baseline: flow_i2p, variant: oca, metric: RR, relative_to: ref, gain_pct: 1}
  - {baseline: bridge, variant: oca, metric: RR, relative_to: ref, gain_pct: 2}
  - {baseline: ca_i2p, variant: oca, metric: RR, relative_to: ref, gain_pct: 4}
  - {baseline: ldf_i2p, variant: oca, metric: RR, relative_to: ref, gain_pct: 1}
# The IR gains, which carry no superscript: IR(X+OCA) - IR(X+Ref) of the printed cells, in
# points. The text (Sec. 5.2, Fine-tuning comparisons) claims them (quote: its words); the bold
# X+OCA IR cells mark them as each block's best.
  - {baseline: matr, variant: oca, metric: IR, relative_to: ref, gain_pct: +0.3, quote: &t2 "As scenes on RGBD-v2 have less texture and sparser point clouds, the gains of OCA on five baselines are smaller compared with 7-Scenes."}
  - {baseline: flow_i2p, variant: oca, metric: IR, relative_to: ref, gain_pct: +0.8, quote: *t2}
  - {baseline: bridge, variant: oca, metric: IR, relative_to: ref, gain_pct: +0.4, quote: *t2}
  - {baseline: ca_i2p, variant: oca, metric: IR, relative_to: ref, gain_pct: +2.7, quote: *t2}
  - {baseline: ldf_i2p, variant: oca, metric: IR, relative_to: ref, gain_pct: +3.0, quote: *t2}
notes: >-
  IR and RR printed as fractions in [0, 1]. Train:test split of the target is 1:10. One
  `+experiment=fine_tuning` invocation regenerates Tables 2, 3 and 4 (targets rgbd_v2, tum,
  scannet). Only dataset means are published (no per-scene columns).
