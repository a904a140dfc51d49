# LDF-I2P (proxy) -- NOT the published method (Peng et al., IEEE TIM 2025), whose description is
# not available. Proxy: Matr + a MinCD-PnP-style keypoint-learning head on the fine features.
# oca_bench/models/baselines/ldf_i2p.py; docs/reference.md B4.
# LDFI2PProxyAdapter.schedule = two_stage: stage 1 = Matr's pretraining (shared), then
# ceil(E1/2) epochs with the keypoint losses.
# name = this file's stem = the adapter's registry name; label, schedule and note are the
# adapter class's (oca_bench.models.baselines); this file holds its keyword arguments only.
name: ldf_i2p
adapter:
  key_weight: 0.2
  circle_weight: 0.16
  alpha: 1.0
  max_corners: 4096
  corner_quality: 0.001
  corner_min_distance: 1.0
  radii_px: [1.0, 3.0]
  visibility_tol_m: 0.0375  # guess: occluded points get label 0; null = no depth test
  detect_threshold: 0.35
  min_detected: 1000        # MinCD's value; scale configs may lower it for small clouds
  pos_radius_m: 0.0375
  neg_radius_m: 0.1
  max_pairs: 256
  log_scale: 24.0
