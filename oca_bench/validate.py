"""Validate the composed config before any work (data generation, training, MLflow runs).

The schemas below are the one place where the types, ranges and choices of the settings the
experiment reads live: plain dataclasses, one per config section, whose fields carry a
:class:`Spec` in their metadata. ``validate(cfg)`` walks the composed ``DictConfig`` along them
and raises :class:`UsageError` with one line that names the key, the bad value and what is
valid (``oca.gamma=0: expected a number > 0``); ``python -m oca_bench`` prints it as
``error: <message>`` and exits with status 2.

Conventions of the schemas:

- a field without a default is required; ``spec(optional=True)`` lets the key be absent (only
  where leaving it out has a meaning the code documents, e.g. ``experiment.tables``): the
  values the experiment reads are all in the config, none comes from a default in code;
- the annotation is the type: ``int`` (``bool`` is not an int here), ``float`` (ints are fine,
  nan / inf are not), ``str``, ``bool``, ``X | None`` (null allowed), ``list[X]``,
  ``dict[str, Schema]`` (``dict[str, Any]``: any values) or a nested schema;
- ``closed = True`` makes unknown keys of the section errors; ``patterns`` types keys of an
  open section by name (``epochs_*``); ``checks`` are cross-field rules of the section;
- ``spec(problem=f)``: ``f(value)`` says what is wrong with a value that has the right type and
  range (``paths.outputs=''``: the filesystem root), or None; ``spec(on_disk=f)`` the same for
  what the value names on disk (``source.root``: a folder that is not there, ``tracking.uri``:
  a store that is not a database), run only by ``validate(cfg, on_disk=True)`` (the command
  line's preflight and each job: the machine that runs it), so that a config can be checked
  on a machine without the data.

Command-line values arrive as whatever Hydra's grammar makes of them (``oca.tau=abc`` is the
string ``'abc'``, ``oca.gamma=2`` the int 2): nothing is coerced, a string is never a number.
"""

from __future__ import annotations

import dataclasses
import fnmatch
import functools
import math
import os
import types
import typing
from collections.abc import Callable, Sequence
from contextvars import ContextVar
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, Union

from omegaconf import DictConfig, ListConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from oca_bench import CONF_DIR, PAPER_DIR
from oca_bench.data.names import DATA_FORMATS, DATASETS, SPLIT_PROTOCOLS
from oca_bench.options import UsageError, available

CONF = CONF_DIR
PAPER_TABLES = PAPER_DIR
# the fixed choices (the group options are read from conf/ at validation time)
OCA_FORMS = ("paper", "reference", "simple_ddpm", "simple_fm")  # = oca_bench.oca.FORMS
OCA_PRUNES = ("softmax", "topk")  # = oca_bench.oca.PRUNES
PROTOCOLS = ("standard", "fine_tuning", "zero_shot")
# DATA_FORMATS (the raw readers and 2D3D-MATR's pickled pairs) and DATASETS: oca_bench.data.names
ON_BAD_FRAME = ("skip", "raise")
ACCELERATORS = ("cpu", "gpu", "cuda", "mps", "auto")


def no_experiment_message() -> str:
    names = ", ".join(available("experiment"))
    return (
        "no experiment given: run `python -m oca_bench experiment=NAME` (or +experiment=NAME) "
        f"with NAME one of {names} (e.g. `python -m oca_bench experiment=zero_shot scale=smoke`;"
        " --help lists every option)"
    )


# ---------------------------------------------------------------------------- schema language

Choices = Sequence[Any] | Callable[[DictConfig], Sequence[Any]]


@dataclass(frozen=True)
class Spec:
    """Range and choices of one setting (for a list: of each item, unless ``item`` is given)."""

    ge: float | None = None  # value >= ge
    gt: float | None = None  # value > gt
    le: float | None = None  # value <= le
    lt: float | None = None  # value < lt
    choices: Choices | None = None  # fixed, or computed from the whole config
    special: tuple = ()  # values accepted besides type and range (trainer.devices=-1)
    item: Spec | None = None  # spec of list items when it differs from the scalar's
    min_items: int = 0  # lists: at least this many items
    max_items: int | None = None  # lists: at most this many items
    problem: Callable[[Any], str | None] | None = None  # what else is wrong with a value
    on_disk: Callable[[Any], str | None] | None = None  # ... with what it names on disk
    example: str | None = None  # shown when a mandatory ``???`` is unset; {key}, {<sibling>}
    hint: str | None = None  # appended to the message of a bad value


def spec(*, optional: bool = False, **kw) -> Any:
    """A schema field: ``spec(ge=0)`` required, ``spec(optional=True, gt=0)`` may be absent."""
    meta = {"spec": Spec(**kw)}
    return field(default=None, metadata=meta) if optional else field(metadata=meta)


