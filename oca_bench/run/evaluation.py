"""Evaluating one cell: its MLflow eval run, its result, and the evaluation cache around both.

In: the experiment's :class:`oca_bench.run.chain.Plan` (cells, chains, eval identities), its
:class:`oca_bench.run.data_roles.DataRoles` (test loaders, data sources, ``cache_dir``), a
:class:`oca_bench.tracking.tracker.Tracker`, ``make_module(stage_cfg, oca) -> I2PLitModule`` (the
test-time settings of the current config, :func:`oca_bench.run.runtime.make_module`), the Trainer
arguments and the resolved config (a dict, logged with each run; its top-level ``recipe``, where
set, tags the runs ``oca_bench.recipe``).

Out (:class:`Evaluator`):

- ``run_cells(cells, parent, runner, evals) -> cell name -> run_cell(...)`` (with a progress bar):
  cells that differ only in OCA at test time (X+Ref and X+Zero-OCA: one stage, one target, one
  ``scale.eval``) are evaluated in one pass where two or more lack a cached result
  (``evaluate_shared``: each test pair encoded once, one head per cell; the records equal
  separate evaluations');
- ``run_cell(cell, parent, runner, evals) -> {run_id, status: reused | finished | failed[,
  reason], weights, chain}``: train what the chain lacks (``runner.ensure``), then, under the
  lock of the cell's evaluation key (:class:`oca_bench.run.eval_cache.EvalCache`; the key holds the
  checkpoint's weights' SHA-256 and the evaluating code's digest), reuse a cached result
  (logging it again, as a restored run, where its MLflow run is gone), else evaluate.
  ``weights``: the SHA-256 of the weights evaluated; ``chain``: ``[[stage key, weights
  SHA-256], ...]`` from the first stage. :func:`check_shared_weights` then proves that cells
  sharing a stage (X+Zero-OCA and X+Ref; X+OCA's and X+Ref's pretraining) saw its same weights;
- ``evaluate(cell, last, ident, parent, runner) -> (run_id, result)``: test the chain's last
  stage with the evaluation's OCA settings (``trace=True``: the attention evolution is plotted);
- ``result = {metrics: {"test/<M>": float}, params: {...}, records: [per-pair dicts]}`` (the
  records are ``records/pairs.json`` of the run; ``eval_result`` builds it);
- ``eval_tags(cell, last, ident)``: the run's ``oca_bench.*`` tags (kind, baseline, its label
  from the adapter registry, variant, protocol, source, target, experiment, scale, seed, recipe
  where set, eval_key, stage_key).

Every eval run it opens ends FINISHED, FAILED (with the reason) or KILLED (interrupted).
"""

from __future__ import annotations

import contextlib
import logging
import math
import statistics
import tempfile
from collections.abc import Callable
from pathlib import Path
from types import SimpleNamespace

from oca_bench.report.paper import paper_metrics
from oca_bench.run.chain import Cell, Plan, StageSpec
from oca_bench.run.data_roles import DataRoles
from oca_bench.run.eval_cache import EvalCache
from oca_bench.run.stage_cache import StageFailed
from oca_bench.run.stages import StageRunner
from oca_bench.tracking.fields import TESTING, dataset_input, log_datasets
from oca_bench.tracking.tracker import TAG, Tracker, git_revision
from oca_bench.util import interrupts
from oca_bench.util.determinism import environment
from oca_bench.util.keys import content_key

log = logging.getLogger(__name__)


