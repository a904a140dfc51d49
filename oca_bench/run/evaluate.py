"""One checkpoint evaluated, nothing trained: what ``python -m oca_bench.evaluate`` runs.

In: the composed ``conf/evaluate.yaml`` (``ckpt_path``: a stage key of ``<paths.cache>/stages``,
an MLflow train run id or a ``model.pt`` path, read by
:func:`oca_bench.run.checkpoints.load_checkpoint`, checksum checked; ``ckpt_format:
matr_official``: a foreign checkpoint, read by ``oca_bench.models.importers``), ``variants``
(null: the checkpoint's own), ``target`` (the ``data@target`` node; absent: the test split of
the data the checkpoint was trained on, rebuilt from its stage config's data identity), ``oca``,
``scale``, ``trainer``, ``tracking``.

The evaluation is an experiment's cell with a chain of one given stage: :class:`CheckpointPlan`
is the experiment's :class:`oca_bench.run.chain.Plan` whose chain is the checkpoint, so its
evaluation identity (and key: stage key, OCA at test, test data identity, ``scale.eval``, the
eval code's digest, the weights' SHA-256; a foreign checkpoint adds its format and file
SHA-256) is the experiment's; :class:`oca_bench.run.evaluation.Evaluator` evaluates each
(variant, target) cell under :class:`oca_bench.run.eval_cache.EvalCache`, so an evaluation
the experiment already made of the same stage is reused, and a second identical call too.

Out: MLflow experiment ``evaluate``: a parent run (``oca_bench.kind = table``) with the table
``evaluate`` (:func:`eval_table_spec`: the evaluated cells, paired gains of each variant over
ref where evaluated, else base, the paper's printed numbers and verdicts where a paper table of
the same protocol, source and target prints the cell) and one eval run per cell, tagged as the
experiment's (``oca_bench.kind = eval``, baseline, variant, target, ...) plus
``oca_bench.ckpt_path``, ``oca_bench.checkpoint_sha256``, ``oca_bench.ckpt_format``.

A checkpoint that does not fit the composed model (another scale or baseline) is a
:class:`UsageError` naming the keys that differ.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path

from omegaconf import DictConfig

from oca_bench.config.options import load_option, plain
from oca_bench.config.trainer import trainer_kwargs
from oca_bench.data.names import AUTO_SPLIT, dataset_name
from oca_bench.run.chain import Cell, Plan, stage_config
from oca_bench.run.checkpoints import LoadedCheckpoint, load_checkpoint
from oca_bench.run.data_roles import DataRoles
from oca_bench.run.eval_cache import EvalCache
from oca_bench.run.evaluation import Evaluator
from oca_bench.run.experiment import code_identity_on
from oca_bench.run.runtime import EVAL_MODEL_KEYS, apply_trainer_settings, make_module
from oca_bench.run.sweep import command_line, job_overrides, override_params
from oca_bench.tracking.console import quiet_libraries
from oca_bench.tracking.names import parse_overrides
from oca_bench.tracking.tracker import TAG, Tracker, git_revision
from oca_bench.util.determinism import state_dict_sha256
from oca_bench.util.errors import UsageError
from oca_bench.util.interrupts import sigterm_interrupts
from oca_bench.util.keys import content_key

log = logging.getLogger(__name__)

EXPERIMENT = "evaluate"  # the MLflow experiment
TABLE = "evaluate"  # the table built on the parent run (eval_table_spec)


@dataclass(frozen=True)
class CheckpointStage:
    """The evaluated checkpoint as the last (and only) stage of a cell's chain: ``key`` (its
    stage key; None for a foreign checkpoint), ``name``, ``config`` (its stage config)."""

    key: str | None
    name: str
    config: dict

    def chain(self) -> list[CheckpointStage]:
        return [self]


class CheckpointStages:
    """What :class:`oca_bench.run.evaluation.Evaluator` asks of a stage runner, for one
    checkpoint already at hand: nothing to train, its weights and its record."""

    reuse_across_code = False

    def __init__(self, state_dict: dict, weights: str, info: dict):
        self.state_dict, self.weights, self.info = state_dict, weights, info
        self.cache = self  # Evaluator reads runner.cache.load / runner.cache.meta

    def ensure(self, spec) -> None:
        return None

    def resolve(self, key):
        return key

    def weights_sha256(self, key) -> str:
        return self.weights

    def load(self, key) -> dict:
        return {"state_dict": self.state_dict}

    def meta(self, key) -> dict:
        return self.info


@dataclass(frozen=True)
class CheckpointPlan(Plan):
    """An experiment plan whose every cell's chain is the given checkpoint (``stage``);
    ``foreign``: ``{format, sha256}`` of a foreign checkpoint, part of its evaluation
    identity (it has no stage key)."""

    stage: CheckpointStage | None = None
    foreign: dict | None = None

    def chain(self, cell: Cell) -> CheckpointStage:  # type: ignore[override]
        return self.stage

    def eval_identity(self, cell: Cell, last) -> dict:
        ident = super().eval_identity(cell, last)
        return {**ident, "checkpoint": self.foreign} if self.foreign else ident


class CheckpointEvaluator(Evaluator):
    """The experiment's evaluator, its runs also tagged with the checkpoint they test."""

    def __init__(self, *args, checkpoint_tags: dict, **kw):
        super().__init__(*args, **kw)
        self.checkpoint_tags = checkpoint_tags

    def eval_tags(self, cell, last, ident) -> dict:
        return {**super().eval_tags(cell, last, ident), **self.checkpoint_tags}


