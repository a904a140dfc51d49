"""``python -m oca_bench.bench <name> [args]``: dispatch to ``oca_bench.bench.<name>.main``."""

from __future__ import annotations

import ast
import importlib
import pkgutil
import re
import sys
from pathlib import Path

import oca_bench.bench as pkg


def available() -> list[str]:
    return sorted(m.name for m in pkgutil.iter_modules(pkg.__path__) if not m.name.startswith("_"))


def summary(name: str) -> str:
    """The first sentence of benchmark ``name``'s module docstring (after its usage line, where
    the docstring opens with one), read without importing the module."""
    path = Path(pkg.__path__[0]) / f"{name}.py"
    doc = " ".join((ast.get_docstring(ast.parse(path.read_text())) or "").split())
    if doc.startswith("``python -m"):  # "``python -m ... [args]``: what it does ..."
        doc = doc.split("``:", 1)[-1].strip()
    doc = re.sub(r":\w+:`([^`]+)`", r"\1", doc)  # Sphinx roles: their target only
    first = re.split(r"(?<=[.;])\s", doc, maxsplit=1)[0].rstrip(".;")
    return first[:1].upper() + first[1:]


def usage(names: list[str]) -> str:
    rows = [f"  {n:<12} {summary(n)}" for n in names]
    return "\n".join(
        [
            f"usage: python -m oca_bench.bench {{{','.join(names)}}} [args]",
            "",
            "Each writes outputs/bench/<name>.json; `python -m oca_bench.bench <name> --help`",
            "lists its options (docs/benchmarks.md: what each measures).",
            "",
            *rows,
        ]
    )


def main(argv: list[str]) -> int:
    names = available()
    if not argv or argv[0] in ("-h", "--help"):
        print(usage(names))
        return 0 if argv else 2
    if argv[0] not in names:
        print(f"unknown benchmark {argv[0]!r}; available: {', '.join(names)}", file=sys.stderr)
        return 2
    importlib.import_module(f"oca_bench.bench.{argv[0]}").main(argv[1:])
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
