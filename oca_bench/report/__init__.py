"""Reporting: the paper's numbers as data (``paper``), tables rebuilt from per-pair records
(``tables``), their markdown / LaTeX (``render``) and plots (``plots``: ablation curves, gain
forests, summaries), the statistics behind them (``stats``), verdicts on the paper's claims
(``verdicts``, ``claims``), power planning (``power``) and ``python -m oca_bench.tables``
(``cli``). Reads the store, never trains."""
