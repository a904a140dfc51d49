# X+Simple FM (Table 6): the X+OCA chain with the OCA slot propagating A as a simple flow
# matching: Euler steps along the straight path from a fixed noise draw toward the estimate
# x̂ŷᵀ (our reconstruction, oca_bench/oca_forms.py).
name: simple_fm
suffix: "+Simple FM"
continue_stage: true
train_oca: true
eval_oca: true
oca:                    # this variant's own OCA settings, over conf/oca
  form: simple_fm
