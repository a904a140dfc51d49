"""Experiment -> cells -> stage chains -> evaluation runs -> table: the coordinator.

In: the composed config (``run_experiment(cfg)`` is what ``python -m oca_bench +experiment=NAME``
calls); this module (with ``__main__`` and ``lit``) reads DictConfig and hands plain dicts to
:class:`~oca_bench.run.chain.Plan` (cells, chains, eval identities),
:class:`~oca_bench.run.data_roles.DataRoles`
(data), :class:`~oca_bench.run.stages.StageRunner` (training, once per stage key) and
:class:`~oca_bench.run.evaluation.Evaluator` (once per evaluation key), then regenerates the tables
on the parent run (a sweep's: :class:`oca_bench.run.sweep.MultirunCallback`, when the sweep ends).

Out: ``Experiment(cfg).run() -> {parent_run_id, cells: name -> {run_id, status}, stages_trained,
stages_reused, checkpoints_quarantined, skips, data_sources, wall_time_s[, table]}``.

History stays true: every invocation gets a new parent run
(:meth:`oca_bench.tracking.tracker.Tracker.parent_for_invocation`); a rerun of a failed or
interrupted one is tagged ``oca_bench.resumes`` = the old parent, which keeps its status, reason
and tags, and reuses every stage and evaluation that finished (the caches), duplicating nothing.
Each command first closes the runs a killed earlier command left RUNNING, in every experiment of the
store (KILLED, "process died before the run ended"); the tracker re-points a moved or copied
store's artifact locations at its own ``mlartifacts`` when it opens it.

The dashboard (:mod:`oca_bench.run.run_info`): the MLflow experiment's description says which paper
tables it regenerates and what it runs; the parent run is named by what sets it apart
(:func:`oca_bench.tracking.names.parent_run_name`), holds the command-line overrides
(``override.<key>``) and the main settings as params and, once the tables are built, their
markdown as its description (which also saves the evaluation runs' view and tags the parent
``oca_bench.runs_url``). Runs of a job that differs from the experiment's defaults (a sweep's
values, OCA settings off their defaults) carry them in their names.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

from omegaconf import DictConfig

from oca_bench.config.options import load_option, plain
from oca_bench.config.schema import PROTOCOLS, no_experiment_message
from oca_bench.config.trainer import trainer_kwargs
from oca_bench.run.chain import Cell, Plan, stage_seed
from oca_bench.run.data_roles import DataRoles, role_key
from oca_bench.run.eval_cache import EvalCache
from oca_bench.run.evaluation import Evaluator
from oca_bench.run.run_info import (
    experiment_description,
    parent_settings,
    publish_tables,
    swept_values,
    table_options,
)
from oca_bench.run.runtime import EVAL_MODEL_KEYS, apply_trainer_settings, make_module
from oca_bench.run.stage_cache import StageCache
from oca_bench.run.stages import StageRunner
from oca_bench.run.sweep import (
    command_line,
    job_overrides,
    override_params,
    sweep_keys,
    sweep_parent_run,
)
from oca_bench.tracking.console import (
    quiet_libraries,
)
from oca_bench.tracking.names import parent_run_name, parse_overrides
from oca_bench.tracking.tracker import TAG, Tracker, git_revision
from oca_bench.util.errors import UsageError
from oca_bench.util.interrupts import sigterm_interrupts
from oca_bench.util.keys import content_key

log = logging.getLogger(__name__)
RUN_COUNTS = (  # run/<k> metrics
    "stages_trained",
    "stages_reused",
    "checkpoints_quarantined",
    "checkpoints_missing",
    "evaluations_computed",
    "evaluations_reused",
    "reused_across_code",
)


class Experiment:
    """A resolved experiment: its plan, data roles, evaluator and tracker."""

    def __init__(self, cfg: DictConfig, invocation: dict | None = None):
        """``invocation``: ``{"overrides": [...], "sweep_keys": [...], "sweep_parent": run id
        or None}`` of the command (default: read from Hydra and the environment); a worker
        process (:mod:`oca_bench.run.parallel`) gets its parent's."""
        self.invocation = invocation or {
            "overrides": job_overrides(),
            "sweep_keys": sweep_keys(),
            "sweep_parent": sweep_parent_run(),
        }
        exp = cfg.experiment
        if exp is None:
            raise UsageError(no_experiment_message())
        self.cfg, self.name, self.protocol = cfg, str(exp.name), str(exp.protocol)
        if self.protocol not in PROTOCOLS:
            raise UsageError(f"experiment {exp.name}: protocol {exp.protocol!r} not in {PROTOCOLS}")
        self.scale, source, targets = plain(cfg.scale), plain(cfg.source), plain(cfg.targets) or {}
        for t in exp.targets:
            if t != "source" and t not in targets:
                raise UsageError(f"experiment {self.name}: target {t!r} has no data config")
        baselines, two_stage = _baseline_options(cfg, self.scale)
        self.variants = {v: load_option("variant", v, cfg.variant) for v in exp.variants}
        paths, trainer = plain(cfg.paths), plain(cfg.trainer)
        self.processes = int(trainer.get("processes") or 1)  # trainer.processes: cell groups
        self.cache_dir = Path(paths["cache"])
        self.data = DataRoles(
            source,
            targets,
            self.scale,
            protocol=self.protocol,
            data_dir=paths["data"],
            cache_dir=self.cache_dir,
            seed=int(cfg.seed),
            num_workers=int(trainer["num_workers"]),
            processes=self.processes,  # the cores the cell groups will use write the scenes
            # a debug run generates small synthetic data (conf/debug/*.yaml), never the scale's
            synthetic_cap=plain(cfg.debug.get("synthetic")),
        )
        self.plan = Plan(
            name=self.name,
            protocol=self.protocol,
            scale=self.scale,
            oca=plain(cfg.oca),
            variants=self.variants,
            baselines=baselines,
            cell_baselines=tuple(exp.baselines),
            targets=tuple(exp.targets),
            # one chain per training seed (experiment.seeds; default: the run's seed)
            seeds=tuple(int(s) for s in (exp.get("seeds") or [cfg.seed])),
            run_seed=int(cfg.seed),
            datasets={role: self.data.dataset(role) for role in self.data.roles},
            data_identity=self.data.identity,
            two_stage=two_stage,
            swept=swept_values(
                cfg,
                parse_overrides(self.invocation["overrides"]),
                self.invocation["sweep_keys"],
            ),
            # experiment.cells ("baseline/variant"): the cells to run where not the whole grid
            only=tuple(tuple(str(c).split("/", 1)) for c in exp.get("cells") or []),
            trainer=trainer,  # Lightning arguments that change training enter the stage keys
        )
        self.cells = self.plan.cells
        # a sweep's experiment is described once, by the sweep (it knows the whole grid)
        description = None if self.invocation["sweep_parent"] else experiment_description(cfg)
        self.tracker = Tracker(
            cfg.tracking.uri, cfg.tracking.artifact_root, self.name, description=description
        )
        self.trainer_kwargs, self.config = trainer_kwargs(trainer), plain(cfg)
        self.evaluator = Evaluator(
            self.plan, self.data, self.tracker, self.make_module, self.trainer_kwargs, self.config
        )
        self.tracker.label_runs(cfg.get("tags"))
        apply_trainer_settings(trainer)

    def make_module(self, stage_cfg: dict, oca: dict | None):
        """The stage's LightningModule running OCA with ``oca`` (None: off), with the test-time
        settings of this config (``scale.eval``), never the stage's."""
        overlays = int(self.cfg.tracking.overlay_pairs)
        return make_module(stage_cfg, oca, self.scale["eval"], overlays)

    def check_pairs(self) -> dict:
        """Builds (or loads from the pair cache) the pairs every cell tests and trains on, the
        targets' first: each target's test split needs ``experiment.min_test_pairs`` (default
        1), each training split one pair; otherwise a one-line :class:`UsageError` naming the
        data key (:meth:`DataRoles.check_pairs`). The pairs stay built for the stages and
        evaluations. Returns ``"role:split" -> pairs``."""
        minimum = self.cfg.experiment.get("min_test_pairs")
        split = self.scale["eval"].get("split") or "test"  # val: a search (conf/hparams_search)
        need = {(cell.target, split): int(1 if minimum is None else minimum) for cell in self.cells}
        for cell in self.cells:
            for stage in self.plan.chain(cell).chain():
                need.setdefault((stage.config["train"]["role"], "train"), 1)
        return self.data.check_pairs(need, "experiment.min_test_pairs")

    def run(self) -> dict:
        """Every cell, then the table, under one parent run that always ends: FINISHED, FAILED
        (any exception, with the reason) or KILLED (Ctrl-C, SIGTERM)."""
        t0 = time.time()
        quiet_libraries()
        tags = {
            TAG + "experiment": self.name,
            TAG + "protocol": self.protocol,
            TAG + "scale": self.scale["name"],
            TAG + "git": git_revision(),
            TAG + "command": command_line(),
            TAG + "recipe": self.cfg.get("recipe"),  # None: no tag
            TAG + "debug": self.cfg.debug.get("name"),  # debug=fdr|limit|overfit; None: no tag
            TAG + "debug_note": self.cfg.debug.get("note"),
        }
        c = {k: v for k, v in self.config.items() if k not in ("hydra", "tags", "logger")}
        key = content_key({"cfg": c, "cells": [str(x) for x in self.cells]})  # this invocation's
        self.tracker.close_stale_runs()  # what a killed earlier command left RUNNING
        sweep_parent = self.invocation["sweep_parent"]
        overrides = [(k, v) for k, v, _ in parse_overrides(self.invocation["overrides"])]
        if sweep_parent:
            parent = sweep_parent  # named and given its params by the sweep
        else:
            name = parent_run_name(self.name, self.scale["name"], self.plan.seeds, overrides)
            parent = self.tracker.parent_for_invocation(name, key, tags)
        with (
            sigterm_interrupts(),
            self.tracker.lifecycle(parent, finish=False, name_interrupt=True),
        ):
            if not sweep_parent:
                params = {**override_params(overrides), **parent_settings(self.cfg)}
                self.tracker.log_new_params(parent, params)
            return self._run(parent, sweep_parent is not None, t0)

    def make_runner(self, parent: str) -> StageRunner:
        """The stage runner of this experiment, its train runs under ``parent``."""
        nan = self.cfg.debug.nan_stage  # test hook: stage name(s) whose weights turn NaN
        return StageRunner(
            cache=StageCache(self.cache_dir / "stages"),
            tracker=self.tracker,
            parent_run_id=parent,
            make_module=lambda c: self.make_module(c, c["oca"]),
            make_loaders=self.data.stage_loaders,
            trainer_kwargs=self.trainer_kwargs,
            nan_stages=tuple(str(s) for s in ([nan] if isinstance(nan, str) else nan or [])),
            reuse_across_code=not code_identity_on(self.cfg),
            tracking=self.config.get("tracking"),
            data=self.data,
            loggers=self.config.get("logger") or {},  # conf/logger/: beside MLflow, no key
        )

    def run_cells(self, parent: str, runner: StageRunner, evals: EvalCache) -> dict:
        """Every cell (:meth:`Evaluator.run_cells`), in ``trainer.processes`` worker processes
        where more than one (:mod:`oca_bench.run.parallel`; their stage bookkeeping joins
        ``runner``'s)."""
        processes = self.processes
        groups = self.evaluator.groups(self.cells)
        if processes <= 1 or len(groups) <= 1:
            return self.evaluator.run_cells(self.cells, parent, runner, evals)
        from omegaconf import OmegaConf

        from oca_bench.run import parallel

        name = self.plan.cell_name
        order = parallel.interleave(groups, lambda g: self.plan.cell_seed(g[0]))
        results, counts = parallel.run_groups(
            Experiment,
            OmegaConf.to_container(self.cfg, resolve=True),
            self.invocation,
            [[name(c) for c in g] for g in order],
            parent,
            min(processes, len(groups)),
            int(self.cfg.trainer.get("num_threads") or 1),
            needs=[[s.key for s in self.plan.chain(g[0]).chain()] for g in order],
            done=runner.cache.done,
        )
        for k in parallel.COUNTS:
            getattr(runner, k).extend(counts[k])
        self.evaluator.across_code.extend(counts["eval_across_code"])
        return self.evaluator.in_order(results, self.cells)

    def _run(self, parent: str, in_sweep: bool, t0: float) -> dict:
        runner = self.make_runner(parent)
        evals = EvalCache(self.cache_dir / "evals")
        self.check_pairs()  # before anything trains: a target without pairs fails here
        sources = self.data.sources()
        t = self.tracker
        # the data this command generated, timed apart from every stage's training
        made = {f"data/generation_time_s/{r}": s for r, s in self.data.generated.items()}
        if made:
            t.log_metrics(parent, {"data/generation_time_s": sum(made.values()), **made})
        t.log_dict(parent, sources, f"data/sources_{content_key(sources)}.json")
        fps = {f"data.{r}.fingerprint": d.get("sha256", "synthetic") for r, d in sources.items()}
        t.log_new_params(parent, fps)  # a sweep's parent: the first job's (each eval has its own)
        results = self.run_cells(parent, runner, evals)
        across = runner.across_code + self.evaluator.across_code
        if across:  # cache.code_identity=false reused something: the tables say so
            n_stages, n_evals = len(runner.across_code), len(self.evaluator.across_code)
            what = f"{n_stages} stage(s), {n_evals} evaluation(s)"
            t.client.set_tag(parent, TAG + "reused_across_code", what)
        skips = self.data.skips
        # this job's record (oca_bench.report.tables.cell_runs): label, swept values,
        # overrides, cells
        job = {"label": self.plan.run_label(True), "swept": dict(self.plan.swept)}
        record = {"job": {**job, "overrides": self.invocation["overrides"]}, "cells": results}
        t.log_dict(parent, record, f"cells/{content_key(record)}.json")  # one per sweep job
        t.log_dict(parent, skips, "data/skips.json")
        skipped = {f"data/skipped/{k.replace(':', '_')}": sum(v.values()) for k, v in skips.items()}
        summary = {
            "parent_run_id": parent,
            "cells": results,
            "stages_trained": list(runner.trained),
            "stages_reused": sorted(set(runner.reused)),
            "checkpoints_quarantined": list(runner.quarantined),
            "checkpoints_missing": list(runner.missing),
            "evaluations_computed": [n for n, r in results.items() if r["status"] == "finished"],
            "evaluations_reused": [n for n, r in results.items() if r["status"] == "reused"],
            "reused_across_code": runner.across_code + self.evaluator.across_code,
            "skips": skips,
            "data_sources": sources,
            "wall_time_s": time.time() - t0,
        }
        counts = {f"run/{k}": len(summary[k]) for k in RUN_COUNTS}
        t.log_metrics(parent, {**counts, "run/wall_time_s": summary["wall_time_s"], **skipped})
        if not in_sweep:
            summary["table"] = publish_tables(
                t,
                parent,
                self.cfg.experiment.tables,
                **table_options(self.cfg),
                summary=lambda: self.summary_line(summary, time.time() - t0),
            )
            failed = [n for n, r in results.items() if r["status"] == "failed"]
            if failed:
                log.warning("%d cell(s) failed: %s", len(failed), ", ".join(failed))
        return summary

    def summary_line(self, summary: dict, seconds: float) -> str:
        """The run's last line: cells, seeds, stages and evaluations computed or reused, the
        processes, and the wall time of the whole command (tables included)."""
        m, s = divmod(round(seconds), 60)
        processes = self.processes
        cells, seeds = len(summary["cells"]), len(self.plan.seeds)
        return (
            f"{self.name}: {cells} cells ({cells // seeds} x {seeds} seed(s)); "
            f"{len(summary['stages_trained'])} stages trained, "
            f"{len(summary['stages_reused'])} reused; "
            f"{len(summary['evaluations_computed'])} evaluations computed, "
            f"{len(summary['evaluations_reused'])} reused; {processes} process(es); "
            f"{m} min {s} s"
        )


