"""MLflow: the one SQLite store and its parent / child runs (``tracker``), read-only store
readers (``store``), whether a store's file is readable without importing MLflow (``sqlite``),
MLflow's own fields on our runs (``fields``), readable run names (``names``) and what a run
prints (``console``). Everything here writes or reads the store; nothing computes a number."""
