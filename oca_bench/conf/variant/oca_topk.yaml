# X+OCA (top-K): the X+OCA chain with strategy S1's naive pruning (paper Sec. 4.2, Eq. 7 left):
# rho_sparse(A) = the K largest entries per row of softmax(gamma A), renormalised, instead of
# softmax(gamma A) alone. The paper warns it "risks gradient vanishing".
name: oca_topk
suffix: "+OCA-topK"
continue_stage: true
train_oca: true
eval_oca: true
oca:                    # this variant's own OCA settings, over conf/oca
  prune: topk
  k: 8
