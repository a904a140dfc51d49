"""Validate the composed config before any work (data generation, training, MLflow runs).

The pydantic models below are the one place where the types, ranges and choices of the
settings the experiment reads live, one model per config section. ``validate(cfg)`` validates
the composed ``DictConfig`` against :class:`ConfigModel` and turns the first problem into one
:class:`UsageError` line that names the key, the bad value and what is valid
(``oca.gamma=0: expected a number > 0``; :func:`usage_message`, the one translation of a
pydantic ``ValidationError``); ``python -m oca_bench`` prints it as ``error: <message>`` and
exits with status 2.

Conventions of the models:

- a field without a default is required; a default of ``None`` lets the key be absent (only
  where leaving it out has a meaning the code documents, e.g. ``experiment.tables``): the
  values the experiment reads are all in the config, none comes from a default in code;
- validation is strict: nothing is coerced, a string is never a number, ``bool`` is not an
  int, ints are fine for floats and nan / inf are not; ranges are ``Field(ge=...)`` and
  friends inside ``Annotated``; ``Literal`` choices are built from their owner's tuple
  (``oca_bench.oca.settings.FORMS``, ``oca_bench.data.names``), the config-group options are
  read at validation time (:func:`one_of`, ``oca_bench.config.options.available``);
- a :class:`Closed` section forbids unknown keys; an :class:`Open` one takes them, typed by
  name where it lists ``patterns`` (``epochs_*``); cross-field rules are model validators
  that raise :class:`Problem` (a key relative to the section, its value and what is wrong);
- ``Field(description=...)`` is the hint appended to a bad value's message,
  ``Field(examples=[...])`` what a mandatory ``???`` could be set to; :func:`problem` checks
  what else is wrong with a value of the right type and range (``paths.outputs=''``),
  :func:`on_disk` what the value names on disk (``source.root``: a folder that is not there,
  ``tracking.uri``: a store that is not a database), run only by ``validate(cfg,
  on_disk=True)`` (the command line's preflight and each job: the machine that runs it), so
  that a config can be checked on a machine without the data.

Command-line values arrive as whatever Hydra's grammar makes of them (``oca.tau=abc`` is the
string ``'abc'``, ``oca.gamma=2`` the int 2): nothing is coerced, a string is never a number.
"""

import fnmatch
import functools
import os
import types
import typing
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Annotated, Any, ClassVar, Literal, Union

from annotated_types import Ge, Gt, Le, Lt, MaxLen, MinLen
from omegaconf import DictConfig, ListConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException
from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    TypeAdapter,
    ValidationError,
    ValidationInfo,
    model_validator,
)
from pydantic.fields import FieldInfo
from pydantic_core import PydanticCustomError

from oca_bench import CONF_DIR, PAPER_DIR
from oca_bench.config.options import available
from oca_bench.data.errors import ON_BAD_FRAME as READER_ON_BAD_FRAME
from oca_bench.data.names import DATA_FORMATS, DATASETS, SPLIT_PROTOCOLS
from oca_bench.oca.settings import FORMS, PRUNES
from oca_bench.tracking.sqlite import store_problem
from oca_bench.util.errors import UsageError

CONF = CONF_DIR
PAPER_TABLES = PAPER_DIR


# the fixed choices, each defined once at its owner (the group options: at validation time)
OCA_FORMS, OCA_PRUNES = FORMS, PRUNES  # oca_bench.oca.settings: the layer's own lists
PROTOCOLS = ("standard", "fine_tuning", "zero_shot")  # an experiment's and a paper table's
ON_BAD_FRAME = tuple(c for c in READER_ON_BAD_FRAME if c != "error")  # ("error" = "raise")
ACCELERATORS = ("cpu", "gpu", "cuda", "mps", "auto")
GRADIENT_CLIP_ALGORITHMS = ("norm", "value")
PROFILERS = ("simple", "advanced", "pytorch", "xla")
CONFIG_GROUPS = ("baseline", "variant", "recipe")  # the groups whose options the models read
# scale.eval.split: the pairs the cells are evaluated on (oca_bench.data.pairs.SPLITS but train);
# their metrics are named <split>/<M> (test/RR, val/RR)
EVAL_SPLITS = ("test", "val")
# optimized_metric (conf/hparams_search/): what a search returns to its sweeper, a validation
# metric only (a search never reads test pairs)
SEARCH_METRICS = tuple(f"val/{m}" for m in ("IR", "RR", "FMR", "PIR", "RRE", "RTE"))


def choice(options: Sequence[Any]) -> Any:
    """``Literal[*options]``: a fixed choice list as a type."""
    return Literal[tuple(options)]  # type: ignore[valid-type]


def no_experiment_message() -> str:
    names = ", ".join(available("experiment"))
    return (
        "no experiment given: run `python -m oca_bench experiment=NAME` (or +experiment=NAME) "
        f"with NAME one of {names} (e.g. `python -m oca_bench experiment=zero_shot scale=smoke`;"
        " --help lists every option)"
    )


# ---------------------------------------------------------------------------- building blocks


class Problem(ValueError):  # noqa: N818 - a problem of a value, turned into a UsageError
    """A model validator's finding: ``key`` (relative to the section; ``''``: the section
    itself), its ``value`` and ``text`` (what is wrong / expected; ``{path}`` is the section's
    dotted key). :func:`usage_message` makes it ``<path>.<key>=<value>: <text>``."""

    def __init__(self, key: str, value: Any, text: str, *, show_value: bool = True):
        super().__init__(text)
        self.key, self.value, self.text, self.show_value = key, value, text, show_value


class Nested(ValueError):  # noqa: N818
    """A section validated against a further model inside a validator (a synthetic source)."""

    def __init__(self, error: ValidationError, model: type[BaseModel], data: Any, path: str):
        super().__init__(str(error))
        self.error, self.model, self.data, self.path = error, model, data, path


