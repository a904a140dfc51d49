# Published numbers of the OCA paper (An et al., "OCA: ODE-Driven Cross-Attention for Image-to-Point-Cloud Registration"), Table 10, LaTeX label table:exp_ab_4.
name: ablation_omega
paper_label: Table 10
tex_label: "table:exp_ab_4"
caption: Parameter selection of the output weight omega, Matr+OCA on 7-Scenes.
experiment: ablation_omega
command: python -m oca_bench +experiment=ablation_omega
alt_commands:
  - python -m oca_bench +experiment=ablation -m oca.omega=0.05,0.10,0.15,0.20
protocol: standard
source: seven_scenes
target: seven_scenes
param: {name: omega, config_key: oca.omega, default: 0.10, values: [0.05, 0.10, 0.15, 0.20]}
metrics:
  - {name: IR, unit: fraction, better: higher, description: "inlier ratio, 5 cm threshold, mean over the 7 scenes"}
  - {name: RR, unit: fraction, better: higher, description: "registration recall, RMSE < 10 cm, mean over the 7 scenes"}
units: {IR: fraction, RR: fraction}
rows:
  baselines: [matr]
  variants: [oca]
values:
  - {baseline: matr, variant: oca, omega: 0.05, IR: 0.492, RR: 0.531}
  - {baseline: matr, variant: oca, omega: 0.10, IR: 0.501, RR: 0.552}
  - {baseline: matr, variant: oca, omega: 0.15, IR: 0.527, RR: 0.542}
  - {baseline: matr, variant: oca, omega: 0.20, IR: 0.511, RR: 0.525}
# The trend Appendix G states, read against the default omega = 0.10 ("performance": RR; IR
# rises from 0.10 to 0.20 in the printed cells).
trend_claims:
  - {metric: RR, from: 0.10, to: 0.20, gain_pct: -2.7, quote: 'As shown in Table 10, performance degrades for $\omega \geq 0.20$'}
notes: >-
  IR and RR printed as fractions in [0, 1]. The caption does not name the dataset; the ablation
  section says all ablations are on 7-Scenes with Matr as the baseline. The shaded column
  omega = 0.10 is the default and equals Matr+OCA of Table 1. Appendix G discusses this table
  without new numbers ("performance degrades for omega >= 0.20"; the table shows RR already
  falling from 0.10 to 0.15).