# ---------------------------------------------------------------------------- the checkpoint


def _cache_root(cfg: DictConfig) -> Path:
    return Path(str(cfg.paths.cache)) / "stages"


def read_checkpoint(cfg: DictConfig) -> LoadedCheckpoint:
    """``ckpt_path`` read and checked; a reference that names nothing, or a file that fails
    its checksum, is a :class:`UsageError` naming ``ckpt_path``."""
    from oca_bench.run.stage_cache import CheckpointError

    ref = str(cfg.ckpt_path)
    try:
        return load_checkpoint(ref, cache_root=_cache_root(cfg), tracking_uri=str(cfg.tracking.uri))
    except CheckpointError as e:
        raise UsageError(f"ckpt_path={ref!r}: {e}") from None
    except Exception as e:  # noqa: BLE001 - not a file, not a key, not a run of this store
        text = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise UsageError(
            f"ckpt_path={ref!r}: not a checkpoint file, a stage key of {_cache_root(cfg)} or a "
            f"train run id of {cfg.tracking.uri} ({text})"
        ) from None


def _flat(d, prefix: str = "") -> dict:
    out = {}
    for k, v in (d or {}).items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flat(v, key + "."))
        else:
            out[key] = v
    return out


_ABSENT = "(absent)"


def fit_problems(stage_cfg: dict, scale: dict, baseline: dict | None) -> list[str]:
    """How the checkpoint's stage config differs from the composed model: the keys of
    ``scale.model`` (the loss, training only, and the test-time matching keys left out) and,
    where ``baseline=NAME`` is selected, the baseline and its adapter; ``[]``: it fits."""
    mine, theirs = _flat(scale["model"]), _flat(stage_cfg.get("model"))
    skip = lambda k: k.startswith("loss.") or k in EVAL_MODEL_KEYS  # noqa: E731
    out = [
        f"scale.model.{k} (checkpoint {theirs.get(k, _ABSENT)}, scale={scale['name']} "
        f"{mine.get(k, _ABSENT)})"
        for k in sorted(set(mine) | set(theirs))
        if not skip(k) and mine.get(k, _ABSENT) != theirs.get(k, _ABSENT)
    ]
    if baseline is not None:
        if baseline.get("name") != stage_cfg.get("baseline"):
            out.append(f"baseline (checkpoint {stage_cfg.get('baseline')}, {baseline.get('name')})")
        elif (baseline.get("adapter") or {}) != (stage_cfg.get("adapter") or {}):
            a, b = _flat(stage_cfg.get("adapter")), _flat(baseline.get("adapter"))
            out += [
                f"baseline.adapter.{k} (checkpoint {a.get(k, _ABSENT)}, {b.get(k, _ABSENT)})"
                for k in sorted(set(a) | set(b))
                if a.get(k, _ABSENT) != b.get(k, _ABSENT)
            ]
    return out