def one_of(options: Callable[[dict], Sequence[Any]]) -> AfterValidator:
    """A choice list computed at validation time from the validation context (``root``: the
    plain config): the options of a config group, a target's data configs."""

    def check(value: Any, info: ValidationInfo) -> Any:
        if value not in options(_context(info)):
            raise PydanticCustomError("not_a_choice", "not one of the choices")
        return value

    check.options = options  # type: ignore[attr-defined]
    return AfterValidator(check)


def group(name: str) -> AfterValidator:
    """One of the options of the config group ``name`` (``available(name)``)."""
    return one_of(lambda ctx: available(name))


def problem(find: Callable[[Any], str | None]) -> AfterValidator:
    """``find(value)``: what is wrong with a value of the right type and range, or None."""

    def check(value: Any) -> Any:
        text = find(value)
        if text:
            raise ValueError(text)
        return value

    return AfterValidator(check)


def on_disk(find: Callable[[Any], str | None]) -> AfterValidator:
    """Like :func:`problem`, for what the value names on disk; only under
    ``validate(on_disk=True)``."""

    def check(value: Any, info: ValidationInfo) -> Any:
        text = find(value) if _context(info).get("on_disk") else None
        if text:
            raise ValueError(text)
        return value

    return AfterValidator(check)


def _context(info: ValidationInfo) -> dict:
    return info.context if isinstance(info.context, dict) else {}


def Int(**range_: float) -> Any:  # noqa: N802 - a type
    """An int (never a bool) in a range: ``Int(ge=0)``."""
    return Annotated[int, Field(**range_)]


def Num(**range_: float) -> Any:  # noqa: N802 - a type
    """A finite number (an int is fine) in a range: ``Num(gt=0, le=1)``."""
    return Annotated[float, Field(**range_)]


def Items(item: Any, *, min_items: int = 0, max_items: int | None = None) -> Any:  # noqa: N802
    """A list of ``item``, of ``min_items`` to ``max_items`` items."""
    return Annotated[list[item], Field(min_length=min_items, max_length=max_items)]


class Section(BaseModel):
    """A config section that may hold keys it does not list (typed by ``patterns``)."""

    model_config = ConfigDict(strict=True, extra="allow", allow_inf_nan=False)
    patterns: ClassVar[tuple[tuple[str, Any], ...]] = ()

    @model_validator(mode="after")
    def _patterned_keys(self) -> "Section":
        for name, value in (self.model_extra or {}).items():
            for pattern, ann in self.patterns:
                if fnmatch.fnmatchcase(str(name), pattern):
                    try:
                        _adapter(ann).validate_python(value, strict=True)
                    except ValidationError:
                        expected = describe(FieldInfo.from_annotation(ann), {})
                        raise Problem(str(name), value, f"expected {expected}") from None
                    break
        return self


Open = Section


class Closed(Section):
    """A config section whose unknown keys are errors."""

    model_config = ConfigDict(extra="forbid")


@functools.cache
def _adapter(ann: Any) -> TypeAdapter:
    return TypeAdapter(ann, config=ConfigDict(strict=True, allow_inf_nan=False))


# ---------------------------------------------------------------------------- value problems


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


def _existing_folder(value: str | None) -> str | None:
    """A data root is a folder that exists."""
    if value is None:
        return None
    if not value.strip():
        return "an empty path; expected the dataset's folder"
    path = Path(value)
    if not path.exists():
        return "no such folder (the dataset's root)"
    if not path.is_dir():
        return "not a folder (the dataset's root)"
    return None


def _readable_store(uri: str) -> str | None:
    """``tracking.uri``: a SQLite store's file, when there, is a database."""
    return store_problem(uri[len("sqlite:///") :]) if uri.startswith("sqlite:///") else None


def _cuda_available() -> bool:
    import torch  # only for GPU trainers: a CPU run never pays torch's import here

    return bool(torch.cuda.is_available())


def _synthetic_domains(ctx: dict) -> list[str]:
    from oca_bench.data.synthetic.generator import DOMAINS

    return sorted(DOMAINS)


def _tum_intrinsics(ctx: dict) -> list[str]:
    from oca_bench.data.formats.tum import INTRINSICS

    return list(INTRINSICS)


def _pnp_methods(ctx: dict) -> list[str]:
    from oca_bench.geometry import PNP_METHODS

    return list(PNP_METHODS)


def _paper_tables(ctx: dict) -> list[str]:
    return sorted(p.stem for p in PAPER_TABLES.glob("*.yaml"))


def _targets(ctx: dict) -> list[str]:
    return ["source", *((ctx.get("root") or {}).get("targets") or {})]


def _start_from_matr(ctx: dict) -> list[str]:
    return [b for b in available("baseline") if b != "matr"]


# ---------------------------------------------------------------------------- the models


class OcaModel(Closed):
    """``oca``: the OCA layer (oca_bench.oca.layer.OCA)."""

    T: Int(ge=0)
    tau: Num(ge=0)
    gamma: Num(gt=0)
    omega: Num(ge=0, le=1)
    form: choice(OCA_FORMS)
    # the design switches; absent = the paper's design (oca_bench.run.chain.OCA_SWITCHES)
    prune: choice(OCA_PRUNES) = None
    k: Int(ge=1) = Field(None, description="K of oca.prune=topk")
    normalise: bool = None


class ExperimentModel(Open):
    """``experiment`` (set by conf/experiment/*.yaml): what to run."""

    name: str
    protocol: choice(PROTOCOLS)
    baselines: Items(Annotated[str, group("baseline")], min_items=1)
    variants: Items(Annotated[str, group("variant")], min_items=1)
    targets: Items(Annotated[str, one_of(_targets)], min_items=1) = Field(
        description="a target is 'source' or a data config added as +data@targets.NAME=OPTION"
    )
    tables: Items(Annotated[str, one_of(_paper_tables)]) = None
    sweep_params: list[str] = None
    seeds: Items(Int(ge=0), min_items=1) | None = None
    # the cells to run where not every baseline x variant ("matr/simple_ddpm", "diff_reg/base")
    cells: Items(str, min_items=1) | None = None
    # the test pairs each target must give before anything trains (Experiment.check_pairs)
    min_test_pairs: Int(ge=1) = 1

    @model_validator(mode="after")
    def _cells(self) -> "ExperimentModel":
        """``experiment.cells``: ``baseline/variant`` pairs of the experiment's own lists."""
        for i, c in enumerate(self.cells or []):
            b, _, v = str(c).partition("/")
            if b not in self.baselines or v not in self.variants:
                raise Problem(
                    f"cells[{i}]",
                    c,
                    "expected 'BASELINE/VARIANT' with BASELINE one of {path}.baselines and "
                    "VARIANT one of {path}.variants",
                )
        return self