class Evaluator:
    """Evaluations of an experiment's cells (see the module docstring)."""

    def __init__(
        self,
        plan: Plan,
        data: DataRoles,
        tracker: Tracker,
        make_module: Callable[[dict, dict | None], object],
        trainer_kwargs: dict,
        config: dict,
    ):
        self.plan, self.data, self.tracker = plan, data, tracker
        self.make_module, self.trainer_kwargs = make_module, trainer_kwargs
        self.config, self.recipe = config, config.get("recipe")  # None: no recipe tag
        self.across_code: list[dict] = []  # evaluations reused from other code (run_cell)

    def eval_tags(self, cell: Cell, last: StageSpec, ident: dict) -> dict:
        from oca_bench.models.baselines import adapter_class

        label = adapter_class(cell.baseline).label
        tags = {TAG + k: v for k, v in self.plan.cell_tags(cell, label).items()}
        if self.recipe is not None:
            tags[TAG + "recipe"] = self.recipe
        return {
            **tags,
            TAG + "eval_key": content_key(ident),
            TAG + "stage_key": last.key,
            TAG + "weights_sha256": ident.get("weights", ""),
        }

    def evaluate(
        self, cell: Cell, last: StageSpec, ident: dict, parent: str, runner: StageRunner
    ) -> tuple[str, dict]:
        """Evaluate ``cell`` (its chain ends in ``last``; ``ident`` = its eval identity) in a
        new MLflow run; returns the run id and the result (metrics, params, records)."""
        plan = self.plan
        with self.tracker.started(
            plan.eval_run_name(cell),
            self.eval_tags(cell, last, ident),
            parent,
            failure="evaluation failed: ",
        ) as run_id:
            module = self.make_module(last.config, self.test_oca(cell))
            module.load_state_dict(runner.cache.load(runner.resolve(last.key))["state_dict"])
            self.test(module, cell, ident)
            result = self.finish_eval(run_id, cell, last, ident, module, runner)
        return run_id, result

    def evaluate_shared(
        self,
        cells: list[Cell],
        last: StageSpec,
        idents: dict[str, dict],
        parent: str,
        runner: StageRunner,
    ) -> dict[str, tuple[str, dict]]:
        """Evaluate ``cells`` (one chain, differing only in OCA at test time; ``idents``:
        cell name -> eval identity) in one pass over the test pairs: each pair is encoded once
        and run through one head per cell (``I2PLitModule.test_heads``), with the records a
        separate evaluation of each cell gives (tests/test_shared_encoding.py). One MLflow run
        per cell, as :meth:`evaluate`; any failure fails them all. Returns cell name ->
        (run id, result)."""
        from oca_bench.oca.layer import build_oca

        plan = self.plan
        names = [plan.cell_name(c) for c in cells]
        runs, done = {}, {}
        with contextlib.ExitStack() as stack:
            for n, c in zip(names, cells, strict=True):
                runs[n] = stack.enter_context(
                    self.tracker.started(
                        plan.eval_run_name(c),
                        self.eval_tags(c, last, idents[n]),
                        parent,
                        failure="evaluation failed: ",
                    )
                )
            module = self.make_module(last.config, None)
            module.load_state_dict(runner.cache.load(runner.resolve(last.key))["state_dict"])
            module.test_heads = {
                n: (build_oca(oca) if (oca := self.test_oca(c)) is not None else None)
                for n, c in zip(names, cells, strict=True)
            }
            self.test(module, cells[0], idents[names[0]])
            for n, c in zip(names, cells, strict=True):
                head = module.head_results[n]
                view = SimpleNamespace(
                    test_records=head["records"],
                    test_metrics=head["metrics"],
                    test_examples=head["examples"],
                )
                result = self.finish_eval(runs[n], c, last, idents[n], view, runner)
                done[n] = (runs[n], result)
        return done

    def test_oca(self, cell: Cell) -> dict | None:
        """The OCA settings ``cell`` is tested with (``trace``: the attention is plotted), or
        None where its variant tests without OCA."""
        if not self.plan.variants[cell.variant]["eval_oca"]:
            return None
        return self.plan.oca_settings(trace=True, variant=cell.variant)

    def test(self, module, cell: Cell, ident: dict) -> None:
        """``trainer.test`` of ``module`` on ``cell``'s test pairs (this process, one device)."""
        import lightning as L

        role, pairs = cell.target, eval_split(ident)
        split = self.data.split_protocol(role)
        # the collated batches kept across this process's passes (run.batch_cache)
        loader = self.data.eval_loader(role, split, pairs, ident["eval"]["max_test_pairs"])
        from oca_bench.run.callbacks import progress_bars

        trainer = L.Trainer(
            logger=False,
            enable_checkpointing=False,
            enable_model_summary=False,
            callbacks=progress_bars(self.trainer_kwargs),  # a bar that leaves no line behind
            default_root_dir=str(self.data.cache_dir / "eval"),
            # evaluation runs in this process (its records are read here), on one device
            **{**self.trainer_kwargs, "devices": 1, "strategy": "auto"},
        )
        trainer.test(module, loader, verbose=False)

    def finish_eval(
        self, run_id: str, cell: Cell, last: StageSpec, ident: dict, module, runner: StageRunner
    ) -> dict:
        """The result of a tested ``module`` (or a view with its ``test_records``,
        ``test_metrics``, ``test_examples``), logged with its plots to ``run_id``."""
        result = self.eval_result(cell, ident, module)
        threads = train_threads(runner, last)
        if threads is not None:
            result["params"]["train.torch_threads"] = threads
        self.log_eval(run_id, cell, ident, result)
        self.log_examples(run_id, cell, module)
        return result

    def eval_result(self, cell: Cell, ident: dict, module) -> dict:
        """What an evaluation produced, as plain JSON: metrics, params, per-pair records."""
        plan, split = self.plan, eval_split(ident)  # metrics test/<M>, or val/<M> (a search)
        m = {f"{split}/{k}": float(v) for k, v in module.test_metrics.items() if _is_number(v)}
        recs = [_jsonable(r) for r in module.test_records]
        if recs:
            m[f"{split}/time_s"] = statistics.median(r["time_model_s"] for r in recs)
            m[f"{split}/time_pnp_s"] = statistics.median(r["time_pnp_s"] for r in recs)
        params = {
            "baseline": cell.baseline,
            "variant": cell.variant,
            "target": plan.target_name(cell),
            "protocol": plan.protocol,
            "scale": plan.scale["name"],
            "eval_oca": bool(ident["oca"]),
            "num_test_pairs": len(recs),
            "seed": plan.cell_seed(cell),
            **{f"oca.{k}": v for k, v in plan.oca_settings(variant=cell.variant).items()},
            **{f"eval.{k}": v for k, v in ident["eval"].items()},
            **{f"env.{k}": v for k, v in environment().items()},
        }
        return {"metrics": m, "params": params, "records": recs}

    def log_eval(self, run_id: str, cell: Cell, ident: dict, result: dict) -> None:
        paper = self.paper_metrics(cell)
        self.tracker.log_metrics(run_id, {**result["metrics"], **paper})
        self.tracker.log_params(run_id, result["params"])
        self.tracker.log_dict(run_id, self.config, "config/resolved.json")
        self.tracker.log_dict(run_id, ident, "config/eval_identity.json")
        self.tracker.log_dict(run_id, self.data.sources(), "config/data_sources.json")
        self.tracker.log_dict(run_id, result["records"], "records/pairs.json")
        self.tracker.client.set_tag(run_id, TAG + "git", git_revision())
        n = result["params"].get("num_test_pairs")
        log_datasets(self.tracker.client, run_id, [self.test_input(cell, ident, n)])
        self.tracker.set_description(run_id, self.describe(cell, result, paper))

    def describe(self, cell: Cell, result: dict, paper: dict[str, float]) -> str:
        """The run's description: what was evaluated on what, ours beside the paper's
        (``paper``: the cell's ``paper/<metric>`` values)."""
        m = result["metrics"]
        p = result["params"]
        split = p.get("eval.split") or "test"
        rows = [
            f"| {k} | {m[f'{split}/{k}']:.3f} | "
            + (f"{paper[f'paper/{k}']:.3f}" if f"paper/{k}" in paper else "—")
            + " |"
            for k in ("IR", "FMR", "RR")
            if f"{split}/{k}" in m
        ]
        head = (
            f"**{self.plan.cell_name(cell)}**: {p.get('num_test_pairs')} {split} pairs of "
            f"{p.get('target')}, protocol {p.get('protocol')}, scale {p.get('scale')}, "
            f"training seed {p.get('seed')}; per-pair records in `records/pairs.json`."
        )
        return "\n".join([head, "", "| metric | ours | paper |", "|---|---|---|", *rows])

    def test_input(self, cell: Cell, ident: dict, num_pairs: int | None):
        """The cell's test data as an MLflow dataset input (context ``testing``): name
        ``<target>/test``, source its root or generator, digest its fingerprint."""
        role = cell.target
        root, extra = self.data.config(role)["root"], None
        if "fingerprint" in ident["test"]:
            fp = self.data.fingerprint(role)
            extra = {"files": fp.get("files"), "bytes": fp.get("bytes")}
        return dataset_input(
            self.plan.target_name(cell),
            eval_split(ident),
            ident["test"],
            TESTING,
            root=root,
            role=role,
            num_pairs=num_pairs,
            extra=extra,
        )

    def paper_metrics(self, cell: Cell) -> dict[str, float]:
        """``paper/<M>``: the paper's numbers for the cell in the tables the experiment
        regenerates (none where it printed nothing; a table that cannot be read: a warning)."""
        tables = (self.config.get("experiment") or {}).get("tables") or []
        try:
            return paper_metrics(
                list(tables), cell.baseline, cell.variant, self.plan.target_name(cell), self.config
            )
        except Exception as e:  # noqa: BLE001 - the evaluation stands without them
            log.warning("paper numbers of %s: %s", self.plan.cell_name(cell), e)
            return {}

    def log_examples(self, run_id: str, cell: Cell, module) -> None:
        """Correspondence overlays of ``module.test_examples`` and, where OCA traced, the
        attention evolution and Fig. 7's maps (``plots/``, ``records/oca_trace.json``)."""
        from oca_bench.viz import dashboard as viz

        name = self.plan.cell_name(cell)
        with tempfile.TemporaryDirectory() as tmp:
            for i, ex in enumerate(module.test_examples):
                p = viz.plot_correspondences(
                    ex["image"],
                    ex["corr_uv"],
                    ex["inliers"],
                    Path(tmp) / f"corr_{i}_{_safe(ex['pair_id'])}.png",
                    title=f"{name} {ex['pair_id']} IR={ex['IR']:.2f}",
                )
                self.tracker.log_file(run_id, p, "plots")
            traces = [ex["oca_trace"] for ex in module.test_examples if ex.get("oca_trace")]
            if traces:
                p = viz.plot_attention_evolution(
                    traces, Path(tmp) / "oca_attention.png", title=name
                )
                self.tracker.log_file(run_id, p, "plots")
                self.tracker.log_dict(run_id, traces, "records/oca_trace.json")
                self.log_attention_maps(run_id, traces, Path(tmp), name)

    def log_attention_maps(self, run_id: str, traces: list, tmp: Path, name: str) -> None:
        """Fig. 7's maps of the first traced example: Ŷ[k] and ρ(A[k]) blocks over the steps
        (``plots/oca_attention_maps.png``, :func:`oca_bench.viz.oca_maps.plot_attention_maps`)."""
        from oca_bench.viz import oca_maps as viz_oca

        first = next((t for t in traces if viz_oca.has_blocks(t)), None)
        if first is not None:
            p = viz_oca.plot_attention_maps(first, tmp / "oca_attention_maps.png", title=name)
            self.tracker.log_file(run_id, p, "plots")

    def restore_eval(
        self, cell: Cell, last: StageSpec, ident: dict, parent: str, result: dict
    ) -> str:
        """A FINISHED eval run logged from a cached result (its MLflow run is gone, e.g. a new
        store): metrics and records are read back, not recomputed; plots are not redrawn."""
        tags = {**self.eval_tags(cell, last, ident), TAG + "restored_from": result.get("run_id")}
        with self.tracker.started(
            self.plan.eval_run_name(cell),
            tags,
            parent,
            failure="restoring a cached evaluation failed: ",
        ) as run_id:
            self.log_eval(run_id, cell, ident, result)
        return run_id

    def run_cells(
        self, cells: list[Cell], parent: str, runner: StageRunner, evals: EvalCache
    ) -> dict[str, dict]:
        """Every cell, in order. Cells that test the same weights on the same pairs with the
        same settings, differing only in OCA at test time (X+Ref and X+Zero-OCA; an ablation's
        OCA settings), are evaluated together where two or more lack a cached result: one
        encoding per pair, one head each (:meth:`evaluate_shared`)."""
        from tqdm.auto import tqdm

        results: dict[str, dict] = {}
        bar = tqdm(total=len(cells), desc=f"{self.plan.name} cells", unit="cell", disable=None)
        for group in self.groups(cells):
            bar.set_postfix_str(self.plan.cell_name(group[0]))
            results.update(self.run_group(group, parent, runner, evals))
            bar.update(len(group))
        bar.close()
        return self.in_order(results, cells)

    def in_order(self, results: dict[str, dict], cells: list[Cell]) -> dict[str, dict]:
        """``results`` (cell name -> :meth:`run_cell`'s dict) in the order of ``cells``, once
        :func:`check_shared_weights` has proved that cells sharing a stage saw its weights."""
        results = {self.plan.cell_name(c): results[self.plan.cell_name(c)] for c in cells}
        check_shared_weights(results)
        return results

    def groups(self, cells: list[Cell]) -> list[list[Cell]]:
        """``cells`` in groups of equal :meth:`encoding_key` (in order of their first cell):
        what :meth:`run_group` evaluates together."""
        by_key: dict[str, list[Cell]] = {}
        for cell in cells:
            by_key.setdefault(self.encoding_key(cell), []).append(cell)
        return list(by_key.values())

    def encoding_key(self, cell: Cell) -> str:
        """The cell's evaluation identity without its OCA settings: cells with equal keys test
        one stage on one target with one ``scale.eval`` and evaluating code, so they differ
        at most in the OCA layer at test time and can share one encoding per pair."""
        ident = self.plan.eval_identity(cell, self.plan.chain(cell))
        return content_key({k: v for k, v in ident.items() if k != "oca"})

    def run_cell(self, cell: Cell, parent: str, runner: StageRunner, evals: EvalCache) -> dict:
        """One cell: :meth:`run_group` of that cell alone."""
        return self.run_group([cell], parent, runner, evals)[self.plan.cell_name(cell)]

    def run_group(
        self, cells: list[Cell], parent: str, runner: StageRunner, evals: EvalCache
    ) -> dict[str, dict]:
        """Cells of one chain and one :meth:`encoding_key`: train what the chain lacks, then,
        under the locks of their evaluation keys, reuse each cached result (and its MLflow
        run) and evaluate the rest, together where more than one is left."""
        last = self.plan.chain(cells[0])
        try:
            runner.ensure(last)
        except StageFailed as e:
            failed = {}
            for cell in cells:
                log.error("cell %s: %s", self.plan.cell_name(cell), e)
                ident = self.plan.eval_identity(cell, last)
                with interrupts.deferred():  # a signal comes after the run's FAILED end
                    run_id = self.tracker.create_run(
                        self.plan.eval_run_name(cell), self.eval_tags(cell, last, ident), parent
                    )
                    self.tracker.end_run(run_id, "FAILED", str(e))
                failed[self.plan.cell_name(cell)] = {
                    "run_id": run_id,
                    "status": "failed",
                    "reason": str(e),
                }
            return failed
        chain = [[s.key, runner.weights_sha256(s.key)] for s in last.chain()]
        out = {"weights": chain[-1][1], "chain": chain}
        idents = {
            self.plan.cell_name(c): {**self.plan.eval_identity(c, last), "weights": chain[-1][1]}
            for c in cells
        }
        keys = {name: content_key(ident) for name, ident in idents.items()}
        results: dict[str, dict] = {}
        with contextlib.ExitStack() as locks:
            for key in sorted(set(keys.values())):
                locks.enter_context(evals.lock(key))
            todo = []
            for cell in cells:
                name = self.plan.cell_name(cell)
                found = self.cached(cell, last, idents[name], keys[name], parent, runner, evals)
                if found is not None:
                    results[name] = {**out, **found}
                else:
                    todo.append(cell)
            if not todo:
                return results
            names = [self.plan.cell_name(c) for c in todo]
            for name in names:
                killed = self.tracker.kill_stale(
                    {TAG + "kind": "eval", TAG + "eval_key": keys[name]}
                )
                if killed:
                    log.warning("cell %s: %d interrupted evaluation(s) marked KILLED", name, killed)
            if len(todo) == 1:
                done = {names[0]: self.evaluate(todo[0], last, idents[names[0]], parent, runner)}
            else:
                done = self.evaluate_shared(todo, last, idents, parent, runner)
            for name, (run_id, result) in done.items():
                evals.put(
                    keys[name],
                    {
                        **result,
                        "identity": idents[name],
                        "run_id": run_id,
                        "experiment": self.plan.name,
                    },
                )
                results[name] = {**out, "run_id": run_id, "status": "finished"}
        return results

    def cached(
        self,
        cell: Cell,
        last: StageSpec,
        ident: dict,
        key: str,
        parent: str,
        runner: StageRunner,
        evals: EvalCache,
    ) -> dict | None:
        """``{run_id, status: "reused"}`` where the evaluation ``key`` (its lock held) has a
        cached result (logged again as a restored run where its MLflow run is gone), or,
        with ``cache.code_identity=false``, one of the same weights by other code, or a
        FINISHED run of a store from before the cache; else None."""
        name = self.plan.cell_name(cell)
        cached, lookup = evals.get(key), key
        if cached is None and runner.reuse_across_code:
            other = evals.find(ident, ignore=("stage", "code"))
            cached = evals.get(other) if other is not None else None
            if cached is not None:
                log.warning(
                    "cell %s: reusing evaluation %s of the same weights by other code "
                    "(cache.code_identity=false)",
                    name,
                    other,
                )
                self.across_code.append({"cell": name, "key": key, "used": other})
                lookup = other
        done = self.tracker.find_finished(TAG + "eval_key", lookup)
        if cached is not None:
            if done is None:
                run_id = self.restore_eval(cell, last, ident, parent, cached)
                return {"run_id": run_id, "status": "reused"}
            return {"run_id": done.info.run_id, "status": "reused"}
        if done is not None:  # a store from before the evaluation cache
            return {"run_id": done.info.run_id, "status": "reused"}
        return None