# ---------------------------------------------------------------------------- value problems

# whether the ``on_disk`` problems are checked (set by :func:`validate`)
_on_disk: ContextVar[bool] = ContextVar("oca_bench_validate_on_disk", default=False)


def _own_folder(value: str) -> str | None:
    """A folder a run writes under (``paths.outputs``, ``paths.cache``, ``paths.data``): not
    empty, not blank, not the filesystem root (``paths.outputs=`` would put mlflow.db, cache/,
    data/ and runs/ in ``/``)."""
    if not value.strip():
        return "an empty path: what goes there would be written into /; expected a folder"
    real = Path(os.path.realpath(value))
    if real == real.parent:
        return "the filesystem root; expected a folder of its own"
    return None


def _existing_folder(value: str) -> str | None:
    """A data root is a folder that exists."""
    if not value.strip():
        return "an empty path; expected the dataset's folder"
    path = Path(value)
    if not path.exists():
        return "no such folder (the dataset's root)"
    if not path.is_dir():
        return "not a folder (the dataset's root)"
    return None


def store_problem(db: str | os.PathLike, timeout: float = 30) -> str | None:
    """What is wrong with the SQLite file of an MLflow store, or None: an absent file is fine
    (a run creates it), one SQLite cannot read as a database is not (``file is not a
    database``, ``database disk image is malformed``); a store another process holds locked
    past ``timeout`` seconds is not called corrupt. Opened read-only: nothing is written."""
    import sqlite3

    path = Path(db)
    if not path.is_file():
        return None
    try:
        con = sqlite3.connect(f"{path.resolve().as_uri()}?mode=ro", uri=True, timeout=timeout)
        try:
            con.execute("SELECT count(*) FROM sqlite_master").fetchone()
        finally:
            con.close()
    except sqlite3.DatabaseError as e:
        if type(e) is not sqlite3.DatabaseError:  # locked, busy, no permission: not corrupt
            return None
        return (
            f"{path} is not a readable MLflow store (SQLite: {e}); move it aside to start a "
            "new store"
        )
    return None


def _readable_store(uri: str) -> str | None:
    """``tracking.uri``: a SQLite store's file, when there, is a database."""
    return store_problem(uri[len("sqlite:///") :]) if uri.startswith("sqlite:///") else None


# ---------------------------------------------------------------------------- cross-field checks


def _cuda_available() -> bool:
    import torch  # only for GPU trainers: a CPU run never pays torch's import here

    return bool(torch.cuda.is_available())


def _trainer_devices(node: DictConfig, path: str, root: DictConfig) -> None:
    acc, devices = node.get("accelerator"), node.get("devices")
    many = devices == -1 or isinstance(devices, ListConfig)  # all GPUs / GPU ids
    if acc in ("gpu", "cuda") or (acc == "auto" and many):
        if not _cuda_available():
            raise UsageError(
                f"{path}.accelerator={_show(acc)}: no GPU is visible "
                "(torch.cuda.is_available() is false); use trainer=cpu"
            )
    elif acc == "cpu" and many:
        raise UsageError(
            f"{path}.devices={_show(devices)}: with {path}.accelerator='cpu' devices is a number "
            "of processes >= 1 (or use trainer=gpu / trainer=ddp on a GPU machine)"
        )


# ---------------------------------------------------------------------------- the schemas


@dataclass(kw_only=True)
class OcaSchema:
    """``oca``: the OCA layer (oca_bench.oca.OCA)."""

    closed: ClassVar[bool] = True
    T: int = spec(ge=0)
    tau: float = spec(ge=0)
    gamma: float = spec(gt=0)
    omega: float = spec(ge=0, le=1)
    form: str = spec(choices=OCA_FORMS)
    # the design switches; absent = the paper's design (oca_bench.chain.OCA_SWITCHES)
    prune: str = spec(optional=True, choices=OCA_PRUNES)
    k: int = spec(optional=True, ge=1, hint="K of oca.prune=topk")
    normalise: bool = spec(optional=True)


def _experiment_cells(node: DictConfig, path: str, root: DictConfig) -> None:
    """``experiment.cells``: ``baseline/variant`` pairs of the experiment's own lists."""
    for i, c in enumerate(node.get("cells") or []):
        b, _, v = str(c).partition("/")
        if b not in (node.get("baselines") or []) or v not in (node.get("variants") or []):
            raise UsageError(
                f"{path}.cells[{i}]={_show(c)}: expected 'BASELINE/VARIANT' with BASELINE one of "
                f"{path}.baselines and VARIANT one of {path}.variants"
            )