BATCH_LIMITS = (
    "limit_train_batches",
    "limit_val_batches",
    "limit_test_batches",
    "limit_predict_batches",
    "overfit_batches",
)
Batches = Int(ge=0) | Num(ge=0) | None  # Lightning's: an int is batches, a float a fraction


class TrainerModel(Open):
    """``trainer`` (conf/trainer/*.yaml): Lightning Trainer and DataLoader settings. Besides
    those listed, a key may be any other argument of ``lightning.Trainer`` (passed through,
    :func:`oca_bench.config.trainer.trainer_kwargs`)."""

    accelerator: choice(ACCELERATORS)
    devices: Int(ge=1) | Literal[-1, "auto"] | Items(Int(ge=0), min_items=1)
    strategy: str
    precision: str | int
    num_workers: Int(ge=0)
    num_threads: Int(ge=1) | None
    processes: Int(ge=1) = 1
    log_every_n_steps: Int(ge=1)
    enable_progress_bar: bool | None
    gradient_clip_val: Num(gt=0) | None
    deterministic: bool | Literal["warn"]
    # the other Lightning arguments (conf/trainer/cpu.yaml; null = Lightning's default)
    max_epochs: Int(ge=1) | None = None
    fast_dev_run: bool | Int(ge=0) | None = None
    max_steps: Int(ge=-1) | None = None
    min_epochs: Int(ge=0) | None = None
    min_steps: Int(ge=0) | None = None
    max_time: str | dict[str, Any] | None = None
    limit_train_batches: Batches = None
    overfit_batches: Batches = None
    accumulate_grad_batches: Int(ge=1) | None = None
    gradient_clip_algorithm: choice(GRADIENT_CLIP_ALGORITHMS) | None = None
    reload_dataloaders_every_n_epochs: Int(ge=0) | None = None
    sync_batchnorm: bool | None = None
    plugins: Any = None
    limit_test_batches: Batches = None
    num_nodes: Int(ge=1) | None = None
    benchmark: bool | None = None
    inference_mode: bool | None = None
    use_distributed_sampler: bool | None = None
    profiler: choice(PROFILERS) | None = None
    detect_anomaly: bool | None = None
    enable_autolog_hparams: bool | None = None
    model_registry: str | None = None
    limit_val_batches: Batches = None
    val_check_interval: Int(ge=0) | Num(ge=0) | None = None
    check_val_every_n_epoch: Int(ge=1) | None = None
    limit_predict_batches: Batches = None

    @model_validator(mode="after")
    def _devices(self) -> "TrainerModel":
        acc, devices = self.accelerator, self.devices
        many = devices == -1 or isinstance(devices, list)  # all GPUs / GPU ids
        if acc in ("gpu", "cuda") or (acc == "auto" and many):
            if not _cuda_available():
                raise Problem(
                    "accelerator",
                    acc,
                    "no GPU is visible (torch.cuda.is_available() is false); use trainer=cpu",
                )
        elif acc == "cpu" and many:
            raise Problem(
                "devices",
                devices,
                "with {path}.accelerator='cpu' devices is a number of processes >= 1 (or use "
                "trainer=gpu / trainer=ddp on a GPU machine)",
            )
        return self

    @model_validator(mode="after")
    def _lightning_arguments(self) -> "TrainerModel":
        """A key the model does not list (``+trainer.X=...``, a user's trainer config) must be
        an argument of ``lightning.Trainer`` that oca_bench does not set itself."""
        if not self.model_extra:
            return self
        from oca_bench.config.trainer import (
            SET_BY_OCA_BENCH,
            lightning_trainer_args,
            trainer_arg_problem,
        )

        for name, value in self.model_extra.items():
            if name not in lightning_trainer_args() or name in SET_BY_OCA_BENCH:
                raise Problem(name, value, trainer_arg_problem(name), show_value=False)
        return self

    @model_validator(mode="after")
    def _batch_limits(self) -> "TrainerModel":
        """Lightning's batch limits: an int is a number of batches, a float a fraction <= 1."""
        for name in BATCH_LIMITS:
            v = getattr(self, name, None)
            if isinstance(v, float) and v > 1:
                raise Problem(
                    name,
                    v,
                    f"a float is a fraction of the batches, in [0, 1]; a number of batches is "
                    f"an int ({{path}}.{name}={int(v)})",
                )
        return self


class TrainModel(Open):
    """``scale.train``: stage lengths and training-pair caps (the scale's sizes), the optimiser
    and the baselines trained from Matr's pretraining (the recipe's, conf/recipe/)."""

    patterns: ClassVar[tuple] = (("epochs_*", Int(ge=0)), ("max_*_pairs", Int(ge=1) | None))
    epochs_pretrain: Int(ge=1)
    epochs_continue: Int(ge=0)
    epochs_finetune: Int(ge=0)
    max_train_pairs: Int(ge=1) | None
    max_continue_pairs: Int(ge=1) | None
    max_second_stage_pairs: Int(ge=1) | None
    seeds: Items(Int(ge=0), min_items=1) | None = None
    lr: Num(gt=0)
    lr_decay: Num(gt=0, le=1)
    weight_decay: Num(ge=0)
    start_from_matr: list[Annotated[str, one_of(_start_from_matr)]]


