"""``python -m oca_bench +experiment=NAME [scale=smoke|cpu|paper] [overrides]``: the Hydra app.

``python -m oca_bench --cfg job`` prints the composed config; see README.md for the experiments.
"""

from __future__ import annotations

import sys

import hydra
from omegaconf import DictConfig

from oca_bench.experiment import available, no_experiment_message


def _check_experiment_arg(argv: list[str]) -> None:
    """A clear message for ``+experiment=typo`` before Hydra's own composition error."""
    for a in argv:
        if a.split("=", 1)[0].lstrip("+~") == "experiment" and "=" in a:
            name = a.split("=", 1)[1]
            if name and "," not in name and "(" not in name and name not in available("experiment"):
                print(
                    f"unknown experiment {name!r}; known: {', '.join(available('experiment'))}",
                    file=sys.stderr,
                )
                sys.exit(2)


def _flags_first(argv: list[str]) -> list[str]:
    """Hydra's argparse cannot take overrides on both sides of ``-m``; move the multirun flag
    to the front so that ``+experiment=ablation -m oca.T=1,2,3`` works as documented."""
    flags = [a for a in argv if a in ("-m", "--multirun")]
    return flags + [a for a in argv if a not in ("-m", "--multirun")]


@hydra.main(version_base="1.3", config_path="../conf", config_name="config")
def main(cfg: DictConfig):
    if cfg.get("experiment") is None:
        print(no_experiment_message(), file=sys.stderr)
        sys.exit(2)
    from oca_bench.experiment import run_experiment

    summary = run_experiment(cfg)
    failed = [n for n, r in summary["cells"].items() if r["status"] == "failed"]
    return {"failed": failed, "parent_run_id": summary["parent_run_id"]}


if __name__ == "__main__":
    _check_experiment_arg(sys.argv[1:])
    sys.argv[1:] = _flags_first(sys.argv[1:])
    main()