def train_threads(runner: StageRunner, last: StageSpec) -> str | None:
    """The intra-op thread counts the chain's stages trained with (``"1"``, ``"1,2"``; ``"?"``
    for a stage whose meta predates the record; None where no stage has a record at all: a
    foreign checkpoint): not in any key, and training on another count gives other weights
    in the last bits, which training amplifies."""
    counts, metas = set(), [runner.cache.meta(runner.resolve(s.key)) for s in last.chain()]
    if not any(metas):
        return None
    for meta in metas:
        counts.add(str((meta.get("env") or {}).get("torch_threads", "?")))
    return ",".join(sorted(counts))


def check_shared_weights(results: dict[str, dict]) -> None:
    """Raise :class:`RuntimeError` where two cells' chains share a stage key but were
    evaluated with other weights of it (``results``: cell name -> :meth:`Evaluator.run_cell`'s
    dict; failed cells have no chain). Paired gains (X+OCA and X+Zero-OCA over X+Ref) rest on
    it: X+Zero-OCA tests X+Ref's very checkpoint, X+OCA continues from X+Ref's pretraining."""
    seen: dict[str, tuple[str, str]] = {}
    for name, r in results.items():
        for key, weights in r.get("chain") or []:
            first = seen.setdefault(key, (weights, name))
            if first[0] != weights:
                raise RuntimeError(
                    f"cells {first[1]} and {name} share stage {key} but were evaluated with "
                    f"other weights of it ({first[0][:12]} vs {weights[:12]}): their gains "
                    "would compare different training"
                )


def eval_split(ident: dict) -> str:
    """The split an evaluation reads: ``scale.eval.split`` of its identity, absent = ``test``
    (``val``: a search, conf/hparams_search/, which never reads test pairs)."""
    return str(ident["eval"].get("split") or "test")


def _is_number(v) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(float(v))


def _safe(s: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in str(s))[:60]


def _jsonable(r: dict) -> dict:
    out = {}
    for k, v in r.items():
        if hasattr(v, "tolist"):
            v = v.tolist()
        if isinstance(v, float) and not math.isfinite(v):
            v = None
        out[k] = v
    return out


__all__ = ["Evaluator", "check_shared_weights"]