class EvalModel(Closed):
    """``scale.eval``: test-time settings (evaluation keys, never stage keys)."""

    pnp_iterations: Int(ge=1)
    pnp_reprojection_px: Num(gt=0)
    coarse_topk: Int(ge=1)
    coarse_threshold: Num(ge=0, le=1)
    num_correspondences: Int(ge=1)
    fine_topk: Int(ge=1)
    fine_threshold: Num(ge=0, le=1)
    max_test_pairs: Int(ge=1) | None
    pnp_method: Annotated[str, one_of(_pnp_methods)]
    pnp_refine: bool
    # the split evaluated; absent = test (conf/hparams_search/ sets val: tuning never reads test)
    split: choice(EVAL_SPLITS) = Field(None, description="absent: test")


ImageHW = Items(Int(ge=1), min_items=2, max_items=2)


class PairSettingsModel(Open):
    """The settings of :func:`oca_bench.data.build.build_pair_datasets` a data config's
    ``pairs`` may override (each optional here; their names are
    :data:`oca_bench.data.build.PAIR_SETTINGS`, an unknown one is reported by
    :func:`~oca_bench.data.build.check_data_settings`): sizes, radii, depths, fractions and
    thresholds, each in the range the data layer works with."""

    image_hw: ImageHW | None = Field(None, description="[height, width] in pixels")
    max_points: Int(ge=1) | None = Field(None, description="null: every point")
    fragment_frames: Int(ge=1) = None
    fragment_stride: Int(ge=1) | None = Field(None, description="null: fragment_frames")
    fragment_voxel_m: Num(gt=0) = None
    image_stride: Int(ge=1) = None
    max_image_offset: Int(ge=0) = None
    # null: no filter (2D3D-MATR's pairs only, see DataModel._matr_dataset); auto: its own
    overlap_threshold: Num(ge=0, le=1) | Literal["auto"] | None = Field(
        None, description="'auto' and null: matr_pkl only"
    )
    overlap_radius_m: Num(gt=0) = None
    max_pairs_per_fragment: Int(ge=1) = None
    min_fragment_points: Int(ge=1) = None
    max_depth_m: Num(gt=0) = Field(None, description="depth beyond it is invalid")
    corr_radius_3d_m: Num(gt=0) = None
    corr_radius_2d_px: Num(gt=0) = None
    augment_train: bool = None
    val_fraction: Num(ge=0, lt=1) = None
    finetune_ratio: Int(ge=1) = None
    # their range and sum: ConfigModel._pair_settings (check_temporal_fractions)
    temporal_train_fraction: float = None
    temporal_test_fraction: float = None


class DataLayerModel(PairSettingsModel):
    """``scale.data`` (conf/scale/*.yaml): the pair settings of every data source (a source's
    ``pairs`` overrides them), the synthetic generator's sizes and the collate's point
    pyramid (:data:`oca_bench.data.build.DATA_LAYER_KEYS`); unknown keys:
    :func:`~oca_bench.data.build.check_data_settings`."""

    image_hw: ImageHW = Field(description="[height, width] in pixels")
    overlap_threshold: Num(ge=0, le=1) = None
    synthetic_scenes: Int(ge=1) = None
    synthetic_sequences: Int(ge=1) = None
    synthetic_frames: Int(ge=1) = None
    num_stages: Int(ge=1)
    base_voxel_m: Num(gt=0)
    radius_factor: Num(gt=0)
    neighbor_limits: Items(Int(ge=1), min_items=1) | None = Field(
        None, description="one per stage; null: calibrated on the training data"
    )

    @model_validator(mode="after")
    def _limits_per_stage(self):
        n = self.neighbor_limits
        if n is not None and len(n) != self.num_stages:
            raise ValueError(
                f"neighbor_limits has {len(n)} entries, num_stages is {self.num_stages}: "
                "give one per stage"
            )
        return self


class ScaleModel(Open):
    """``scale`` (conf/scale/*.yaml: the sizes, and conf/recipe/*.yaml: how it learns and
    matches, in the same keys); ``model`` belongs to its own layer."""

    name: str
    data: DataLayerModel
    train: TrainModel
    eval: EvalModel


class SyntheticModel(Open):
    """The generator's settings of a synthetic source (conf/data/synthetic.yaml)."""

    domain: Annotated[str, one_of(_synthetic_domains)]
    scenes: Int(ge=1)
    sequences_per_scene: Int(ge=1)
    frames: Int(ge=1)
    seed: Int(ge=0)


class DataModel(Open):
    """A data source: ``source`` and each of ``targets.*`` (conf/data/*.yaml): which dataset
    (``dataset``, the runs' ``oca_bench.target`` tag) read in which format (``format``)."""

    format: choice(DATA_FORMATS)
    dataset: choice(DATASETS) = Field(description="which dataset it is; format: how it is read")
    on_bad_frame: choice(ON_BAD_FRAME)
    root: Annotated[str, on_disk(_existing_folder)] | None = Field(
        examples=["{key}=/data/{format}"]
    )
    synthetic: bool
    split_protocol: choice(SPLIT_PROTOCOLS)
    pairs: PairSettingsModel = Field(description="pair settings, {} for none")
    # the TUM reader's K (oca_bench.data.formats.tum.tum_intrinsics); format tum only; absent:
    # by_camera, the reader's default
    intrinsics: Annotated[str, one_of(_tum_intrinsics)] = Field(
        None, description="the K of TUM sequences; format tum only"
    )

    @model_validator(mode="after")
    def _tum_only(self) -> "DataModel":
        """``intrinsics`` is an option of the TUM reader: on another format it would be
        silently ignored."""
        if self.intrinsics is not None and self.format != "tum":
            raise Problem(
                "intrinsics",
                self.intrinsics,
                "only {path}.format=tum reads it (the K of TUM sequences); remove it",
            )
        return self

    @model_validator(mode="after")
    def _matr_dataset(self) -> "DataModel":
        """2D3D-MATR's preprocessed pairs (``format: matr_pkl``) are one of the datasets it
        ships, and only they take ``pairs.overlap_threshold: auto`` (its own filter for that
        dataset) or null (no filter: the raw formats build pairs by overlap)."""
        from oca_bench.data.formats.matr_pkl import AUTO, MATR_DATASETS

        if self.format == "matr_pkl" and self.dataset not in MATR_DATASETS:
            raise Problem(
                "dataset",
                self.dataset,
                f"expected one of {', '.join(MATR_DATASETS)} (the datasets 2D3D-MATR ships as "
                "{path}.format=matr_pkl)",
            )
        pairs = self.pairs.model_dump(exclude_unset=True)
        if pairs.get("overlap_threshold") == AUTO and self.format != "matr_pkl":
            raise Problem(
                "pairs.overlap_threshold",
                AUTO,
                "only {path}.format=matr_pkl has a filter of its own; expected a number or null",
            )
        if "overlap_threshold" in pairs and pairs["overlap_threshold"] is None:
            if self.format != "matr_pkl":
                raise Problem(
                    "pairs.overlap_threshold",
                    None,
                    "only {path}.format=matr_pkl reads pairs without an overlap filter; "
                    "expected a number in [0, 1]",
                )
        return self


