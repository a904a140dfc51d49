# X+Ref: X trained E2 more epochs with tau = 0 (same epochs and optimiser as X+OCA, no OCA).
name: ref
suffix: "+Ref"
continue_stage: true
train_oca: false
eval_oca: false