def _variant_oca(node: DictConfig, path: str, root: DictConfig) -> None:
    """A variant's own OCA settings (``oca:`` of conf/variant/<name>.yaml, e.g. ``form:
    simple_ddpm``) over ``oca``: the same schema, the error naming the variant's key."""
    from oca_bench.options import load_option

    exp = node.get("experiment")
    for v in exp.get("variants") or []:
        content = load_option("variant", str(v), node.get("variant"))
        own = content.get("oca")
        if own is None:
            continue
        if not isinstance(own, dict):
            raise UsageError(f"variant/{v}.yaml: oca={_show(own)}: expected a mapping")
        merged = OmegaConf.merge(node.get("oca") or {}, OmegaConf.create(own))
        _check_node(merged, OcaSchema, f"variant/{v}.yaml: oca", root)


@dataclass(kw_only=True)
class ExperimentSchema:
    """``experiment`` (set by conf/experiment/*.yaml): what to run."""

    checks: ClassVar[tuple] = (_experiment_cells,)

    name: str = spec()
    protocol: str = spec(choices=PROTOCOLS)
    baselines: list[str] = spec(choices=lambda root: available("baseline"), min_items=1)
    variants: list[str] = spec(choices=lambda root: available("variant"), min_items=1)
    targets: list[str] = spec(
        choices=lambda root: ["source", *(root.get("targets") or {})],
        min_items=1,
        hint="a target is 'source' or a data config added as +data@targets.NAME=OPTION",
    )
    tables: list[str] = spec(
        optional=True, choices=lambda root: sorted(p.stem for p in PAPER_TABLES.glob("*.yaml"))
    )
    sweep_params: list[str] = spec(optional=True)
    seeds: list[int] | None = spec(optional=True, min_items=1, ge=0)
    # the cells to run where not every baseline x variant ("matr/simple_ddpm", "diff_reg/base")
    cells: list[str] | None = spec(optional=True, min_items=1)


def _trainer_arguments(node: DictConfig, path: str, root: DictConfig) -> None:
    """A ``trainer`` key the schema does not list (``+trainer.X=...``, a user's trainer config)
    must be an argument of ``lightning.Trainer`` that oca_bench does not set itself."""
    listed = {f.name for f in dataclasses.fields(TrainerSchema)}
    extra = [str(k) for k in node if k not in listed]
    if not extra:
        return
    from oca_bench.runtime import SET_BY_OCA_BENCH, lightning_trainer_args, trainer_arg_problem

    for name in extra:
        if name not in lightning_trainer_args() or name in SET_BY_OCA_BENCH:
            raise UsageError(f"{_join(path, name)}: {trainer_arg_problem(name)}")


def _batch_limits(node: DictConfig, path: str, root: DictConfig) -> None:
    """Lightning's batch limits: an int is a number of batches, a float a fraction <= 1."""
    for name in BATCH_LIMITS:
        v = node.get(name)
        if isinstance(v, float) and v > 1:
            raise UsageError(
                f"{_join(path, name)}={_show(v)}: a float is a fraction of the batches, in "
                f"[0, 1]; a number of batches is an int ({_join(path, name)}={int(v)})"
            )


BATCH_LIMITS = (
    "limit_train_batches",
    "limit_val_batches",
    "limit_test_batches",
    "limit_predict_batches",
    "overfit_batches",
)


@dataclass(kw_only=True)
class TrainerSchema:
    """``trainer`` (conf/trainer/*.yaml): Lightning Trainer and DataLoader settings. Besides
    those listed, a key may be any other argument of ``lightning.Trainer`` (passed through,
    :func:`oca_bench.runtime.trainer_kwargs`)."""

    checks: ClassVar[tuple] = (_trainer_devices, _trainer_arguments, _batch_limits)
    accelerator: str = spec(choices=ACCELERATORS)
    devices: int | list[int] = spec(ge=1, special=(-1, "auto"), item=Spec(ge=0), min_items=1)
    strategy: str = spec()
    precision: str | int = spec()
    num_workers: int = spec(ge=0)
    num_threads: int | None = spec(ge=1)
    log_every_n_steps: int = spec(ge=1)
    enable_progress_bar: bool | None = spec()
    gradient_clip_val: float | None = spec(gt=0)
    deterministic: bool = spec(special=("warn",))
    # the other Lightning arguments (conf/trainer/cpu.yaml; null = Lightning's default)
    max_epochs: int | None = spec(optional=True, ge=1)
    fast_dev_run: bool | int | None = spec(optional=True, ge=0)
    max_steps: int | None = spec(optional=True, ge=-1)
    min_epochs: int | None = spec(optional=True, ge=0)
    min_steps: int | None = spec(optional=True, ge=0)
    max_time: str | dict[str, Any] | None = spec(optional=True)
    limit_train_batches: int | float | None = spec(optional=True, ge=0)
    overfit_batches: int | float | None = spec(optional=True, ge=0)
    accumulate_grad_batches: int | None = spec(optional=True, ge=1)
    gradient_clip_algorithm: str | None = spec(optional=True, choices=("norm", "value"))
    reload_dataloaders_every_n_epochs: int | None = spec(optional=True, ge=0)
    sync_batchnorm: bool | None = spec(optional=True)
    plugins: Any = spec(optional=True)
    limit_test_batches: int | float | None = spec(optional=True, ge=0)
    num_nodes: int | None = spec(optional=True, ge=1)
    benchmark: bool | None = spec(optional=True)
    inference_mode: bool | None = spec(optional=True)
    use_distributed_sampler: bool | None = spec(optional=True)
    profiler: str | None = spec(optional=True, choices=("simple", "advanced", "pytorch", "xla"))
    detect_anomaly: bool | None = spec(optional=True)
    enable_autolog_hparams: bool | None = spec(optional=True)
    model_registry: str | None = spec(optional=True)
    limit_val_batches: int | float | None = spec(optional=True, ge=0)
    val_check_interval: int | float | None = spec(optional=True, ge=0)
    check_val_every_n_epoch: int | None = spec(optional=True, ge=1)
    limit_predict_batches: int | float | None = spec(optional=True, ge=0)