def _fitting_scales(stage_cfg: dict) -> list[str]:
    """The scale options whose model the checkpoint fits (for the message)."""
    from oca_bench.config.compose import compose
    from oca_bench.config.options import available

    out = []
    for name in available("scale"):
        try:
            scale = plain(compose([f"scale={name}", "ckpt_path=x"], "evaluate").scale)
        except Exception:  # noqa: BLE001 - a hint only
            continue
        if not fit_problems(stage_cfg, scale, None):
            out.append(name)
    return out


def check_fit(ref: str, stage_cfg: dict, scale: dict, baseline: dict | None, state: dict) -> None:
    """:class:`UsageError` unless the checkpoint fits the composed model: its settings
    (:func:`fit_problems`) and its tensors (a strict ``load_state_dict``)."""
    problems = fit_problems(stage_cfg, scale, baseline)
    if problems:
        hint = _fitting_scales(stage_cfg) if any(p.startswith("scale.") for p in problems) else []
        more = f"; it fits scale={' or scale='.join(hint)}" if hint else ""
        shown = "; ".join(problems[:4])
        if len(problems) > 4:
            shown += f"; ... ({len(problems)} keys)"
        raise UsageError(
            f"ckpt_path={ref!r}: the checkpoint does not fit the composed model: {shown}{more}"
        )
    module = make_module(stage_cfg, None, scale["eval"], 0)
    try:
        module.load_state_dict(state)
    except RuntimeError as e:
        lines = [s.strip() for s in str(e).splitlines() if s.strip()]
        raise UsageError(
            f"ckpt_path={ref!r}: its tensors do not fit the composed model: "
            + " ".join(lines[1:3])[:300]
        ) from None


def foreign_checkpoint(cfg: DictConfig, scale: dict, baseline: dict) -> tuple[dict, dict, str]:
    """``(stage config, state dict, file SHA-256)`` of ``ckpt_path`` in ``ckpt_format``
    (``oca_bench.models.importers.load_foreign_checkpoint`` fills a module of the composed
    model)."""
    from oca_bench.util.keys import file_sha256

    ref, fmt = str(cfg.ckpt_path), str(cfg.ckpt_format)
    try:
        from oca_bench.models.importers import load_foreign_checkpoint
    except ImportError:
        raise UsageError(
            f"ckpt_format={fmt}: this installation has no importer of foreign checkpoints "
            "(oca_bench.models.importers is missing)"
        ) from None
    if not Path(ref).is_file():
        raise UsageError(f"ckpt_path={ref!r}: no such file (ckpt_format={fmt} reads a file)")
    stage_cfg = stage_config(
        baseline["name"],
        baseline.get("adapter"),
        scale,
        {"foreign": fmt},
        role="source",
        epochs=0,
        oca=None,
        seed=int(cfg.seed),
    )
    module = make_module(stage_cfg, None, scale["eval"], 0)
    try:
        load_foreign_checkpoint(ref, fmt, module.model)  # the skeleton: their names map onto it
    except (ValueError, KeyError, RuntimeError, OSError) as e:
        raise UsageError(f"ckpt_path={ref!r} (ckpt_format={fmt}): {e}") from None
    state = {k: v.detach().clone() for k, v in module.state_dict().items()}
    return stage_cfg, state, file_sha256(ref)


# ---------------------------------------------------------------------------- data


