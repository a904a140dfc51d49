# Published numbers of the OCA paper (An et al., "OCA: ODE-Driven Cross-Attention for Image-to-Point-Cloud Registration"), appendix Table 13, LaTeX label tab:ape_1.
name: geotransformer_3dmatch
paper_label: Table 13
tex_label: "tab:ape_1"
caption: OCA in 3D point-cloud registration, GeoTransformer vs GeoTransformer+OCA on 3DMatch, by number of sampled points (Appendix F).
experiment: null
command: null
protocol: standard
source: threedmatch
target: threedmatch
extra_names:
  baselines: [geotransformer]
  datasets: [threedmatch]
param: {name: num_points, config_key: null, default: null, values: [5000, 2500, 1000, 500, 250]}
metrics:
  - {name: IR, unit: percent, better: higher, description: "inlier ratio of 3D-3D correspondences (GeoTransformer's definition)"}
  - {name: RR, unit: percent, better: higher, description: "registration recall (GeoTransformer's 3DMatch definition)"}
units: {IR: percent, RR: percent}
rows:
  baselines: [geotransformer]
  variants: [base, oca]
values:
  - {baseline: geotransformer, variant: base, num_points: 5000, IR: 71.9, RR: 92.0}
  - {baseline: geotransformer, variant: base, num_points: 2500, IR: 75.2, RR: 91.8}
  - {baseline: geotransformer, variant: base, num_points: 1000, IR: 76.0, RR: 91.8}
  - {baseline: geotransformer, variant: base, num_points: 500, IR: 82.2, RR: 91.4}
  - {baseline: geotransformer, variant: base, num_points: 250, IR: 85.1, RR: 91.2}
  - {baseline: geotransformer, variant: oca, num_points: 5000, IR: 73.2, RR: 92.4}
  - {baseline: geotransformer, variant: oca, num_points: 2500, IR: 75.8, RR: 92.3}
  - {baseline: geotransformer, variant: oca, num_points: 1000, IR: 77.1, RR: 92.6}
  - {baseline: geotransformer, variant: oca, num_points: 500, IR: 82.7, RR: 91.7}
  - {baseline: geotransformer, variant: oca, num_points: 250, IR: 87.3, RR: 92.2}
notes: >-
  Appendix table, not regenerated (3D-3D registration, outside oca_bench's I2P scope). Unlike
  every other table this one prints percentages (71.9 %). Its number comes from the LaTeX
  counter (13th table environment; its label is tab:ape_1). GeoTransformer was pretrained, then
  GeoTransformer+OCA fine-tuned with the two-stage recipe of Sec. 5.1.