@dataclass(kw_only=True)
class TrainSchema:
    """``scale.train``: stage lengths and training-pair caps (the scale's sizes), the optimiser
    and the baselines trained from Matr's pretraining (the recipe's, conf/recipe/)."""

    patterns: ClassVar[tuple] = (
        ("epochs_*", int, Spec(ge=0)),
        ("max_*_pairs", int | None, Spec(ge=1)),
    )
    epochs_pretrain: int = spec(ge=1)
    epochs_continue: int = spec(ge=0)
    epochs_finetune: int = spec(ge=0)
    max_train_pairs: int | None = spec(ge=1)
    max_continue_pairs: int | None = spec(ge=1)
    max_second_stage_pairs: int | None = spec(ge=1)
    lr: float = spec(gt=0)
    lr_decay: float = spec(gt=0, le=1)
    weight_decay: float = spec(ge=0)
    start_from_matr: list[str] = spec(
        choices=lambda root: [b for b in available("baseline") if b != "matr"]
    )


@dataclass(kw_only=True)
class EvalSchema:
    """``scale.eval``: test-time settings (evaluation keys, never stage keys)."""

    closed: ClassVar[bool] = True
    pnp_iterations: int = spec(ge=1)
    pnp_reprojection_px: float = spec(gt=0)
    coarse_topk: int = spec(ge=1)
    coarse_threshold: float = spec(ge=0, le=1)
    num_correspondences: int = spec(ge=1)
    fine_topk: int = spec(ge=1)
    fine_threshold: float = spec(ge=0, le=1)
    max_test_pairs: int | None = spec(ge=1)
    pnp_method: str = spec(choices=lambda root: _pnp_methods())
    pnp_refine: bool = spec()


def _pnp_methods() -> list[str]:
    from oca_bench.geometry import PNP_METHODS

    return list(PNP_METHODS)


@dataclass(kw_only=True)
class PairSettingsSchema:
    """The settings of :func:`oca_bench.data.dataset.build_pair_datasets` a data config's
    ``pairs`` may override (each optional here; their names are
    :data:`oca_bench.data.dataset.PAIR_SETTINGS`, an unknown one is reported by
    :func:`~oca_bench.data.dataset.check_data_settings`): sizes, radii, depths, fractions and
    thresholds, each in the range the data layer works with."""

    image_hw: list[int] | None = spec(
        optional=True, ge=1, min_items=2, max_items=2, hint="[height, width] in pixels"
    )
    max_points: int | None = spec(optional=True, ge=1, hint="null: every point")
    fragment_frames: int = spec(optional=True, ge=1)
    fragment_stride: int | None = spec(optional=True, ge=1, hint="null: fragment_frames")
    fragment_voxel_m: float = spec(optional=True, gt=0)
    image_stride: int = spec(optional=True, ge=1)
    max_image_offset: int = spec(optional=True, ge=0)
    # null: no filter (2D3D-MATR's pairs only, see _matr_dataset); auto: its own filter
    overlap_threshold: float | None = spec(
        optional=True, ge=0, le=1, special=("auto",), hint="'auto' and null: matr_pkl only"
    )
    overlap_radius_m: float = spec(optional=True, gt=0)
    max_pairs_per_fragment: int = spec(optional=True, ge=1)
    min_fragment_points: int = spec(optional=True, ge=1)
    max_depth_m: float = spec(optional=True, gt=0, hint="depth beyond it is invalid")
    corr_radius_3d_m: float = spec(optional=True, gt=0)
    corr_radius_2d_px: float = spec(optional=True, gt=0)
    augment_train: bool = spec(optional=True)
    val_fraction: float = spec(optional=True, ge=0, lt=1)
    finetune_ratio: int = spec(optional=True, ge=1)
    # their range and sum: _pair_settings (check_temporal_fractions)
    temporal_train_fraction: float = spec(optional=True)
    temporal_test_fraction: float = spec(optional=True)