def _baseline_options(cfg: DictConfig, scale: dict) -> tuple[dict, frozenset]:
    """The ``conf/baseline`` options of the experiment's baselines (+ ``matr`` where a chain
    starts from Matr's pretraining) and the baselines whose chains do: the two-stage ones
    (their adapter class's ``schedule``) and those of ``scale.train.start_from_matr``."""
    from oca_bench.models.baselines import adapter_class

    names = list(cfg.experiment.baselines)
    options = {b: load_option("baseline", b, cfg.baseline) for b in names}
    from_matr = set(scale["train"].get("start_from_matr") or [])  # optional: none
    for b in from_matr:
        try:
            if b == "matr":
                raise UsageError("matr is the baseline they start from")
            load_option("baseline", b)
        except ValueError as e:
            raise UsageError(f"scale.train.start_from_matr: {b!r}: {e}") from None
    two_stage = {b for b in names if adapter_class(b).schedule == "two_stage"} | from_matr
    if two_stage and "matr" not in options:
        options["matr"] = load_option("baseline", "matr")
    return options, frozenset(two_stage)


def code_identity_on(cfg: DictConfig) -> bool:
    """``cache.code_identity`` (conf/config.yaml): true unless set to false."""
    cache = cfg.get("cache") or {}
    value = cache.get("code_identity", True)
    if not isinstance(value, bool):
        raise UsageError(f"cache.code_identity={value!r}: expected true or false")
    return value


def run_experiment(cfg: DictConfig) -> dict:
    return Experiment(cfg).run()


__all__ = ["EVAL_MODEL_KEYS", "Cell", "Experiment", "role_key", "run_experiment", "stage_seed"]
