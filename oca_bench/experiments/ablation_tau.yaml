# Published numbers of the OCA paper (An et al., "OCA: ODE-Driven Cross-Attention for Image-to-Point-Cloud Registration"), Table 8, LaTeX label table:exp_ab_2.
name: ablation_tau
paper_label: Table 8
tex_label: "table:exp_ab_2"
caption: Ablation of the time step tau, Matr+OCA on 7-Scenes (other parameters at their defaults).
experiment: ablation_tau
command: python -m oca_bench +experiment=ablation_tau
alt_commands:
  - python -m oca_bench +experiment=ablation -m oca.tau=0.05,0.10,0.15,0.20,0.25
protocol: standard
source: seven_scenes
target: seven_scenes
param: {name: tau, config_key: oca.tau, default: 0.10, values: [0.05, 0.10, 0.15, 0.20, 0.25]}
metrics:
  - {name: IR, unit: fraction, better: higher, description: "inlier ratio, 5 cm threshold, mean over the 7 scenes"}
  - {name: RR, unit: fraction, better: higher, description: "registration recall, RMSE < 10 cm, mean over the 7 scenes"}
units: {IR: fraction, RR: fraction}
rows:
  baselines: [matr]
  variants: [oca]
values:
  - {baseline: matr, variant: oca, tau: 0.05, IR: 0.562, RR: 0.495}
  - {baseline: matr, variant: oca, tau: 0.10, IR: 0.501, RR: 0.552}
  - {baseline: matr, variant: oca, tau: 0.15, IR: 0.443, RR: 0.541}
  - {baseline: matr, variant: oca, tau: 0.20, IR: 0.400, RR: 0.497}
  - {baseline: matr, variant: oca, tau: 0.25, IR: 0.379, RR: 0.494}
# The trend the text states (Sec. 5.4): the largest tau registers fewer pairs than the default
# ("better performance": RR; IR is higher at tau = 0.05 than at 0.10).
trend_claims:
  - {metric: RR, from: 0.10, to: 0.25, gain_pct: -5.8, quote: 'A large $\tau$ causes the instability of the assignment ODE, so we set $\tau$ to $0.10$ for better performance.'}
notes: >-
  IR and RR printed as fractions in [0, 1]. The shaded column tau = 0.10 is the default and
  equals Matr+OCA of Table 1.