class TrackingModel(Open):
    """``tracking`` (conf/tracking/mlflow.yaml)."""

    uri: Annotated[str, on_disk(_readable_store)]
    artifact_root: str
    overlay_pairs: Int(ge=0)
    progress_every_n_steps: Int(ge=1) | None = None  # progress lines where the bars are off
    progress_every_s: Num(gt=0) | None = None
    # the printed tables' extras (oca_bench.report.render.TABLE_METRICS, kept equal by a test)
    table_metrics: Items(choice(("IR", "RR", "FMR", "PIR", "RRE", "RTE", "time_s"))) = []
    table_p_values: bool = False
    table_plots: bool = True


OwnFolder = Annotated[str, problem(_own_folder)]


class PathsModel(Open):
    """``paths`` (conf/paths/default.yaml): where a run writes."""

    root: str | None = None  # what outputs defaults under
    outputs: OwnFolder = Field(description="mlflow.db, cache/, data/, runs/ go there")
    cache: OwnFolder
    data: OwnFolder


class CacheModel(Open):
    """``cache`` (conf/config.yaml): how the stage and evaluation caches key their entries."""

    code_identity: bool = Field(description="false: reuse across code changes known to be cosmetic")


class LoggerModel(Open):
    """One entry of ``logger`` (conf/logger/*.yaml: ``logger=csv | tensorboard | many_loggers``):
    a Lightning logger every train run gets beside its MLflow logger; the other keys are the
    class's arguments (``save_dir``, ``prefix``, ...)."""

    target: str = Field(
        alias="_target_",
        description="a Lightning logger class, e.g. lightning.pytorch.loggers.CSVLogger",
    )
    save_dir: OwnFolder = Field(None, description="where the logger writes")


def logger_problem(name: str, target: str) -> str | None:
    """What is wrong with ``logger.<name>._target_ = target``: not importable, not a Lightning
    logger, MLflow's own (always on), TensorBoard's without the ``tensorboard`` package; None
    when usable."""
    import importlib
    import importlib.util

    module, _, attr = target.rpartition(".")
    try:
        cls = getattr(importlib.import_module(module), attr) if module else None
    except (ImportError, AttributeError) as e:
        return f"logger.{name}._target_={target!r}: cannot be imported ({e})"
    from lightning.pytorch.loggers import Logger, MLFlowLogger, TensorBoardLogger

    if not (isinstance(cls, type) and issubclass(cls, Logger)):
        return (
            f"logger.{name}._target_={target!r}: not a Lightning logger class (a subclass of "
            "lightning.pytorch.loggers.Logger)"
        )
    if issubclass(cls, MLFlowLogger):
        return f"logger.{name}: every train run logs to its MLflow run already; leave it out"
    tb = any(importlib.util.find_spec(m) is not None for m in ("tensorboard", "tensorboardX"))
    if issubclass(cls, TensorBoardLogger) and not tb:
        return (
            f"logger=tensorboard (logger.{name}): the tensorboard package is not installed; "
            "pip install -e '.[tensorboard]' (or pip install tensorboard)"
        )
    return None


class RunModel(Open):
    """What every command's config holds (conf/config.yaml, conf/evaluate.yaml); the data
    sections it reads are :meth:`data_nodes`'s."""

    seed: Int(ge=0) = Field(description="the run's seed")
    tags: Items(str) = Field(default=[], description="labels of the command's runs")
    paths: PathsModel
    cache: CacheModel
    tracking: TrackingModel
    recipe: Annotated[str, group("recipe")] = Field(
        description="chosen with recipe=NAME (conf/recipe/)"
    )
    oca: OcaModel
    trainer: TrainerModel
    scale: ScaleModel

    @classmethod
    def data_nodes(cls, root: dict) -> list[tuple[str, Any]]:
        """``(key, node)`` of each data section of the plain config ``root``."""
        return []

    @model_validator(mode="after")
    def _synthetic_sources(self, info: ValidationInfo) -> "RunModel":
        """A synthetic source (``synthetic: true``) also names what to generate (checked once
        the rest is valid: its domains come with the generator's import)."""
        root = _context(info).get("root") or {}
        for name, source in self.data_nodes(root):
            if source.get("synthetic") is True:
                try:
                    SyntheticModel.model_validate(source, strict=True, context=info.context)
                except ValidationError as e:
                    raise Nested(e, SyntheticModel, source, name) from None
        return self

    @model_validator(mode="after")
    def _pair_settings(self, info: ValidationInfo) -> "RunModel":
        """Each data source's ``pairs`` and ``scale.data`` name known settings, and the
        temporal split's fractions they set are valid
        (:func:`oca_bench.data.build.check_data_settings`)."""
        from oca_bench.data.build import check_data_settings

        root = _context(info).get("root") or {}
        data = (root.get("scale") or {}).get("data") or {}
        for name, source in self.data_nodes(root):
            try:
                check_data_settings(source, data, name)
            except ValueError as e:
                raise UsageError(str(e)) from None
        return self


