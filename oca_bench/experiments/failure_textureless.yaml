# Published numbers of the OCA paper (An et al., "OCA: ODE-Driven Cross-Attention for Image-to-Point-Cloud Registration"), Fig. 8, LaTeX label fig:vis_app_failure.
name: failure_textureless
paper_label: Fig. 8
tex_label: "fig:vis_app_failure"
caption: Failure case of OCA in extremely texture-less scenes, Matr vs Matr+OCA (the IR of Matr+OCA drops to 7.6 %).
experiment: failure_textureless
command: python -m oca_bench +experiment=failure_textureless
protocol: zero_shot
source: seven_scenes
target: seven_scenes
metrics:
  - {name: IR, unit: fraction, better: higher, description: "inlier ratio, 5 cm threshold"}
  - {name: RR, unit: fraction, better: higher, description: "registration recall, RMSE < 10 cm (not printed)"}
units: {IR: fraction, RR: fraction}
rows:
  baselines: [matr]
  variants: [oca]
values:
  - {baseline: matr, variant: oca, IR: 0.076}
notes: >-
  A figure, not a table: its caption prints one number, "the IR of Matr+OCA decreases to
  7.6 %" (second column of the figure, one representative pair); Matr's own IR on that pair
  and any RR are not printed (RR is a column here for our measurements only), so Matr and Matr+Ref are measured cells without a paper value
  and no gain is printed. The text (Sec. 5, "Failure case analysis") reads it as the initial
  attention rho_sparse(A[0]) being wrong in scenes without texture, so that the ODE propagation
  amplifies the errors; the limitations paragraph contrasts it with the moderate (cross-dataset)
  and large (zero-shot) feature noise OCA is robust to. The paper does not say which dataset
  the scenes come from nor how the models were trained; the figure sits beside the 7-Scenes
  qualitative comparison and every model of the paper is trained on 7-Scenes, so
  oca_bench records it as 7-Scenes-trained models tested, without fine-tuning, on texture-less
  scenes of 7-Scenes' kind (protocol zero_shot, target seven_scenes: by default the synthetic
  `textureless` twin of the source scenes). The paper's 7.6 % is one pair; ours is the mean
  over the test pairs (per scene, then over scenes).
