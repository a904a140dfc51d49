# X+OCA (raw features): the X+OCA chain without strategy S2 (paper Sec. 4.2, Eq. 8): A = x yᵀ
# and X = x xᵀ, Y = y yᵀ from the raw features instead of the row-normalised ones.
name: oca_raw
suffix: "+OCA-raw"
continue_stage: true
train_oca: true
eval_oca: true
oca:                    # this variant's own OCA settings, over conf/oca
  normalise: false