def trained_on(stage_cfg: dict) -> dict | None:
    """The data config of the data a stage trained on, rebuilt from its data identity (the
    reader settings; root null: a synthetic set is found or generated again where the
    experiment puts it), its split the stage's; None where the identity is not one of ours."""
    ident = stage_cfg.get("data") or {}
    data = ident.get("data")
    if not isinstance(data, dict) or "format" not in data:
        return None
    out = {**data, "dataset": dataset_name(data), "root": None}
    if ident.get("split"):
        out["split_protocol"] = ident["split"]
    return out


def data_roles(cfg: DictConfig, stage_cfg: dict, scale: dict) -> tuple[DataRoles, str, str]:
    """``(DataRoles, the role tested, protocol)``: the checkpoint's own data (role ``source``,
    protocol standard) or ``target`` (role = its dataset; zero_shot where that is another
    dataset than the one the checkpoint trained on: a real target is then tested on all its
    pairs unless its ``split_protocol`` says otherwise, as in an experiment,
    :meth:`DataRoles.split_protocol`). The point pyramid's neighbour limits are
    calibrated on the training data where it is synthetic (the experiment's), else on the
    target's."""
    own = trained_on(stage_cfg)
    target = plain(cfg.get("target")) if cfg.get("target") is not None else None
    ref = str(cfg.ckpt_path)
    if target is None:
        if own is None:
            raise UsageError(
                f"ckpt_path={ref!r}: the checkpoint records no training data of oca_bench's; "
                "name the test data with data@target=OPTION (e.g. data@target=seven_scenes "
                "target.root=DIR)"
            )
        if not own.get("synthetic"):
            raise UsageError(
                f"ckpt_path={ref!r}: it trained on real {own['dataset']} data, whose folder the "
                f"checkpoint does not record; name it: data@target={own['format']} "
                "target.root=DIR"
            )
        source, targets, role, protocol = own, {}, "source", "standard"
    else:
        name = dataset_name(target)
        source = own if own is not None and own.get("synthetic") else target
        if source is target and target.get("split_protocol") == "all":
            # the neighbour limits calibrate on a training split, which all leaves empty
            source = {**target, "split_protocol": AUTO_SPLIT}
        targets, role = {name: target}, name
        trained = dataset_name(own) if own is not None else cfg.get("trained_on")
        protocol = "standard" if trained == name else "zero_shot"
    roles = DataRoles(
        source,
        targets,
        scale,
        protocol=protocol,
        data_dir=str(cfg.paths.data),
        cache_dir=str(cfg.paths.cache),
        seed=int(cfg.seed),
        num_workers=int(cfg.trainer.num_workers),
    )
    if role == "source" and own is not None and roles.identity("source") != stage_cfg["data"]:
        log.warning(
            "the test data rebuilt from the checkpoint's data identity is not the data it "
            "trained on (another scale.data?): its test split is evaluated all the same"
        )
    return roles, role, protocol


# ---------------------------------------------------------------------------- the table


def eval_table_spec(plan: Plan, cells: list[Cell]) -> dict:
    """The table of the evaluated cells (a table spec of :mod:`oca_bench.report.paper`,
    active through :func:`oca_bench.report.paper.extra_tables`; built by
    :func:`oca_bench.report.derived.own_table_spec`): rows = the cells; gains of each variant
    over ``ref`` where it is evaluated, else over ``base``; the paper's printed values and
    gains (and so verdicts) where a regenerated paper table of the same protocol, source and
    target prints the cell and measures the gain over the same reference."""
    from oca_bench.report import derived

    variants = list(dict.fromkeys(c.variant for c in cells))
    baseline = cells[0].baseline
    key = (plan.protocol, plan.source_dataset, plan.target_name(cells[0]))
    gains = derived.default_gains(variants)
    values, printed, where = derived.paper_cells(key, baseline, variants, gains)
    caption = (
        f"{baseline} checkpoint evaluated as {', '.join(variants)} on {key[2]} "
        f"(trained on {key[1]})" + (f"; paper numbers of {where['paper_label']}" if where else "")
    )
    return derived.own_table_spec(
        TABLE, key, [baseline], variants, caption, "evaluate", values, printed
    )