@dataclass(kw_only=True)
class DataLayerSchema(PairSettingsSchema):
    """``scale.data`` (conf/scale/*.yaml): the pair settings of every data source (a source's
    ``pairs`` overrides them), the synthetic generator's sizes and the collate's point
    pyramid (:data:`oca_bench.data.dataset.DATA_LAYER_KEYS`); unknown keys:
    :func:`~oca_bench.data.dataset.check_data_settings`."""

    image_hw: list[int] = spec(ge=1, min_items=2, max_items=2, hint="[height, width] in pixels")
    overlap_threshold: float = spec(optional=True, ge=0, le=1)
    synthetic_scenes: int = spec(optional=True, ge=1)
    synthetic_sequences: int = spec(optional=True, ge=1)
    synthetic_frames: int = spec(optional=True, ge=1)
    num_stages: int = spec(ge=1)
    base_voxel_m: float = spec(gt=0)
    radius_factor: float = spec(gt=0)


@dataclass(kw_only=True)
class ScaleSchema:
    """``scale`` (conf/scale/*.yaml: the sizes, and conf/recipe/*.yaml: how it learns and
    matches, in the same keys); ``model`` belongs to its own layer."""

    name: str = spec()
    data: DataLayerSchema = spec()
    train: TrainSchema = spec()
    eval: EvalSchema = spec()


def _synthetic_source(node: DictConfig, path: str, root: DictConfig) -> None:
    """A synthetic source (``synthetic: true``) also names what to generate."""
    if node.get("synthetic") is True:
        _check_node(node, SyntheticSchema, path, root)


def _matr_dataset(node: DictConfig, path: str, root: DictConfig) -> None:
    """2D3D-MATR's preprocessed pairs (``format: matr_pkl``) are one of the datasets it ships,
    and only they take ``pairs.overlap_threshold: auto`` (its own filter for that dataset) or
    null (no filter: the raw formats build pairs by overlap)."""
    from oca_bench.data.matr_pkl import AUTO, MATR_DATASETS

    fmt, dataset = node.get("format"), node.get("dataset")
    if fmt == "matr_pkl" and dataset not in MATR_DATASETS:
        raise UsageError(
            f"{_join(path, 'dataset')}={_show(dataset)}: expected one of "
            f"{', '.join(MATR_DATASETS)} (the datasets 2D3D-MATR ships as {path}.format=matr_pkl)"
        )
    pairs = node.get("pairs")
    auto = isinstance(pairs, DictConfig) and pairs.get("overlap_threshold") == AUTO
    if auto and fmt != "matr_pkl":
        raise UsageError(
            f"{_join(path, 'pairs.overlap_threshold')}='auto': only {path}.format=matr_pkl "
            "has a filter of its own; expected a number or null"
        )
    given = isinstance(pairs, DictConfig) and "overlap_threshold" in pairs
    if given and pairs.get("overlap_threshold") is None and fmt != "matr_pkl":
        raise UsageError(
            f"{_join(path, 'pairs.overlap_threshold')}=null: only {path}.format=matr_pkl "
            "reads pairs without an overlap filter; expected a number in [0, 1]"
        )


def _pair_settings(node: DictConfig, path: str, root: DictConfig) -> None:
    """``<path>.pairs`` and ``scale.data`` name known settings, and the temporal split's
    fractions they set are valid (:func:`oca_bench.data.dataset.check_data_settings`)."""
    from oca_bench.data.dataset import check_data_settings

    pairs = node.get("pairs")
    scale = root.get("scale") if isinstance(root, DictConfig) else None
    data = scale.get("data") if isinstance(scale, DictConfig) else None
    if not isinstance(pairs, (DictConfig, type(None))) or not isinstance(
        data, (DictConfig, type(None))
    ):
        return  # the schema reports a pairs / data node of the wrong type
    plain = OmegaConf.to_container(node, resolve=True)
    try:
        check_data_settings(plain, OmegaConf.to_container(data, resolve=True) if data else {}, path)
    except ValueError as e:
        raise UsageError(str(e)) from None


@dataclass(kw_only=True)
class DataSchema:
    """A data source: ``source`` and each of ``targets.*`` (conf/data/*.yaml): which dataset
    (``dataset``, the runs' ``oca_bench.target`` tag) read in which format (``format``)."""

    checks: ClassVar[tuple] = (_synthetic_source, _matr_dataset, _pair_settings)
    format: str = spec(choices=DATA_FORMATS)
    dataset: str = spec(choices=DATASETS, hint="which dataset it is; format: how it is read")
    on_bad_frame: str = spec(choices=ON_BAD_FRAME)
    root: str | None = spec(example="{key}=/data/{format}", on_disk=_existing_folder)
    synthetic: bool = spec()
    split_protocol: str = spec(choices=SPLIT_PROTOCOLS)
    pairs: PairSettingsSchema = spec(hint="pair settings, {} for none")


