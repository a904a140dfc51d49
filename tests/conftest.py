"""The test suite's shared helper modules (``toy_batch``, ``e2e_utils``) live in this folder:
put it on ``sys.path`` for the tests in every subfolder, whatever pytest's import mode."""

import sys
from pathlib import Path

HERE = str(Path(__file__).resolve().parent)
if HERE not in sys.path:
    sys.path.insert(0, HERE)

# A developer's exported MLflow server must not receive the suite's runs, and the configs
# composed here must see the default SQLite store: clear it for the whole session (subprocesses
# inherit the cleaned environment).
import functools  # noqa: E402
import inspect  # noqa: E402
import os  # noqa: E402

os.environ.pop("MLFLOW_TRACKING_URI", None)

import signal  # noqa: E402

import pytest  # noqa: E402

_SIGNALS = (signal.SIGINT, signal.SIGTERM)


@pytest.fixture(autouse=True)
def _signal_handlers_restored():
    """Each test leaves SIGINT and SIGTERM (and the blocked signals) as it found them.
    Lightning sets SIGINT to SIG_IGN when a fit ends in KeyboardInterrupt (an in-process
    interrupt test does that) and never restores it; a subprocess started later by the same
    worker inherits the ignored SIGINT, Python then installs no KeyboardInterrupt handler, and
    a Ctrl-C test's process runs to the end (exit 0)."""
    before = {s: signal.getsignal(s) for s in _SIGNALS}
    mask = signal.pthread_sigmask(signal.SIG_BLOCK, [])  # the blocked set, unchanged
    yield
    for s, handler in before.items():
        if handler is not None and signal.getsignal(s) is not handler:
            signal.signal(s, handler)
    if signal.pthread_sigmask(signal.SIG_BLOCK, []) != mask:
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)
    # nor a recorded interrupt: the next run in this process would end KILLED
    # (oca_bench.util.interrupts.raise_if_swallowed)
    from oca_bench.util import interrupts

    interrupts._received.clear()


# ---------------------------------------------------------------------------- shared set-up
# Two costs every end-to-end test paid again, cut once per process (each xdist worker); neither
# changes a byte a test reads.


@pytest.fixture(scope="session", autouse=True)
def _new_mlflow_stores_from_a_template(tmp_path_factory):
    """A new SQLite MLflow store gets its tables by copying a store made once per process by
    MLflow's own initialisation (create_all + every Alembic migration, 3-6 s a store on this
    machine) instead of migrating again (0.1 s). Only an empty database is copied over (no
    table at all); anything else (an old schema, a corrupt file) meets MLflow's own code. The
    default experiment is still made by MLflow afterwards, in each store."""
    import sqlite3

    import mlflow.store.db.utils as dbu
    import sqlalchemy

    original = dbu._initialize_tables
    template: list[Path] = []

    def initialize(engine):
        db = engine.url.database
        if engine.url.get_backend_name() != "sqlite" or not db or db == ":memory:":
            return original(engine)
        if sqlalchemy.inspect(engine).get_table_names():
            return original(engine)
        if not template:
            path = tmp_path_factory.mktemp("mlflow_template") / "mlflow.db"
            made = sqlalchemy.create_engine(f"sqlite:///{path}")
            original(made)
            made.dispose()
            template.append(path)
        engine.dispose()
        src, dst = sqlite3.connect(template[0]), sqlite3.connect(db)
        try:
            src.backup(dst)
        finally:
            src.close()
            dst.close()

    # every new store checks its schema against the newest Alembic revision, which MLflow reads
    # by parsing its ~80 migration scripts each time (~50 ms a store): read once per process
    latest = dbu._get_latest_schema_revision
    dbu._get_latest_schema_revision = functools.cache(latest)
    dbu._initialize_tables = initialize
    yield
    dbu._initialize_tables = original
    dbu._get_latest_schema_revision = latest


@pytest.fixture(scope="session", autouse=True)
def _shared_data_folder(tmp_path_factory):
    """The folder runs in processes of their own share their generated data in
    (e2e_utils.shared_data)."""
    import e2e_utils

    e2e_utils.SHARED_DATA[:] = [tmp_path_factory.mktemp("shared_data")]
    yield
    e2e_utils.SHARED_DATA.clear()