# ---------------------------------------------------------------------------- the run


def run_evaluate(cfg: DictConfig) -> dict:
    """Evaluate ``cfg.ckpt_path`` (see the module docstring); returns ``{parent_run_id, cells:
    name -> {run_id, status: finished | reused | failed, ...}, table, wall_time_s}``."""
    from oca_bench.report import paper as paper_mod

    t0 = time.time()
    quiet_libraries()
    scale, ref = plain(cfg.scale), str(cfg.ckpt_path)
    selected = plain(cfg.get("baseline")) if cfg.get("baseline") is not None else None
    if cfg.get("trained_on") is not None and cfg.ckpt_format is None:
        raise UsageError(
            f"trained_on={cfg.trained_on}: only for a foreign checkpoint (ckpt_format=...); "
            "oca_bench's own checkpoints record the data they trained on"
        )
    if cfg.ckpt_format is not None:
        baseline = selected or load_option("baseline", "matr")
        stage_cfg, state, file_sha = foreign_checkpoint(cfg, scale, baseline)
        weights = state_dict_sha256(state)
        stage = CheckpointStage(None, f"{baseline['name']} ({cfg.ckpt_format})", stage_cfg)
        foreign, info = {"format": str(cfg.ckpt_format), "sha256": file_sha}, {}
    else:
        ck = read_checkpoint(cfg)
        stage_cfg, state, file_sha, info = ck.config, ck.state_dict, ck.sha256, ck.info
        check_fit(ref, stage_cfg, scale, selected, state)
        weights = info.get("weights_sha256") or state_dict_sha256(state)
        name = info.get("name") or stage_cfg["baseline"]
        stage = CheckpointStage(info.get("key") or content_key(stage_cfg), name, stage_cfg)
        foreign = None
    data, role, protocol = data_roles(cfg, stage_cfg, scale)
    b = stage_cfg["baseline"]
    default = "oca" if stage_cfg.get("oca") else "base"
    names = [str(v) for v in (cfg.variants or [default])]
    variants = {v: load_option("variant", v) for v in names}
    trainer = plain(cfg.trainer)
    datasets = {r: data.dataset(r) for r in data.roles}
    if foreign is not None:  # the label of what it trained on (its data is the target's)
        datasets["source"] = str(cfg.get("trained_on") or "unknown")
    plan = CheckpointPlan(
        name=EXPERIMENT,
        protocol=protocol,
        scale=scale,
        oca=plain(cfg.oca),
        variants=variants,
        baselines={b: {"adapter": stage_cfg.get("adapter") or {}}},
        cell_baselines=(b,),
        targets=(role,),
        seeds=(int(stage_cfg.get("seed", cfg.seed)),),
        run_seed=int(stage_cfg.get("seed", cfg.seed)),
        datasets=datasets,
        data_identity=data.identity,
        trainer=trainer,
        stage=stage,
        foreign=foreign,
    )
    cells = plan.cells
    spec = eval_table_spec(plan, cells)
    config = plain(cfg)
    config["experiment"] = {**(config.get("experiment") or {}), "tables": [TABLE]}
    tracker = Tracker(
        cfg.tracking.uri,
        cfg.tracking.artifact_root,
        EXPERIMENT,
        description="Evaluations of trained checkpoints (python -m oca_bench.evaluate), "
        "nothing trained: one parent run per call with the table, one eval run per variant "
        "and target.",
    )
    tracker.label_runs(cfg.get("tags"))
    overlays = int(cfg.tracking.overlay_pairs)
    tags = {
        TAG + "ckpt_path": ref,
        TAG + "checkpoint_sha256": file_sha,
        TAG + "ckpt_format": cfg.ckpt_format,
    }
    evaluator = CheckpointEvaluator(
        plan,
        data,
        tracker,
        lambda c, oca: make_module(c, oca, scale["eval"], overlays),
        trainer_kwargs(trainer),
        config,
        checkpoint_tags=tags,
    )
    apply_trainer_settings(trainer)
    if not code_identity_on(cfg):
        log.info("cache.code_identity=false: evaluate reuses only evaluations of this code")
    with paper_mod.extra_tables({TABLE: spec}):
        return _run(cfg, plan, data, tracker, evaluator, stage, (state, weights, info), tags, t0)


