"""``python -m oca_bench.tables``: kept as the entry point that stored MLflow cards and the
public contract print; the command lives in :mod:`oca_bench.report.cli`, the tables in
:mod:`oca_bench.report.tables`."""

from oca_bench.report.cli import main

__all__ = ["main"]

if __name__ == "__main__":
    raise SystemExit(main())