CKPT_FORMATS = ("matr_official",)  # ckpt_format: foreign checkpoints (oca_bench.models.importers)


class EvalConfigModel(RunModel):
    """``python -m oca_bench.evaluate``'s config (conf/evaluate.yaml)."""

    ckpt_path: str = Field(
        description="a stage key, a train run id or a model.pt path",
        examples=["<stage key> | <run id> | outputs/cache/stages/<key>/model.pt"],
    )
    ckpt_format: choice(CKPT_FORMATS) | None = Field(
        description="null: a checkpoint of oca_bench; matr_official: 2D3D-MATR's own"
    )
    variants: Items(Annotated[str, group("variant")], min_items=1) | None = Field(
        description="null: the checkpoint's own (oca where it trained with OCA, else base)"
    )
    trained_on: choice(DATASETS) | None = Field(
        None,
        description="a foreign checkpoint's training dataset (null: unknown); "
        "oca_bench's own record theirs",
    )
    target: DataModel | None = Field(
        None, description="the test data, chosen with data@target=OPTION; none: the checkpoint's"
    )

    @classmethod
    def data_nodes(cls, root: dict) -> list[tuple[str, Any]]:
        target = root.get("target")
        return [("target", target)] if isinstance(target, dict) else []


class ConfigModel(RunModel):
    """The composed config (conf/config.yaml); sections not listed are not checked here."""

    experiment: ExperimentModel
    source: DataModel = Field(description="the source dataset is chosen with data@source=OPTION")
    targets: dict[str, DataModel]
    # conf/logger/: Lightning loggers beside MLflow (none: logger=mlflow, the default)
    logger: dict[str, LoggerModel] | None = Field(
        None, description="name -> {_target_: a Lightning logger class, its arguments}"
    )
    # conf/hparams_search/: the validation metric a search returns to its sweeper
    optimized_metric: choice(SEARCH_METRICS) | None = Field(
        None, description="a search tunes on validation pairs only"
    )

    @model_validator(mode="after")
    def _loggers(self) -> "ConfigModel":
        for name, entry in (self.logger or {}).items():
            text = logger_problem(name, entry.target)
            if text:
                raise UsageError(text)
        return self

    @model_validator(mode="after")
    def _search_on_validation(self) -> "ConfigModel":
        """A search (``optimized_metric`` set, conf/hparams_search/) evaluates on the
        validation pairs: it never reads a test pair."""
        split = self.scale.eval.split or "test"
        if self.optimized_metric is not None and split != "val":
            raise UsageError(
                f"scale.eval.split={split}: a search (optimized_metric={self.optimized_metric}) "
                "tunes on validation pairs only and never reads test pairs; set "
                "scale.eval.split=val (conf/hparams_search/ does)"
            )
        return self

    @classmethod
    def data_nodes(cls, root: dict) -> list[tuple[str, Any]]:
        sources = [("source", root.get("source"))]
        return sources + [(f"targets.{k}", v) for k, v in (root.get("targets") or {}).items()]

    @model_validator(mode="after")
    def _selected_options(self, info: ValidationInfo) -> "ConfigModel":
        """``baseline`` / ``variant`` hold one option's node, or null where none is selected (an
        experiment of several baselines): an override such as ``baseline.adapter.tau=0.3``
        then has no baseline to apply to."""
        cfg = _context(info).get("cfg")
        if not isinstance(cfg, DictConfig):
            return self
        for name in ("baseline", "variant"):
            sel = cfg.get(name)
            if isinstance(sel, DictConfig) and "name" not in sel:
                raise UsageError(
                    no_selection_message(name, _first_leaf(sel, name), cfg.get("experiment"))
                )
        return self

    @model_validator(mode="after")
    def _target_datasets(self) -> "ConfigModel":
        """The experiment's targets read distinct datasets (their runs are tagged, named and put
        in tables by dataset), and a real-data target named after a dataset reads that one (so
        that ``data@targets.rgbd_v2=matr_pkl`` without ``targets.rgbd_v2.dataset=rgbd_v2`` is
        caught)."""
        seen: dict[str, str] = {}
        for t in self.experiment.targets:
            key = "source" if t == "source" else f"targets.{t}"
            data = self.source if t == "source" else self.targets[t]
            if t != "source" and t in DATASETS and data.dataset != t and data.synthetic is not True:
                raise UsageError(
                    f"{key}.dataset={_show(data.dataset)}: the target {t} reads another dataset; "
                    f"set {key}.dataset={t} (or name the target after its dataset)"
                )
            if data.dataset in seen:
                raise UsageError(
                    f"experiment.targets={_show(self.experiment.targets)}: {seen[data.dataset]} "
                    f"and {key} both read dataset {data.dataset} (runs are tagged by dataset); "
                    "test on one of them"
                )
            seen[data.dataset] = key
        return self

    @model_validator(mode="after")
    def _variant_oca(self, info: ValidationInfo) -> "ConfigModel":
        """A variant's own OCA settings (``oca:`` of conf/variant/<name>.yaml, e.g. ``form:
        simple_ddpm``) over ``oca``: the same model, the error naming the variant's key."""
        from oca_bench.config.options import load_option

        cfg = _context(info).get("cfg")
        composed = cfg.get("variant") if isinstance(cfg, DictConfig) else None
        root = _context(info).get("root") or {}
        for v in self.experiment.variants:
            own = load_option("variant", str(v), composed).get("oca")
            if own is None:
                continue
            where = f"variant/{v}.yaml: oca"
            if not isinstance(own, dict):
                raise UsageError(f"variant/{v}.yaml: oca={_show(own)}: expected a mapping")
            merged = {**(root.get("oca") or {}), **own}
            check(OcaModel, merged, where, context=info.context)
        return self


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


# ---------------------------------------------------------------------------- validation


class _Unset:
    """A mandatory value that is not set (``???``), as the models see it."""

    def __repr__(self) -> str:
        return "???"


