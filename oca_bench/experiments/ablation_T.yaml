# Published numbers of the OCA paper (An et al., "OCA: ODE-Driven Cross-Attention for Image-to-Point-Cloud Registration"), Table 7, LaTeX label table:exp_ab_1.
name: ablation_T
paper_label: Table 7
tex_label: "table:exp_ab_1"
caption: Ablation of the iteration number T, Matr+OCA on 7-Scenes (other parameters at their defaults).
experiment: ablation_T
command: python -m oca_bench +experiment=ablation_T
alt_commands:
  - python -m oca_bench +experiment=ablation -m oca.T=1,2,3,4,5
protocol: standard
source: seven_scenes
target: seven_scenes
param: {name: T, config_key: oca.T, default: 3, values: [1, 2, 3, 4, 5]}
metrics:
  - {name: IR, unit: fraction, better: higher, description: "inlier ratio, 5 cm threshold, mean over the 7 scenes"}
  - {name: RR, unit: fraction, better: higher, description: "registration recall, RMSE < 10 cm, mean over the 7 scenes"}
units: {IR: fraction, RR: fraction}
rows:
  baselines: [matr]
  variants: [oca]
values:
  - {baseline: matr, variant: oca, T: 1, IR: 0.571, RR: 0.489}
  - {baseline: matr, variant: oca, T: 2, IR: 0.554, RR: 0.510}
  - {baseline: matr, variant: oca, T: 3, IR: 0.501, RR: 0.552}
  - {baseline: matr, variant: oca, T: 4, IR: 0.433, RR: 0.575}
  - {baseline: matr, variant: oca, T: 5, IR: 0.415, RR: 0.539}
# The trends the text states (Sec. 5.4, "Attention propagating analysis"): the change of Matr+OCA
# from one T to another, the difference of the printed values in points, judged as a paired gain
# between the two rows.
trend_claims:
  - {metric: IR, from: 1, to: 4, gain_pct: -13.8, quote: &t7a 'When $T$ is increasing from $1$ to $4$, it is observed that the inlier ratio drops from 57.1\% to 43.3\% while the registration recall is improved from 48.9\% to 57.5\%.'}
  - {metric: RR, from: 1, to: 4, gain_pct: 8.6, quote: *t7a}
  - {metric: IR, from: 4, to: 5, gain_pct: -1.8, quote: &t7b 'When $T \geq 5$, $\mathbfA[T]$ has a risk of overfitting to some 2D-3D correspondences. It causes both drops.'}
  - {metric: RR, from: 4, to: 5, gain_pct: -3.6, quote: *t7b}
notes: >-
  IR and RR printed as fractions in [0, 1]. The shaded column T = 3 is the default and equals
  Matr+OCA of Table 1. The paper does not say whether each T was trained separately (two-stage
  recipe per value) or only evaluated with a different T; the text ("we adopt a discrete
  propagation scheme ... T and tau are crucial parameters") reads as retraining per value.
