"""The package's layout: its import graph drawn from the source (every ``import``, at module level
or inside a function) has no circles, each subpackage imports only the layers below it, each
subpackage says in its ``__init__`` docstring what it holds, and docstrings and docs cite only
files and code that exist in the repository."""

from __future__ import annotations

import ast
import importlib
import re
from pathlib import Path

import pytest

import oca_bench

PACKAGE = Path(oca_bench.__file__).parent
REPO = PACKAGE.parent

# the layers: a part may import the parts it lists (and itself), nothing else of oca_bench.
# "oca_bench" is the package's own __init__ (paths, version); the three entry points at the
# top (python -m oca_bench, python -m oca_bench.tables, oca_bench.stages.load_stage_module)
# sit above everything.
ALLOWED = {
    "oca_bench": set(),
    "util": {"oca_bench"},
    "geometry": set(),
    "metrics": {"geometry"},
    "oca": set(),
    "data": {"oca_bench", "geometry", "util"},
    "models": {"geometry", "metrics", "oca", "util"},
    "viz": {"util"},
    "tracking": {"oca_bench", "util"},
    "config": {"oca_bench", "data", "geometry", "models", "oca", "tracking", "util"},
    "report": {"oca_bench", "config", "data", "models", "tracking", "util", "viz"},
    "run": {
        "oca_bench",
        *("config", "data", "geometry", "metrics", "models", "oca", "report", "tracking"),
        *("util", "viz"),
    },
    "bench": {
        "oca_bench",
        *("config", "data", "geometry", "metrics", "models", "oca", "run", "util"),
    },
    "__main__": {"oca_bench", "config", "run", "tracking", "util"},
    "evaluate": {"oca_bench", "__main__", "config", "run", "tracking", "util"},  # its CLI helpers
    "tables": {"report"},
    "stages": {"run"},
}
SUBPACKAGES = (
    "bench",
    "config",
    "data",
    "models",
    "oca",
    "report",
    "run",
    "tracking",
    "util",
    "viz",
)


def module_name(path: Path) -> str:
    parts = list(path.relative_to(REPO).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def imports_of(path: Path, me: str | None = None) -> set[str]:
    """The oca_bench modules ``path`` (module ``me``, by default its place in the package)
    imports anywhere in its body (a name imported from a package that is one of its modules
    counts as that module)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    me = me or module_name(path)
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import | ast.ImportFrom):
            out |= _imported(node, me, path.name == "__init__.py")[0]
    out.discard(me)
    return out


def _imported(node: ast.Import | ast.ImportFrom, me: str, is_pkg: bool) -> tuple[set, set]:
    """One import statement of module ``me``: (the oca_bench modules it imports, a name
    imported from a package that is one of its modules counting as that module; the other
    packages' module names)."""
    if isinstance(node, ast.Import):
        names = {a.name for a in node.names}
        ours = {n for n in names if n.split(".")[0] == "oca_bench"}
        return ours, names - ours
    base = node.module or ""
    if node.level:
        here = me.split(".") if is_pkg else me.split(".")[:-1]
        here = here[: len(here) - node.level + 1]
        base = ".".join(here + ([base] if base else []))
    if base.split(".")[0] != "oca_bench":
        return set(), {base}
    subs = (f"{base}.{a.name}" for a in node.names)
    return {sub if _is_module(sub) else base for sub in subs}, set()


def _is_module(name: str) -> bool:
    rel = Path(*name.split("."))
    return (REPO / rel).with_suffix(".py").is_file() or (REPO / rel / "__init__.py").is_file()


def import_graph() -> dict[str, set[str]]:
    return {module_name(p): imports_of(p) for p in sorted(PACKAGE.rglob("*.py"))}


def part(module: str) -> str:
    """A module's layer: its subpackage, or its own name for a top-level module."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "oca_bench"


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan), each sorted."""
    index, low, stack, on, out = {}, {}, [], set(), []
    counter = [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_cycle_finder_finds_a_circle_hidden_in_a_function(tmp_path):
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert cycles(graph) == [["a", "b", "c"]]
    assert cycles({"a": {"b"}, "b": set()}) == []
    # a function-level import is an edge like any other
    probe = tmp_path / "probe.py"
    probe.write_text("def f():\n    from oca_bench.run import chain\n    from . import keys\n")
    assert imports_of(probe, "oca_bench.util.probe") == {
        "oca_bench.run.chain",
        "oca_bench.util.keys",
    }


def test_no_import_circles():
    found = cycles(import_graph())
    assert found == [], f"import circles (module-level and function-level imports): {found}"


def test_each_part_imports_only_the_layers_below_it():
    bad = []
    for mod, deps in import_graph().items():
        mine = part(mod)
        assert mine in ALLOWED, f"{mod}: part {mine!r} has no entry in ALLOWED"
        for d in deps:
            theirs = part(d)
            if theirs != mine and theirs not in ALLOWED[mine]:
                bad.append(f"{mod} -> {d}")
    assert bad == [], "imports against the layers: " + "; ".join(sorted(bad))


def test_the_allowed_layers_have_no_circle():
    assert cycles({k: v - {k} for k, v in ALLOWED.items()}) == []


@pytest.mark.parametrize("name", SUBPACKAGES)
def test_each_subpackage_says_what_it_holds(name):
    doc = ast.get_docstring(ast.parse((PACKAGE / name / "__init__.py").read_text()))
    assert doc and len(doc.split()) >= 12, f"oca_bench/{name}/__init__.py: no docstring"


def test_public_names_and_kept_entry_points_import():
    from oca_bench.data.frames import Frame, list_sequences, read_sequence  # noqa: F401
    from oca_bench.data.synthetic import generate  # noqa: F401
    from oca_bench.geometry import back_project, pnp_ransac, project, rre_deg, rte_m  # noqa: F401
    from oca_bench.metrics import inlier_ratio, rmse_m  # noqa: F401
    from oca_bench.oca import OCA
    from oca_bench.stages import load_stage_module
    from oca_bench.tables import main

    assert callable(load_stage_module) and callable(main)
    assert OCA().forward.__name__ == "forward"


# ---------------------------------------------------------------------------- citations

OUTSIDE = re.compile(r"DESIGN\.md|reference/(matr|baselines|datasets|tooling)\.md|\bmatr\.md")
ROLE = re.compile(r":(?:mod|func|class|meth|data|attr):`~?(oca_bench(?:\.\w+)+)`")
DOC_PATH = re.compile(r"\bdocs/[\w./-]+\.md\b")


def _sources():
    for p in sorted(PACKAGE.rglob("*")):
        if p.suffix in (".py", ".yaml") and p.is_file():
            yield p


def test_no_file_cites_a_document_outside_the_repository():
    bad = [
        f"{p.relative_to(REPO)}:{i}"
        for p in _sources()
        for i, line in enumerate(p.read_text().splitlines(), 1)
        if OUTSIDE.search(line)
    ]
    assert bad == [], "cites a document that is not in the repository: " + ", ".join(bad)


def test_cited_docs_pages_exist():
    texts = [(p, p.read_text()) for p in _sources()]
    texts += [
        (p, p.read_text()) for p in [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]
    ]
    missing = sorted(
        {f"{p.relative_to(REPO)}: {m}" for p, t in texts for m in DOC_PATH.findall(t)}
        - {
            f"{p.relative_to(REPO)}: {m}"
            for p, t in texts
            for m in DOC_PATH.findall(t)
            if (REPO / m).is_file()
        }
    )
    assert missing == [], "cites a docs page that does not exist: " + ", ".join(missing)


def _resolves(dotted: str) -> bool:
    parts = dotted.split(".")
    for cut in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:cut]))
        except ImportError:
            continue
        for attr in parts[cut:]:
            if not hasattr(obj, attr):
                return False
            obj = getattr(obj, attr)
        return True
    return False


