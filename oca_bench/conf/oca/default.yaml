# OCA layer (oca_bench.oca.OCA); the paper's defaults.
T: 3
tau: 0.1
gamma: 2.0
omega: 0.1
form: paper   # paper | reference (the authors' released layer, reference/matr.md §6.3)
