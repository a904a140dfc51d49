# OCA layer (oca_bench.oca.layer.OCA); the paper's defaults.
T: 3
tau: 0.1
gamma: 2.0
omega: 0.1
form: paper   # paper | reference (the authors' released layer, docs/reference.md M6.3) |
              # simple_ddpm | simple_fm (Table 6's propagations of A, oca_bench/oca_forms.py)
# Design switches (paper Sec. 4.2). At these defaults they enter no stage or evaluation key.
prune: softmax   # S1: softmax (rho = softmax(gamma A), the paper's) | topk (the k largest per
                 # row of rho, renormalised)
k: 8             # K of prune=topk (unused with softmax)
normalise: true  # S2: A from row-normalised features (the paper's) | false: raw features