class _GeneratedOnce:
    """``oca_bench.data.synthetic.cache``'s view of the generator module: ``generate`` with
    the same parameters writes a copy of what the first such call of this process wrote (the
    generator is deterministic: tests/data/test_synthetic.py checks that by calling the module
    itself, which stays untouched); everything else is the module's. A test that replaced
    ``generator.generate`` (monkeypatch) gets its replacement, uncached."""

    def __init__(self, module, store: Path):
        self._module, self._store = module, store
        self._original = module.generate
        self._signature = inspect.signature(module.generate)
        self._done: dict[str, tuple[Path, dict]] = {}

    def __getattr__(self, name):
        return getattr(self._module, name)

    def generate(self, root, fmt, *args, **kwargs):
        import copy
        import json
        import shutil

        real = self._module.generate
        if real is not self._original:
            return real(root, fmt, *args, **kwargs)
        bound = self._signature.bind(root, fmt, *args, **kwargs)
        bound.apply_defaults()
        # how many processes write it changes no byte (tests/data/test_synthetic.py)
        params = {k: v for k, v in bound.arguments.items() if k not in ("root", "processes")}
        domain = params["domain"]
        key = json.dumps(
            [self._module.generator_identity(domain), params], sort_keys=True, default=list
        )
        if key in self._done:
            first, summary = self._done[key]
            shutil.copytree(first, root, symlinks=True)
            return copy.deepcopy(summary)
        summary = real(root, fmt, *args, **kwargs)
        first = self._store / str(len(self._done))
        shutil.copytree(root, first, symlinks=True)
        self._done[key] = (first, copy.deepcopy(summary))
        return summary


class _PairIndexOnce:
    """``oca_bench.data.pairs.build_pair_index`` as the experiments call it (``data/build.py``
    imports it at each call): an index of data whose content (and settings) this process has
    indexed before, in another test's outputs, is copied into this test's cache under the key
    the real function computes, its paths moved to this root (and ``inputs`` / ``key`` as a
    build here writes them), before the real function runs and finds it; everything else (the
    key, the checks, the stale-index removal) is the real function's. An index whose paths do
    not all move is built. Tests of the pair index import the function itself, uncached."""

    def __init__(self, module, store: Path):
        self._m, self._store = module, store
        self._original = module.build_pair_index
        self._signature = inspect.signature(self._original)
        self._done: dict[str, tuple[Path, str]] = {}  # content key -> (copy, its root)

    def __call__(self, fmt, root, *args, **kwargs):
        import json
        import shutil

        m = self._m
        a = self._signature.bind(fmt, root, *args, **kwargs)
        a.apply_defaults()
        a = a.arguments
        cache_dir = Path(a["cache_dir"])
        reader = m.reader_options(fmt, a["reader"])
        inputs = m._inputs(
            fmt,
            root,
            a["split_protocol"],
            a["params"],
            a["on_bad_frame"],
            a["val_fraction"],
            a["finetune_ratio"],
            a["temporal_fractions"],
            reader,
        )
        cache_dir.mkdir(parents=True, exist_ok=True)
        data = m.fingerprint(root, cache_dir)["sha256"]
        key, final = m.index_location(inputs, data, cache_dir)
        content = m.index_location({**inputs, "root": None}, data, cache_dir)[0]
        if content in self._done and not final.exists():
            copy, src_root = self._done[content]
            text = (copy / "index.json").read_text()
            src, dst = (json.dumps(r + os.sep)[1:-1] for r in (src_root, inputs["root"]))
            meta = json.loads(text.replace(src, dst))
            meta.update(key=key, inputs=inputs, inputs_id=m.json_sha256(inputs))
            text = json.dumps(meta)
            if json.dumps(src_root)[1:-1] not in text:  # every path moved
                tmp = cache_dir / f".tmp-pairs-{fmt}-{key[:16]}-copy"
                shutil.copytree(copy / "fragments", tmp / "fragments")
                (tmp / "index.json").write_text(text)
                os.rename(tmp, final)
                m._remove_stale(cache_dir, fmt, meta["inputs_id"], keep=final)  # as a build
        index = self._original(fmt, root, *args, **kwargs)
        if content not in self._done and final.is_dir():
            copy = self._store / str(len(self._done))
            shutil.copytree(final, copy)
            self._done[content] = (copy, inputs["root"])
        return index


@pytest.fixture(scope="session", autouse=True)
def _pair_indexes_built_once(tmp_path_factory):
    """The experiments' pair indexes are built once per data content and process, then copied:
    see :class:`_PairIndexOnce`."""
    from oca_bench.data import pairs

    original = pairs.build_pair_index
    pairs.build_pair_index = _PairIndexOnce(pairs, tmp_path_factory.mktemp("pairs_once"))
    yield
    pairs.build_pair_index = original


@pytest.fixture(scope="session", autouse=True)
def _synthetic_datasets_generated_once(tmp_path_factory):
    """The experiments' generated datasets (``ensure_synthetic``, into each test's outputs
    folder) are generated once per parameter set and process, then copied: see
    :class:`_GeneratedOnce`."""
    from oca_bench.data.synthetic import cache, generator

    cache.generator = _GeneratedOnce(generator, tmp_path_factory.mktemp("generated_once"))
    yield
    cache.generator = generator


@pytest.fixture(scope="session", autouse=True)
def _hydra_defaults_trees_kept():
    """The tests compose with Hydra's compose API directly too (``e2e_utils.compose_cfg`` and
    others), not only through the package's entry points, which keep Hydra's defaults trees
    (:mod:`oca_bench.config.compose_cache`): the same for those. tests/test_compose_cache.py
    checks that a kept compose is Hydra's own."""
    from oca_bench.config import compose_cache

    compose_cache.install()
    yield


