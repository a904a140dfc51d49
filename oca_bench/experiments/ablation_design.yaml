# OCA's design choices (paper Sec. 4.2, strategies S1 and S2): not a table of the paper, which
# argues for both choices in the text but prints no numbers for them (published: false).
name: ablation_design
paper_label: Sec. 4.2
caption: Design choices of OCA on 7-Scenes, Matr+OCA (softmax(gamma A), row-normalised A) vs top-K pruning of rho(A) (S1) and A from raw features (no S2).
experiment: ablation_design
command: python -m oca_bench +experiment=ablation_design
protocol: standard
source: seven_scenes
target: seven_scenes
published: false
metrics:
  - {name: IR, unit: fraction, better: higher, description: "inlier ratio, 5 cm threshold, mean over the scenes"}
  - {name: RR, unit: fraction, better: higher, description: "registration recall, RMSE < 10 cm, mean over the scenes"}
units: {IR: fraction, RR: fraction}
rows:
  baselines: [matr]
  variants: [oca, oca_topk, oca_raw]
gains_over: {oca_topk: oca, oca_raw: oca}
values: []
# what Sec. 4.2 argues, in words only: each alternative does worse than Matr+OCA's choice
argued_gains:
  - {baseline: matr, variant: oca_topk, metric: IR, relative_to: oca, sign: "-", quote: "this scheme risks gradient vanishing in the initial training phase"}
  - {baseline: matr, variant: oca_topk, metric: RR, relative_to: oca, sign: "-", quote: "this scheme risks gradient vanishing in the initial training phase"}
  - {baseline: matr, variant: oca_raw, metric: IR, relative_to: oca, sign: "-", quote: "Eq. 8 [A from L2-normalised features] is more accurate than Eq. 4"}
  - {baseline: matr, variant: oca_raw, metric: RR, relative_to: oca, sign: "-", quote: "Eq. 8 [A from L2-normalised features] is more accurate than Eq. 4"}
notes: >-
  Sec. 4.2, S1: top-K pruning, rho_sparse(A) = norm_row(prune(softmax(A), K)), "risks gradient
  vanishing in the initial training phase, since the correct correspondence easily does not
  belong to the top-K elements"; the paper uses softmax(gamma A) instead. oca_topk prunes
  softmax(gamma A) with the layer's gamma (2) and K = 8. S2: A from L2-normalised features (Eq. 8)
  "is more accurate" than from the raw ones (Eq. 4); oca_raw uses the raw features in A, X and Y.
  Gains are each variant's paired difference from Matr+OCA on the same test pairs.