def test_docstring_cross_references_resolve():
    """Every ``:func:`oca_bench...``` (and :mod:, :class:, ...) names code that exists."""
    bad = []
    for p in _sources():
        if p.suffix != ".py":
            continue
        for i, line in enumerate(p.read_text().splitlines(), 1):
            bad += [
                f"{p.relative_to(REPO)}:{i} {d}" for d in ROLE.findall(line) if not _resolves(d)
            ]
    assert bad == [], "cross-references to code that does not exist: " + "; ".join(bad)


def test_module_paths_in_readme_and_docs_exist():
    paths = re.compile(r"\boca_bench/[\w/]+\.(?:py|yaml)\b")
    bad = []
    for p in [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]:
        bad += [f"{p.name}: {m}" for m in paths.findall(p.read_text()) if not (REPO / m).is_file()]
    assert bad == [], "names files that do not exist: " + ", ".join(sorted(set(bad)))


def _import_time_imports(path: Path) -> tuple[set[str], set[str]]:
    """What ``path`` imports when it is imported (module level, also inside ``if`` / ``try``
    blocks, not under ``if TYPE_CHECKING`` nor in function bodies): (oca_bench modules, the top
    names of the other packages)."""
    me, is_pkg = module_name(path), path.name == "__init__.py"
    ours, others = set(), set()

    def visit(stmts):
        for node in stmts:
            if isinstance(node, ast.If):
                if not (isinstance(node.test, ast.Name) and node.test.id == "TYPE_CHECKING"):
                    visit(node.body)
                visit(node.orelse)
            elif isinstance(node, ast.Try):
                for block in (node.body, *(h.body for h in node.handlers), node.orelse):
                    visit(block)
            elif isinstance(node, ast.Import | ast.ImportFrom):
                o, x = _imported(node, me, is_pkg)
                ours.update(o)
                others.update(x)

    visit(ast.parse(path.read_text(), filename=str(path)).body)
    return ours, {o.split(".")[0] for o in others}


def _module_path(name: str) -> Path:
    rel = REPO / Path(*name.split("."))
    return rel / "__init__.py" if (rel / "__init__.py").is_file() else rel.with_suffix(".py")


@pytest.mark.parametrize(
    "entry",
    [
        "oca_bench.__main__",
        "oca_bench.run.experiment",  # what python -m oca_bench loads to run an experiment
        "oca_bench.run.evaluate",  # python -m oca_bench.evaluate
        "oca_bench.run.parallel",
        "oca_bench.tables",
    ],
)
def test_the_commands_import_lightning_only_where_a_model_trains_or_is_tested(entry):
    """A command's process imports Lightning (~5 s with torch._dynamo and torchmetrics) when a
    stage trains or a model is tested, not when it loads the experiment: make run's parent
    process, whose workers train, and commands that stop early never pay for it."""
    seen, todo, via = set(), [entry], {}
    while todo:
        name = todo.pop()
        # a package's modules run its __init__ first
        parents = [".".join(name.split(".")[:i]) for i in range(1, name.count(".") + 1)]
        for m in [*parents, name]:
            if m in seen:
                continue
            seen.add(m)
            ours, others = _import_time_imports(_module_path(m))
            assert "lightning" not in others, f"{m} imports lightning (via {via.get(m, entry)})"
            for o in ours - seen:
                via.setdefault(o, m)
                todo.append(o)