@dataclass(kw_only=True)
class SyntheticSchema:
    """The generator's settings of a synthetic source (conf/data/synthetic.yaml)."""

    domain: str = spec(choices=lambda root: _synthetic_domains())
    scenes: int = spec(ge=1)
    sequences_per_scene: int = spec(ge=1)
    frames: int = spec(ge=1)
    seed: int = spec(ge=0)


def _synthetic_domains() -> list[str]:
    from oca_bench.data.synthetic import DOMAINS

    return sorted(DOMAINS)


@dataclass(kw_only=True)
class TrackingSchema:
    """``tracking`` (conf/tracking/mlflow.yaml)."""

    uri: str = spec(on_disk=_readable_store)
    artifact_root: str = spec()
    overlay_pairs: int = spec(ge=0)


def _selected_options(node: DictConfig, path: str, root: DictConfig) -> None:
    """``baseline`` / ``variant`` hold one option's node, or null where none is selected (an
    experiment of several baselines): an override such as ``baseline.adapter.tau=0.3`` then
    has no baseline to apply to."""
    exp = node.get("experiment")
    for group in ("baseline", "variant"):
        sel = node.get(group)
        if not isinstance(sel, DictConfig) or "name" in sel:
            continue
        raise UsageError(no_selection_message(group, _first_leaf(sel, group), exp))


def no_selection_message(group: str, key: str, exp: Any) -> str:
    """``baseline.adapter.tau``: no ``baseline`` is selected to apply it to."""
    listed = exp.get(f"{group}s") if isinstance(exp, DictConfig) else None
    names = [str(n) for n in listed or []]
    runs = f" (experiment {exp.get('name')} runs {', '.join(names)})" if names else ""
    return (
        f"{key}: no single {group} is selected{runs}; select the one to change with "
        f"{group}=NAME, e.g. {group}={names[0] if names else 'NAME'} {key}=..."
    )


def _first_leaf(node: Any, path: str) -> str:
    while isinstance(node, DictConfig) and len(node):
        key = next(iter(node))
        node, path = node._get_node(key), _join(path, key)
    return path


def _target_datasets(node: DictConfig, path: str, root: DictConfig) -> None:
    """The experiment's targets read distinct datasets (their runs are tagged, named and put in
    tables by dataset), and a real-data target named after a dataset reads that one (so that
    ``data@targets.rgbd_v2=matr_pkl`` without ``targets.rgbd_v2.dataset=rgbd_v2`` is caught)."""
    exp, targets = node.get("experiment"), node.get("targets") or {}
    seen: dict[str, str] = {}
    for t in exp.get("targets") or []:
        key = "source" if t == "source" else f"targets.{t}"
        data = node.get("source") if t == "source" else targets.get(t)
        dataset = data.get("dataset")
        if t != "source" and t in DATASETS and dataset != t and data.get("synthetic") is not True:
            raise UsageError(
                f"{key}.dataset={_show(dataset)}: the target {t} reads another dataset; set "
                f"{key}.dataset={t} (or name the target after its dataset)"
            )
        if dataset in seen:
            raise UsageError(
                f"experiment.targets={_show(list(exp.targets))}: {seen[dataset]} and {key} both "
                f"read dataset {dataset} (runs are tagged by dataset); test on one of them"
            )
        seen[dataset] = key


@dataclass(kw_only=True)
class PathsSchema:
    """``paths`` (conf/paths/default.yaml): where a run writes."""

    root: str | None = spec(optional=True)  # what outputs defaults under
    outputs: str = spec(problem=_own_folder, hint="mlflow.db, cache/, data/, runs/ go there")
    cache: str = spec(problem=_own_folder)
    data: str = spec(problem=_own_folder)


@dataclass(kw_only=True)
class CacheSchema:
    """``cache`` (conf/config.yaml): how the stage and evaluation caches key their entries."""

    code_identity: bool = spec(hint="false: reuse across code changes known to be cosmetic")


@dataclass(kw_only=True)
class ConfigSchema:
    """The composed config (conf/config.yaml); sections not listed are not checked here."""

    checks: ClassVar[tuple] = (_selected_options, _target_datasets, _variant_oca)
    seed: int = spec(ge=0, hint="the run's seed")
    paths: PathsSchema = spec()
    cache: CacheSchema = spec()
    tracking: TrackingSchema = spec()
    recipe: str = spec(
        choices=lambda root: available("recipe"), hint="chosen with recipe=NAME (conf/recipe/)"
    )
    experiment: ExperimentSchema = spec()
    oca: OcaSchema = spec()
    trainer: TrainerSchema = spec()
    scale: ScaleSchema = spec()
    source: DataSchema = spec(hint="the source dataset is chosen with data@source=OPTION")
    targets: dict[str, DataSchema] = spec()


