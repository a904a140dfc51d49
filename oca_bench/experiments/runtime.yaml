# Published numbers of the OCA paper (An et al., "OCA: ODE-Driven Cross-Attention for Image-to-Point-Cloud Registration"), Table 11, LaTeX label table:exp_ab_5.
name: runtime
paper_label: Table 11
tex_label: "table:exp_ab_5"
caption: Runtime analysis, inference time per image / point-cloud pair of Matr and Matr+OCA.
experiment: runtime
command: python -m oca_bench +experiment=runtime
protocol: standard
source: seven_scenes
target: seven_scenes
metrics:
  - {name: time_s, unit: s, better: lower, description: "inference time per pair in seconds"}
units: {time_s: s}
rows:
  baselines: [matr]
  variants: [base, oca]
values:
  - {baseline: matr, variant: base, time_s: 0.132}
  - {baseline: matr, variant: oca, time_s: 0.138}
# Sec. 5.4: "only costs 6ms" = 0.138 / 0.132 of Matr's time: OCA's cost is at most this ratio
# (forward time per pair, paired on the same test pairs).
ratio_claims:
  - {baseline: matr, variant: oca, metric: time_s, relative_to: base, ratio: 1.045, bound: at_most, quote: 'the propagation of assignment ODEs only costs 6ms, which verifies the efficiency of the OCA module.'}
notes: >-
  Measured by the authors on one NVIDIA GeForce RTX 3080 GPU (Sec. 5.1); the text reads the
  difference as "the propagation of assignment ODEs only costs 6ms". The paper does not state
  the dataset, input size or what the time includes (it sits in the ablation section, whose
  ablations use 7-Scenes; the paper's Sec. 5.1 gives images of 320x480, not 2D3D-MATR's 480x640, and up to 30k points); whether PnP-RANSAC
  is included is not said. Absolute times on other hardware are not comparable; the OCA
  overhead (difference or ratio) is.