def _run(cfg, plan, data, tracker, evaluator, stage, checkpoint, tags, t0) -> dict:
    """The parent run, the cells' evaluations and the table (:func:`run_evaluate`)."""
    from oca_bench.run.run_info import publish_tables, table_options
    from oca_bench.tracking.names import swept_label

    state, weights, info = checkpoint
    cells = plan.cells
    overrides = [(k, v) for k, v, _ in parse_overrides(job_overrides())]
    shown = swept_label((k, v) for k, v in overrides if k not in ("ckpt_path", "paths.outputs"))
    name = f"evaluate {stage.name} scale={plan.scale['name']}" + (f" {shown}" if shown else "")
    parent_tags = {
        **tags,
        TAG + "experiment": EXPERIMENT,
        TAG + "protocol": plan.protocol,
        TAG + "scale": plan.scale["name"],
        TAG + "git": git_revision(),
        TAG + "command": command_line("oca_bench.evaluate"),
        TAG + "recipe": cfg.get("recipe"),
        TAG + "stage_key": stage.key,
        TAG + "weights_sha256": weights,
    }
    c = {k: v for k, v in evaluator.config.items() if k != "hydra"}
    key = content_key({"cfg": c, "cells": [str(x) for x in cells], "weights": weights})
    tracker.close_stale_runs()
    parent = tracker.parent_for_invocation(name, key, parent_tags)
    with sigterm_interrupts(), tracker.lifecycle(parent, finish=False, name_interrupt=True):
        params = override_params(overrides)
        settings = {
            "scale": plan.scale["name"],
            "protocol": plan.protocol,
            "baseline": plan.cell_baselines[0],
            "variants": ",".join(plan.variants),
            "target": plan.target_name(cells[0]),
            "source": plan.source_dataset,
            **{f"oca.{k}": v for k, v in plan.oca_settings().items()},
        }
        tracker.log_new_params(parent, {**params, **settings})
        sources = data.sources()
        tracker.log_dict(parent, sources, f"data/sources_{content_key(sources)}.json")
        runner = CheckpointStages(state, weights, info)
        evals = EvalCache(Path(str(cfg.paths.cache)) / "evals")
        results = evaluator.run_cells(cells, parent, runner, evals)
        record = {"job": {"label": "", "swept": {}, "overrides": job_overrides()}, "cells": results}
        tracker.log_dict(parent, record, f"cells/{content_key(record)}.json")
        done = [n for n, r in results.items() if r["status"] == "finished"]
        reused = [n for n, r in results.items() if r["status"] == "reused"]
        wall = time.time() - t0
        tracker.log_metrics(
            parent,
            {
                "run/evaluations_computed": len(done),
                "run/evaluations_reused": len(reused),
                "run/wall_time_s": wall,
            },
        )
        text = publish_tables(tracker, parent, [TABLE], **table_options(cfg))
    failed = [n for n, r in results.items() if r["status"] == "failed"]
    if failed:
        log.warning("%d evaluation(s) failed: %s", len(failed), ", ".join(failed))
    return {
        "parent_run_id": parent,
        "cells": results,
        "evaluations_computed": done,
        "evaluations_reused": reused,
        "table": text,
        "wall_time_s": wall,
    }


__all__ = [
    "CheckpointPlan",
    "CheckpointStage",
    "eval_table_spec",
    "fit_problems",
    "run_evaluate",
    "trained_on",
]
