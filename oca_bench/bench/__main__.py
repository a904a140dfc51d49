"""``python -m oca_bench.bench <name> [args]``: dispatch to ``oca_bench.bench.<name>.main``."""

from __future__ import annotations

import importlib
import pkgutil
import sys

import oca_bench.bench as pkg


def available() -> list[str]:
    return sorted(m.name for m in pkgutil.iter_modules(pkg.__path__) if not m.name.startswith("_"))


def main(argv: list[str]) -> int:
    names = available()
    if not argv or argv[0] in ("-h", "--help"):
        print(f"usage: python -m oca_bench.bench {{{','.join(names)}}} [args]")
        return 0 if argv else 2
    if argv[0] not in names:
        print(f"unknown benchmark {argv[0]!r}; available: {', '.join(names)}", file=sys.stderr)
        return 2
    importlib.import_module(f"oca_bench.bench.{argv[0]}").main(argv[1:])
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