UNSET = _Unset()


def validate(cfg: DictConfig, *, on_disk: bool = False) -> None:
    """Raise :class:`UsageError` unless ``cfg`` fits :class:`ConfigModel` (an evaluation's
    config, one with ``ckpt_path``: :class:`EvalConfigModel`); with ``on_disk`` also unless
    what it names on disk is usable (:func:`on_disk`: the data roots are folders, a SQLite
    store is a database)."""
    model: type[RunModel] = ConfigModel
    if "ckpt_path" in cfg.keys():
        model = EvalConfigModel
    elif cfg.get("experiment") is None:
        raise UsageError(no_experiment_message())
    root = {k: _plain(cfg, k, str(k)) for k in model.model_fields if k in cfg.keys()}
    check(model, root, "", context={"root": root, "cfg": cfg, "on_disk": on_disk})


def check(model: type[BaseModel], data: Any, path: str = "", *, context: dict) -> BaseModel:
    """``model.model_validate(data)`` (strict) with a :class:`UsageError` of one line for the
    first problem, its keys under ``path``."""
    try:
        return model.model_validate(data, strict=True, context=context)
    except ValidationError as e:
        raise UsageError(usage_message(e, model, data, path, context)) from None


def _plain(node: Any, key: Any, path: str) -> Any:
    """``node[key]`` as plain, resolved containers; a ``???`` value is :data:`UNSET`, an
    interpolation that does not resolve a :class:`UsageError` naming the key."""
    if OmegaConf.is_missing(node, key):
        return UNSET
    try:
        value = node[key]
    except OmegaConfBaseException as e:
        if isinstance(node, ListConfig):
            raise UsageError(f"{path}: cannot be resolved: {e}") from None
        raw = OmegaConf.to_container(node, resolve=False).get(key)
        msg = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise UsageError(f"{path}={raw}: cannot be resolved: {msg}") from None
    if isinstance(value, DictConfig):
        return {k: _plain(value, k, _join(path, k)) for k in value.keys()}
    if isinstance(value, ListConfig):
        return [_plain(value, i, f"{path}[{i}]") for i in range(len(value))]
    return value


# ---------------------------------------------------------------------------- the translation

_ABSENT = object()


def usage_message(
    error: ValidationError, model: type[BaseModel], data: Any, path: str = "", context=None
) -> str:
    """The one line of a pydantic ``ValidationError``'s first problem: the dotted key (list
    items as ``key[i]``), the value as it would be written on the command line and what is
    valid, from the model's field (``oca.gamma=0: expected a number > 0``); a validator's
    :class:`Problem` names its key under the section's."""
    ctx = context or {}
    errors = error.errors(include_url=False)
    walked = [_walk(e["loc"], data) for e in errors]
    first = walked[0][0]
    same = [i for i, (p, _) in enumerate(walked) if p[: len(first)] == first]
    i = max(same, key=lambda j: len(walked[j][0]))  # the deepest of the first key's problems
    err, (parts, value) = errors[i], walked[i]
    key = _at(path, _key(parts))
    raised = (err.get("ctx") or {}).get("error")
    if isinstance(raised, Nested):
        return usage_message(raised.error, raised.model, raised.data, raised.path, ctx)
    if isinstance(raised, UsageError):
        return str(raised)
    if isinstance(raised, Problem):
        full = _at(key, raised.key)
        text = raised.text.replace("{path}", key)
        if not raised.show_value:
            return f"{full}: {text}" if full else text
        return f"{full}={_show(raised.value)}: {text}"
    fi, parent = _field_at(model, parts)
    if err["type"] == "extra_forbidden":
        fields = parent.model_fields.items() if parent else ()
        valid = ", ".join(f.alias or n for n, f in fields)
        where = _at(path, _key(parts[:-1])) or "the config"
        return f"{key}: unknown key (set to {_show(value)}); valid keys of {where}: {valid}"
    expected = describe(fi, ctx) if fi is not None else err["msg"]
    if value is _ABSENT:
        return f"{key} is missing: expected {expected}"
    if value is UNSET:
        example = ""
        if fi is not None and fi.examples:
            siblings = _container(data, parts[:-1])
            known = {k: v for k, v in siblings.items() if isinstance(v, str)}
            example = ", e.g. " + str(fi.examples[0]).format_map(_Defaulting(known, key=key))
        return f"{key}=??? is mandatory and not set: expected {expected}{example}"
    if isinstance(raised, ValueError) and err["type"] == "value_error":
        hint = f" ({fi.description})" if fi is not None and fi.description else ""
        return f"{key}={_show(value)}: {raised}{hint}"
    return f"{key}={_show(value)}: expected {expected}"


def _at(path: str, key: str) -> str:
    if not path or not key:
        return path or key
    return f"{path}{key}" if key.startswith("[") else f"{path}.{key}"


def _walk(loc: tuple, data: Any) -> tuple[list, Any]:
    """The data path of an error's ``loc`` (pydantic's union and validator tags left out) and
    the value there (:data:`_ABSENT` for a missing key)."""
    parts: list = []
    node = data
    for n, el in enumerate(loc):
        if isinstance(node, dict) and el in node:
            parts.append(el)
            node = node[el]
        elif isinstance(node, list) and isinstance(el, int) and 0 <= el < len(node):
            parts.append(el)
            node = node[el]
        elif isinstance(node, dict) and n == len(loc) - 1 and isinstance(el, str):
            parts.append(el)
            node = _ABSENT
    return parts, node


def _key(parts: list) -> str:
    out = ""
    for p in parts:
        out += f"[{p}]" if isinstance(p, int) else (f".{p}" if out else str(p))
    return out


def _container(data: Any, parts: list) -> dict:
    for p in parts:
        data = data[p]
    return data if isinstance(data, dict) else {}


