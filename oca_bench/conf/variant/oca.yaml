# X+OCA: the two-stage recipe: X (tau = 0), then E2 epochs with OCA on (tau from oca/), OCA at test.
name: oca
suffix: "+OCA"
continue_stage: true
train_oca: true
eval_oca: true
