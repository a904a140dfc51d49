# X+Zero-OCA: the X+Ref chain, no further training; OCA inserted at evaluation only.
name: zero_oca
suffix: "+Zero-OCA"
continue_stage: true
train_oca: false
eval_oca: true
