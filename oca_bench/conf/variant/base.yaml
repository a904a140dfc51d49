# X: the baseline as published, trained E1 epochs on the source (tau = 0), evaluated without OCA.
name: base
suffix: ""
continue_stage: false   # no second stage
train_oca: false        # OCA switched on during the continue stage
eval_oca: false         # OCA inserted at evaluation
