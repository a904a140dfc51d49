# X+Simple DDPM (Table 6): the X+OCA chain (X with tau = 0, then E2 epochs with the layer on, the
# layer at test) with the OCA slot propagating A as a simple DDPM: a deterministic DDIM reverse
# process toward the estimate x̂ŷᵀ (our reconstruction, oca_bench/oca_forms.py).
name: simple_ddpm
suffix: "+Simple DDPM"
continue_stage: true
train_oca: true
eval_oca: true
oca:                    # this variant's own OCA settings, over conf/oca
  form: simple_ddpm