# ---------------------------------------------------------------------------- the walk


def validate(cfg: DictConfig, *, on_disk: bool = False) -> None:
    """Raise :class:`UsageError` unless ``cfg`` fits :class:`ConfigSchema`; with ``on_disk``
    also unless what it names on disk is usable (``spec(on_disk=...)``: the data roots are
    folders, a SQLite store is a database)."""
    if cfg.get("experiment") is None:
        raise UsageError(no_experiment_message())
    token = _on_disk.set(on_disk)
    try:
        _check_node(cfg, ConfigSchema, "", cfg)
    finally:
        _on_disk.reset(token)


def _join(path: str, key: Any) -> str:
    return f"{path}.{key}" if path else str(key)


@functools.cache
def _hints(schema: type) -> dict[str, Any]:
    return typing.get_type_hints(schema)


def _get(node: DictConfig, key: str, path: str) -> Any:
    try:
        return node[key]
    except OmegaConfBaseException as e:  # an interpolation that does not resolve
        raw = OmegaConf.to_container(node, resolve=False).get(key)
        msg = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise UsageError(f"{path}={raw}: cannot be resolved: {msg}") from None


def _check_node(node: Any, schema: type, path: str, root: DictConfig) -> None:
    if not isinstance(node, DictConfig):
        raise UsageError(f"{path}={_show(node)}: expected a mapping (a config section)")
    fields = {f.name: f for f in dataclasses.fields(schema)}
    for name, f in fields.items():
        key = _join(path, name)
        sp: Spec = f.metadata["spec"]
        ann = _hints(schema)[name]
        if name not in node.keys():  # (``in node`` is false for a ``???`` value)
            if f.default is dataclasses.MISSING:
                raise UsageError(f"{key} is missing: expected {_describe(ann, sp, root)}")
            continue
        if OmegaConf.is_missing(node, name):
            hint = ""
            if sp.example:
                raw = OmegaConf.to_container(node, resolve=False)
                siblings = {k: v for k, v in raw.items() if isinstance(v, str) and v != "???"}
                hint = ", e.g. " + sp.example.format_map(_Defaulting(siblings, key=key))
            raise UsageError(
                f"{key}=??? is mandatory and not set: expected {_describe(ann, sp, root)}{hint}"
            )
        _check_value(_get(node, name, key), ann, sp, key, root)
    for name in node:
        if name in fields:
            continue
        key = _join(path, name)
        if getattr(schema, "closed", False):
            valid = ", ".join(fields)
            raise UsageError(
                f"{key}: unknown key (set to {_show(_get(node, name, key))}); "
                f"valid keys of {path or 'the config'}: {valid}"
            )
        for pattern, ann, sp in getattr(schema, "patterns", ()):
            if fnmatch.fnmatchcase(str(name), pattern):
                _check_value(_get(node, name, key), ann, sp, key, root)
                break
    for check in getattr(schema, "checks", ()):
        check(node, path, root)


def _union(ann: Any) -> tuple[list[Any], bool]:
    """(the member types, whether null is allowed)."""
    if typing.get_origin(ann) in (Union, types.UnionType):
        args = list(typing.get_args(ann))
        return [a for a in args if a is not type(None)], type(None) in args
    return [ann], False


def _fits(value: Any, t: Any) -> bool:
    """Whether ``value`` has type ``t`` (the shape only; ranges come after)."""
    if dataclasses.is_dataclass(t) or typing.get_origin(t) is dict:
        return isinstance(value, DictConfig)
    if typing.get_origin(t) is list:
        return isinstance(value, ListConfig | list)
    if t is bool:
        return isinstance(value, bool)
    if t is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if t is float:
        ok = isinstance(value, int | float) and not isinstance(value, bool)
        return ok and math.isfinite(value)
    if t is str:
        return isinstance(value, str)
    return isinstance(value, t)


