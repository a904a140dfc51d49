# CA-I2P (Cheng et al., ICCV 2025): IME (triplet + point self-attention), CMCF channel filtering
# with its covariance loss, GOS Sinkhorn selection of coarse matches.
# oca_bench/models/baselines/ca_i2p.py; docs/reference.md B3. No public code: most values
# below are guesses (see the module docstring).
# name = this file's stem = the adapter's registry name; label, schedule and note are the
# adapter class's (oca_bench.models.baselines); this file holds its keyword arguments only.
name: ca_i2p
adapter:
  kernel: 7                 # triplet-attention conv (guess: Triplet Attention's 7)
  repeats: 1                # CAA repeats X (unknown)
  cmcf_weight: 1.0          # lambda_1 (unknown)
  sinkhorn_eps: 0.1         # OT temperature (unknown)
  sinkhorn_iters: 10
  min_correspondences: 0     # > 0: top the one-to-one pairs up with the best entries of T*
                            # (the reference's fallback to 96; brings back many-to-one pairs)