def _field_at(model: type[BaseModel], parts: list) -> tuple[FieldInfo | None, Any]:
    """The field the data path ``parts`` ends at (list items and dict values as fields of their
    own) and the model holding it."""
    fi: FieldInfo | None = None
    holder: Any = None
    ann: Any = model
    for p in parts:
        nxt = None
        for m in _members(ann):
            t = _unwrap(m)
            if isinstance(p, int) and typing.get_origin(t) is list:
                nxt = FieldInfo.from_annotation(typing.get_args(t)[0])
                if fi is not None and fi.description and not nxt.description:
                    nxt.description = fi.description
            elif isinstance(t, type) and issubclass(t, BaseModel):
                holder = t
                named = {f.alias or n: f for n, f in t.model_fields.items()}
                if p in named:
                    nxt = named[p]
                else:
                    pattern = next((a for pt, a in t.patterns if fnmatch.fnmatchcase(p, pt)), None)
                    nxt = FieldInfo.from_annotation(pattern) if pattern is not None else None
            elif typing.get_origin(t) is dict:
                nxt = FieldInfo.from_annotation(typing.get_args(t)[1])
            if nxt is not None:
                break
        if nxt is None:
            return None, holder
        fi = nxt
        ann = _annotated(fi)
    return fi, holder


def _annotated(fi: FieldInfo) -> Any:
    return Annotated[(fi.annotation, *fi.metadata)] if fi.metadata else fi.annotation


def _unwrap(ann: Any) -> Any:
    return typing.get_args(ann)[0] if typing.get_origin(ann) is Annotated else ann


def _members(ann: Any) -> list[Any]:
    if typing.get_origin(ann) in (Union, types.UnionType):
        return list(typing.get_args(ann))
    return [ann]


# ---------------------------------------------------------------------------- messages


class _Defaulting(dict):
    def __missing__(self, key: str) -> str:
        return "..."


def _join(path: str, key: Any) -> str:
    return f"{path}.{key}" if path else str(key)


def _show(v: Any) -> str:
    """A value as it would be written on the command line."""
    if OmegaConf.is_config(v):
        v = OmegaConf.to_container(v, resolve=False)
    if v is None:
        return "null"
    if v is UNSET:
        return "???"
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


def _range_text(meta: list) -> str:
    def bound(kind: type, attr: str):
        return next((getattr(m, attr) for m in meta if isinstance(m, kind)), None)

    ge, gt, le, lt = bound(Ge, "ge"), bound(Gt, "gt"), bound(Le, "le"), bound(Lt, "lt")
    lo = ("[", ge) if ge is not None else ("(", gt) if gt is not None else None
    hi = ("]", le) if le is not None else (")", lt) if lt is not None else None
    if lo and hi:
        return f" in {lo[0]}{_num(lo[1])}, {_num(hi[1])}{hi[0]}"
    if lo:
        return f" {'>=' if lo[0] == '[' else '>'} {_num(lo[1])}"
    if hi:
        return f" {'<=' if hi[0] == ']' else '<'} {_num(hi[1])}"
    return ""


def choices_of(ann: Any, ctx: dict | None = None) -> list[Any] | None:
    """The choices a field (an annotation, ``Annotated`` included) accepts, or None: a
    ``Literal``'s values or a :func:`one_of` list computed from ``ctx``."""
    fi = FieldInfo.from_annotation(ann) if not isinstance(ann, FieldInfo) else ann
    if typing.get_origin(fi.annotation) is Literal:
        return list(typing.get_args(fi.annotation))
    for m in fi.metadata:
        options = getattr(getattr(m, "func", None), "options", None)
        if options is not None:
            return list(options(ctx or {}))
    return None


def _describe_one(t: Any, meta: list, ctx: dict) -> str:
    if typing.get_origin(t) is Annotated:
        fi = FieldInfo.from_annotation(t)
        return _describe_one(fi.annotation, [*fi.metadata, *meta], ctx)
    if typing.get_origin(t) is list:
        (it,) = typing.get_args(t)
        lo = next((m.min_length for m in meta if isinstance(m, MinLen)), 0)
        hi = next((m.max_length for m in meta if isinstance(m, MaxLen)), None)
        n = f" of at least {lo} item{'s' * (lo > 1)}" if lo else ""
        if hi is not None and hi == lo:
            n = f" of {lo} items"
        return f"a list{n}, each {_describe_one(it, [], ctx)}"
    if (isinstance(t, type) and issubclass(t, BaseModel)) or typing.get_origin(t) is dict:
        return "a mapping"
    choices = choices_of(Annotated[(t, *meta)] if meta else t, ctx)
    if choices is not None:
        return "one of " + ", ".join(str(c) for c in choices) if choices else "(no valid choice)"
    if t is bool:
        return "true or false"
    name = {int: "an int", float: "a number", str: "a string"}.get(t, getattr(t, "__name__", t))
    return f"{name}{_range_text(meta)}"


def describe(fi: FieldInfo, ctx: dict) -> str:
    """What a field accepts, in words (``an int >= 1 or -1 or 'auto' or a list ...``), with its
    hint (``Field(description=...)``)."""
    members = _members(fi.annotation)
    nullable = type(None) in members
    members = [m for m in members if m is not type(None)]
    if len(members) == 1:
        text = _describe_one(members[0], list(fi.metadata), ctx)
    else:
        lists = [m for m in members if typing.get_origin(_unwrap(m)) is list]
        literals = [m for m in members if typing.get_origin(m) is Literal]
        others = [m for m in members if m not in lists and m not in literals]
        parts = [_describe_one(m, [], ctx) for m in others]
        parts += [_show(v) for m in literals for v in typing.get_args(m)]
        parts += [_describe_one(m, [], ctx) for m in lists]
        text = " or ".join(parts)
    if nullable:
        text += " or null"
    return f"{text} ({fi.description})" if fi.description else text


__all__ = [
    "CKPT_FORMATS",
    "ConfigModel",
    "EvalConfigModel",
    "PROTOCOLS",
    "Problem",
    "UsageError",
    "available",
    "check",
    "describe",
    "no_experiment_message",
    "no_selection_message",
    "usage_message",
    "validate",
]