def _check_value(value: Any, ann: Any, sp: Spec, key: str, root: DictConfig) -> None:
    if ann is Any:
        return
    members, nullable = _union(ann)
    if value is None:
        if nullable:
            return
        raise UsageError(f"{key}=null: expected {_describe(ann, sp, root)}")
    if any(_same(value, s) for s in sp.special):
        return
    t = next((m for m in members if _fits(value, m)), None)
    if t is None:
        raise UsageError(f"{key}={_show(value)}: expected {_describe(ann, sp, root)}")
    if dataclasses.is_dataclass(t):
        _check_node(value, t, key, root)
    elif typing.get_origin(t) is dict:
        (vt,) = typing.get_args(t)[1:]
        for k in value:
            _check_value(_get(value, k, _join(key, k)), vt, sp, _join(key, k), root)
    elif typing.get_origin(t) is list:
        if len(value) < sp.min_items or len(value) > (sp.max_items or len(value)):
            raise UsageError(f"{key}={_show(value)}: expected {_describe(ann, sp, root)}")
        (it,) = typing.get_args(t)
        item_spec = sp.item or sp
        for i in range(len(value)):
            try:
                v = value[i]
            except OmegaConfBaseException as e:
                raise UsageError(f"{key}[{i}]: cannot be resolved: {e}") from None
            _check_value(v, it, item_spec, f"{key}[{i}]", root)
    elif not _in_range(value, sp) or not _in_choices(value, sp, root):
        raise UsageError(f"{key}={_show(value)}: expected {_describe(ann, sp, root)}")
    else:
        _check_problems(value, sp, key)


def _check_problems(value: Any, sp: Spec, key: str) -> None:
    """``spec(problem=...)`` and, under ``validate(on_disk=True)``, ``spec(on_disk=...)``."""
    for check in (sp.problem, sp.on_disk if _on_disk.get() else None):
        text = check(value) if check is not None else None
        if text:
            hint = f" ({sp.hint})" if sp.hint else ""
            raise UsageError(f"{key}={_show(value)}: {text}{hint}")


def _same(a: Any, b: Any) -> bool:
    return type(a) is type(b) and a == b


def _in_range(v: Any, sp: Spec) -> bool:
    if not isinstance(v, int | float):
        return True
    return not (
        (sp.ge is not None and v < sp.ge)
        or (sp.gt is not None and v <= sp.gt)
        or (sp.le is not None and v > sp.le)
        or (sp.lt is not None and v >= sp.lt)
    )


def _choices(sp: Spec, root: DictConfig) -> list[Any] | None:
    if sp.choices is None:
        return None
    return list(sp.choices(root) if callable(sp.choices) else sp.choices)


def _in_choices(v: Any, sp: Spec, root: DictConfig) -> bool:
    choices = _choices(sp, root)
    return choices is None or v in choices


# ---------------------------------------------------------------------------- messages


class _Defaulting(dict):
    def __missing__(self, key: str) -> str:
        return "..."


def _show(v: Any) -> str:
    """A value as it would be written on the command line."""
    if OmegaConf.is_config(v):
        v = OmegaConf.to_container(v, resolve=False)
    if v is None:
        return "null"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return repr(v)
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_show(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k}: {_show(x)}" for k, x in v.items()) + "}"
    return str(v)


def _num(x: float) -> str:
    return str(int(x)) if float(x).is_integer() else repr(x)


def _range_text(sp: Spec) -> str:
    lo = ("[", sp.ge) if sp.ge is not None else ("(", sp.gt) if sp.gt is not None else None
    hi = ("]", sp.le) if sp.le is not None else (")", sp.lt) if sp.lt is not None else None
    if lo and hi:
        return f" in {lo[0]}{_num(lo[1])}, {_num(hi[1])}{hi[0]}"
    if lo:
        return f" {'>=' if lo[0] == '[' else '>'} {_num(lo[1])}"
    if hi:
        return f" {'<=' if hi[0] == ']' else '<'} {_num(hi[1])}"
    return ""


def _describe_one(t: Any, sp: Spec, root: DictConfig) -> str:
    if typing.get_origin(t) is list:
        (it,) = typing.get_args(t)
        n = f" of at least {sp.min_items} item{'s' * (sp.min_items > 1)}" if sp.min_items else ""
        if sp.max_items is not None and sp.max_items == sp.min_items:
            n = f" of {sp.min_items} items"
        return f"a list{n}, each {_describe_one(it, sp.item or sp, root)}"
    if dataclasses.is_dataclass(t) or typing.get_origin(t) is dict:
        return "a mapping"
    choices = _choices(sp, root)
    if choices is not None:
        return "one of " + ", ".join(str(c) for c in choices) if choices else "(no valid choice)"
    if t is bool:
        return "true or false"
    name = {int: "an int", float: "a number", str: "a string"}.get(t, getattr(t, "__name__", t))
    return f"{name}{_range_text(sp)}"


def _describe(ann: Any, sp: Spec, root: DictConfig) -> str:
    members, nullable = _union(ann)
    lists = [m for m in members if typing.get_origin(m) is list]
    parts = [_describe_one(m, sp, root) for m in members if m not in lists]
    parts += [_show(s) for s in sp.special] + [_describe_one(m, sp, root) for m in lists]
    if nullable:
        parts.append("null")
    text = " or ".join(parts)
    return f"{text} ({sp.hint})" if sp.hint else text


__all__ = [
    "ConfigSchema",
    "Spec",
    "UsageError",
    "available",
    "no_selection_message",
    "spec",
    "validate",
]