@pytest.fixture(scope="session")
def ablation_sweep(tmp_path_factory):
    """``python -m oca_bench +experiment=ablation -m oca.T=1,2`` (a sweep by hand: Table 7)
    at scale=smoke (in this process), once: (outputs folder, its CompletedProcess). Shared
    read-only by tests/test_experiment.py (training) and tests/test_dashboard.py (what the UI
    shows), which run on one xdist worker for it (:data:`_SHARED`)."""
    from e2e_utils import cli_inproc

    out = tmp_path_factory.mktemp("ablation_sweep")
    # no tables given: the swept T's; with their plots (tests/test_experiment.py reads one)
    args = ["+experiment=ablation", "-m", "oca.T=1,2", "tracking.table_plots=true"]
    r = cli_inproc(args, out)
    assert r.returncode == 0, r.stderr[-3000:]
    return out, r


@pytest.fixture(scope="session")
def standard_matr_base(tmp_path_factory):
    """``+experiment=standard experiment.baselines=[matr] experiment.variants=[base]`` at
    scale=smoke (run_experiment in this process), once: (outputs folder, summary). Never
    written into: tests/test_integrity.py and tests/test_evaluate.py each work on a copy of the
    folder (a copied outputs folder reuses everything, tests/test_history.py), and run on one
    xdist worker for it (:data:`_SHARED`)."""
    from e2e_utils import FAST, compose_cfg

    from oca_bench.run.experiment import run_experiment

    out = tmp_path_factory.mktemp("standard_matr_base") / "out"
    args = ["+experiment=standard", "experiment.baselines=[matr]", "experiment.variants=[base]"]
    summary = run_experiment(compose_cfg([*args, f"paths.outputs={out}", *FAST]))
    assert summary["cells"]["matr@seven_scenes"]["status"] == "finished", summary["cells"]
    return out, summary


# ---------------------------------------------------------------------------- xdist order
# `make test` runs pytest-xdist with --dist loadgroup (pyproject.toml): the tests of a module
# that share a module-scoped fixture (a smoke experiment trained once, a store) go to one worker
# as one group, so the fixture is built once, not once per worker; every other test is sent on
# its own. Groups and tests start longest first (the estimates below) so that no long one starts
# last while the other worker idles.

# seconds a module's default tests took (sum of setup + call, 2 workers, commit 334ed19, quiet
# 2-core machine): only their order matters; a module not named here is short and keeps its
# place after these
_COST = {
    "test_experiment.py": 77,
    "test_integrity.py": 40,
    "test_validation.py": 29,
    "test_bad_input.py": 27,
    "test_propagation_methods.py": 22,
    "test_config.py": 21,
    "test_tables_cli.py": 20,
    "test_conventions.py": 19,
    "test_code_identity.py": 16,
    "test_console.py": 14,
    "test_point_pyramid.py": 13,
    "test_learning.py": 13,
    "test_extending.py": 11,
    "test_stats_calibration.py": 11,
    "test_real_copies.py": 9,
    "test_targets.py": 9,
    "test_evaluate.py": 9,
    "test_reproducible.py": 9,
    "test_mlflow_fields.py": 9,
    "test_failure_textureless.py": 8,
    "test_history.py": 8,
    "test_claims_checks.py": 7,
    "test_derived_tables.py": 7,
    "test_synthetic.py": 7,
    "test_matr_pkl_table.py": 7,
    "test_plots.py": 7,
    "test_suite_helpers.py": 7,
    "test_progress.py": 6,
    "test_shared_encoding.py": 6,
    "test_sweep_tables.py": 6,
    "test_loggers.py": 5,
    "test_compose_cache.py": 5,
    "test_wheel.py": 5,
    "test_dashboard.py": 4,
    "test_formats.py": 4,
    "test_seeds.py": 4,
    "test_power.py": 4,
    "test_viz.py": 3,
    "test_hparams_search.py": 3,
    "test_paper.py": 3,
    "test_nonbackbone_speedups.py": 3,
}


# session fixtures that tests of several modules share: their tests form one group
_SHARED = ("ablation_sweep", "standard_matr_base")


def _shares_a_module_fixture(item) -> bool:
    info = getattr(item, "_fixtureinfo", None)
    return info is not None and any(
        d.scope in ("module", "class", "package")
        for defs in info.name2fixturedefs.values()
        for d in defs
    )


def pytest_collection_modifyitems(config, items):
    for item in items:
        shared = [f for f in _SHARED if f in getattr(item, "fixturenames", ())]
        if shared:
            item.add_marker(pytest.mark.xdist_group(shared[0]))
        elif _shares_a_module_fixture(item):
            item.add_marker(pytest.mark.xdist_group(item.nodeid.split("::", 1)[0]))
    items.sort(key=lambda item: -_COST.get(Path(str(item.fspath)).name, 0))  # stable
