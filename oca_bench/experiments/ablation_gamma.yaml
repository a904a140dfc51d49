# Published numbers of the OCA paper (An et al., "OCA: ODE-Driven Cross-Attention for Image-to-Point-Cloud Registration"), Table 9, LaTeX label table:exp_ab_3.
name: ablation_gamma
paper_label: Table 9
tex_label: "table:exp_ab_3"
caption: Parameter selection of the softmax temperature gamma, Matr+OCA on 7-Scenes.
experiment: ablation_gamma
command: python -m oca_bench +experiment=ablation_gamma
alt_commands:
  - python -m oca_bench +experiment=ablation -m oca.gamma=1,2,4,8
protocol: standard
source: seven_scenes
target: seven_scenes
param: {name: gamma, config_key: oca.gamma, default: 2, values: [1, 2, 4, 8]}
metrics:
  - {name: IR, unit: fraction, better: higher, description: "inlier ratio, 5 cm threshold, mean over the 7 scenes"}
  - {name: RR, unit: fraction, better: higher, description: "registration recall, RMSE < 10 cm, mean over the 7 scenes"}
units: {IR: fraction, RR: fraction}
rows:
  baselines: [matr]
  variants: [oca]
values:
  - {baseline: matr, variant: oca, gamma: 1, IR: 0.531, RR: 0.527}
  - {baseline: matr, variant: oca, gamma: 2, IR: 0.501, RR: 0.552}
  - {baseline: matr, variant: oca, gamma: 4, IR: 0.472, RR: 0.561}
  - {baseline: matr, variant: oca, gamma: 8, IR: 0.435, RR: 0.532}
# The trends Appendix G states: from gamma 1 to 4 IR falls and RR rises; beyond 4 both fall.
trend_claims:
  - {metric: IR, from: 1, to: 4, gain_pct: -5.9, quote: &t9a 'This results in a decrease in Inlier Ratio (IR) but an improvement in Registration Recall (RR).'}
  - {metric: RR, from: 1, to: 4, gain_pct: 3.4, quote: *t9a}
  - {metric: IR, from: 4, to: 8, gain_pct: -3.7, quote: &t9b 'Consequently, both IR and RR decline for $\gamma > 4$.'}
  - {metric: RR, from: 4, to: 8, gain_pct: -2.9, quote: *t9b}
notes: >-
  IR and RR printed as fractions in [0, 1]. The caption does not name the dataset; the ablation
  section says all ablations are on 7-Scenes with Matr as the baseline. The shaded column
  gamma = 2 is the default and equals Matr+OCA of Table 1. Appendix G (the "gamma / omega
  analysis") discusses this table and Table 10 but adds no numbers: it says IR falls and RR rises
  as gamma goes from 1 to 4, and both fall beyond 4.
