"""Cells and their stage chains, from plain dicts: no I/O, no MLflow, no DictConfig.

In: a :class:`Plan`, i.e. the experiment's resolved settings as plain values

- ``scale``: the ``conf/scale/*.yaml`` node: ``train`` (``epochs_pretrain``,
  ``epochs_continue``, ``epochs_finetune``, ``max_train_pairs`` (int | None), ``lr``,
  ``lr_decay``, ``weight_decay``, optional ``max_continue_pairs`` / ``max_second_stage_pairs``
  (default: ``max_train_pairs``)), ``model`` (the skeleton's arguments), ``eval``;
- ``oca``: ``{T, tau, gamma, omega, form, ...}`` (``conf/oca/``);
- ``variants``: name -> ``{name, suffix, continue_stage, train_oca, eval_oca[, oca]}`` (``oca``:
  the variant's own OCA settings over ``oca``, e.g. ``{form: simple_ddpm}``);
- ``baselines``: name -> ``conf/baseline/<name>.yaml`` (``adapter``: the adapter's kwargs), for
  every baseline a stage trains: the experiment's, plus ``matr`` when a chain starts from
  Matr's pretraining; ``cell_baselines`` lists the experiment's, in its order;
- ``protocol`` (standard | fine_tuning | zero_shot), ``targets`` ("source" or a target name),
  ``seeds`` (one chain per training seed), ``run_seed``;
- ``datasets``: data role ("source" or a target name) -> WHICH dataset it reads (its data
  config's ``dataset``: ``seven_scenes`` for 2D3D-MATR's 7-Scenes pickles as for the raw
  download); runs are named and tagged (``source``, ``target``) with it, never with a format;
- ``data_identity(role) -> dict``: what decides a data role's data, by content
  (:meth:`oca_bench.run.data_roles.DataRoles.identity`); called lazily, when a chain is built;
- ``swept``: ``((key, value), ...)``, what sets this job's runs apart from the experiment's
  others: the keys its sweep varies and the OCA settings off their defaults (names only,
  never keys).
- ``trainer``: the ``conf/trainer`` node; its Lightning arguments that change the training
  (:data:`STAGE_TRAINER_ARGS`) enter the stage configs, those that change the test
  (:data:`EVAL_TRAINER_ARGS`) the evaluation identity, and ``max_epochs`` replaces every stage's
  epoch count; left at their defaults they change no key.

Out:

- ``plan.cells``: ``Cell(baseline, variant, target, seed)`` for every seed x target x baseline x
  variant, in that nesting order;
- ``plan.chain(cell) -> StageSpec``: the last stage of the cell's chain (its parents hang off
  it; each stage's ``config`` is a :func:`stage_config` dict, keyed by content);
- ``plan.eval_identity(cell, last) -> {stage, oca, test, eval}``: what decides an evaluation;
- ``plan.cell_name(cell)`` (``matr+OCA@scannet``, ``#s<seed>`` with several seeds),
  ``plan.cell_tags(cell)`` (MLflow tags of its eval run, without the ``oca_bench.`` prefix),
  ``plan.cell_seed(cell)``, ``plan.target_name(cell)``, ``plan.oca_settings(trace)``.

Run names (MLflow ``mlflow.runName``; none of them enters a key): ``<kind> <what>[ <swept>]``:

- evaluation runs ``plan.eval_run_name(cell)``: ``eval matr+oca T=1 @seven_scenes`` (the cell
  name with the job's swept values that act on the cell before its target: OCA settings only
  where the variant runs OCA; ``eval matr+oca@seven_scenes`` when nothing is swept);
- training runs :func:`train_run_name`: ``train matr/pretrain``, ``train matr+oca/continue
  T=1`` (the stage name, then the swept values that enter the stage's key);
- parent runs :func:`parent_run_name`: ``zero_shot scale=cpu seed=0`` (+ the overrides that
  change results, short: ``baselines=[matr]``), a sweep's ``ablation sweep scale=cpu seed=0
  T=1,2``.

The chains (docs/design.md "Flow of one experiment"):

| variant  | stages                                                   | evaluated with |
|----------|----------------------------------------------------------|----------------|
| base     | pretrain(source, E1, tau = 0)                            | no OCA         |
| ref      | pretrain -> continue(source, E2, tau = 0)                | no OCA         |
| oca      | pretrain -> continue(source, E2, OCA on)                 | OCA            |
| zero_oca | the ref chain                                            | OCA at test    |

Two-stage baselines (``schedule = "two_stage"`` on their adapter class: Flow-I2P, the LDF-I2P
proxy) and the baselines of ``scale.train.start_from_matr`` split the pretraining into Matr's
own pretraining stage and a stage with their module on. The fine-tuning protocol appends
``finetune(target train split, E_ft)``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

from oca_bench.run.code_identity import code_identity
from oca_bench.tracking.names import swept_label
from oca_bench.util.determinism import derive_seed
from oca_bench.util.keys import content_key

OCA_KEYS = ("T", "tau", "gamma", "omega", "form")  # the OCA settings a stage or eval records
# the design switches (conf/oca): recorded only where they differ from these defaults (``k``
# only with ``prune: topk``), so that the default configs' stage and eval keys stay as they were
OCA_SWITCHES = {"prune": "softmax", "normalise": True}


# Lightning Trainer arguments (``trainer.<name>``) that change what a stage trains: set to
# anything but None or one of these values (Lightning's default and its synonyms), they enter
# the stage's config under ``trainer`` and so its key; left at them, the key is what it always
# was. ``trainer.max_epochs`` is not listed: it replaces every stage's epoch count (``Plan``).
# Stages have no validation loader, so Lightning's validation arguments change nothing.
STAGE_TRAINER_ARGS: dict[str, tuple] = {
    "fast_dev_run": (False, 0),
    "min_epochs": (),
    "max_steps": (-1,),
    "min_steps": (),
    "max_time": (),
    "limit_train_batches": (1.0,),  # the float 1.0 = every batch (the int 1 = one batch)
    "overfit_batches": (0, 0.0),
    "accumulate_grad_batches": (1,),
    "gradient_clip_val": (),
    "gradient_clip_algorithm": ("norm",),
    "precision": ("32-true", "32", 32),
    "reload_dataloaders_every_n_epochs": (0,),
    "sync_batchnorm": (False,),
    "plugins": (),
}
# ... and those that change what an evaluation tests: they enter its key as ``eval.<name>``
EVAL_TRAINER_ARGS: dict[str, tuple] = {"limit_test_batches": (1.0,)}


def trainer_key_args(trainer: dict, names: dict[str, tuple] = STAGE_TRAINER_ARGS) -> dict:
    """The arguments of ``names`` that the ``conf/trainer`` node ``trainer`` sets to a value
    other than None or Lightning's default (type-strict: ``limit_train_batches=1`` is one
    batch, ``1.0`` all of them), sorted by name."""
    out = {}
    for name, neutral in sorted(names.items()):
        v = trainer.get(name)
        if v is not None and not any(type(v) is type(n) and v == n for n in neutral):
            out[name] = v
    return out


@dataclass(frozen=True)
class Cell:
    baseline: str
    variant: str
    target: str  # "source" or a key of cfg.targets
    seed: int | None = None  # the training seed (None: the run's seed)

    def name(self, suffix: str, target_name: str, with_seed: bool = False) -> str:
        tail = f"#s{self.seed}" if with_seed else ""
        return f"{self.baseline}{suffix.lower()}@{target_name}{tail}"


def stage_seed(stage_cfg: dict) -> int:
    """The seed of one stage's random draws (initial weights, each step's draws, the shuffle):
    from the run's seed and the stage's own config, so that a continue stage never replays the
    draws of the pretraining it starts from."""
    # without the code digest: a cosmetic code change retrains to the same weights
    return derive_seed(int(stage_cfg["seed"]), content_key(without_code(stage_cfg)))


def stage_config(
    baseline: str,
    adapter: dict | None,
    scale: dict,
    data: dict,
    *,
    role: str,
    epochs: int,
    oca: dict | None,
    seed: int,
    cap: str = "train",
    epochs_done: int = 0,
    trainer: dict | None = None,
    code: str | None = None,
) -> dict:
    """A stage's config (its content key decides its checkpoint).

    ``baseline``: its name; ``adapter``: the ``adapter:`` section of its ``conf/baseline`` option
    (the adapter's kwargs; left empty = none); ``data``: the data identity of ``role``;
    ``oca``: OCA settings during training (None: off). ``cap`` names the scale's training-pair
    cap: ``train`` = ``max_train_pairs``; ``continue`` = ``max_continue_pairs`` and
    ``second_stage`` = ``max_second_stage_pairs`` (each defaults to the train cap). A stage
    after ``epochs_done`` epochs of its chain resumes the step decay there: it starts at
    lr * lr_decay ** epochs_done. ``trainer``: the Lightning arguments that change the training
    (:func:`trainer_key_args`), kept under ``trainer`` when there are any. ``code``: the digest
    of the code that trains (:func:`oca_bench.run.code_identity.code_identity`'s ``train``), kept
    under ``code`` when given.

    Returns ``{baseline, adapter, adapter_active, model, optim: {lr, weight_decay, lr_decay},
    train: {epochs, max_pairs, role}, data, oca, seed[, trainer][, code]}``.
    """
    t = scale["train"]
    max_pairs = t["max_train_pairs"]
    if cap != "train":
        max_pairs = t.get(f"max_{cap}_pairs", max_pairs)
    decay = float(t["lr_decay"])
    cfg = {
        "baseline": baseline,
        "adapter": adapter or {},
        "adapter_active": True,
        "model": scale["model"],
        "optim": {
            "lr": float(t["lr"]) * decay**epochs_done,
            "weight_decay": float(t["weight_decay"]),
            "lr_decay": decay,
        },
        "train": {"epochs": int(epochs), "max_pairs": max_pairs, "role": role},
        "data": data,
        "oca": oca,
        "seed": int(seed),
    }
    if trainer:  # only then: the default configs' stage keys stay as they were
        cfg["trainer"] = dict(trainer)
    if code is not None:
        cfg["code"] = code
    return cfg


@dataclass(frozen=True)
class Plan:
    """An experiment's cells and the stage chain and evaluation identity of each (see the
    module docstring for the fields)."""

    name: str
    protocol: str
    scale: dict
    oca: dict
    variants: dict[str, dict]
    baselines: dict[str, dict]
    cell_baselines: tuple[str, ...]
    targets: tuple[str, ...]
    seeds: tuple[int, ...]
    run_seed: int
    datasets: dict[str, str]  # data role -> the dataset it reads (run names, tags)
    data_identity: Callable[[str], dict]
    two_stage: frozenset[str] = frozenset()  # baselines whose chain starts from Matr's stage
    swept: tuple[tuple[str, str], ...] = ()  # (key, value): what sets this job's runs apart
    only: tuple[tuple[str, str], ...] = ()  # (baseline, variant) cells to run; () = the grid
    # the conf/trainer node: its Lightning arguments of STAGE_TRAINER_ARGS enter the stage keys,
    # those of EVAL_TRAINER_ARGS the evaluation keys (as scale.eval.<name>), and max_epochs
    # replaces the epoch count of every stage (pretrain, continue, fine-tune, second stage)
    trainer: dict = field(default_factory=dict)
    # the code that trains / evaluates (code_identity()): enters every stage and eval key
    code: dict = field(default_factory=code_identity)
    max_epochs: int | None = field(init=False, default=None)
    stage_trainer: dict = field(init=False, default_factory=dict)

    def __post_init__(self):
        scale, epochs = self.scale, self.trainer.get("max_epochs")
        if epochs is not None:
            e = {f"epochs_{k}": int(epochs) for k in ("pretrain", "continue", "finetune")}
            scale = {**scale, "train": {**scale["train"], **e}}
        test = trainer_key_args(self.trainer, EVAL_TRAINER_ARGS)
        if test:
            scale = {**scale, "eval": {**scale["eval"], **test}}
        object.__setattr__(self, "scale", scale)
        object.__setattr__(self, "max_epochs", None if epochs is None else int(epochs))
        object.__setattr__(self, "stage_trainer", trainer_key_args(self.trainer))

    @property
    def cells(self) -> list[Cell]:
        """baselines x variants x targets x seeds, or only the (baseline, variant) pairs of
        :attr:`only` where it lists any (an experiment's ``cells``)."""
        return [
            Cell(b, v, t, s)
            for s in self.seeds
            for t in self.targets
            for b in self.cell_baselines
            for v in self.variants
            if not self.only or (b, v) in self.only
        ]

    def oca_settings(self, trace: bool = False, variant: str | None = None) -> dict:
        """``{T, tau, gamma, omega, form}``, the switches of :data:`OCA_SWITCHES` that differ
        from their defaults (``prune: topk`` with its ``k``) (+ ``trace: True``: record the
        attention). ``variant``: with that variant's own OCA settings (its ``oca:`` node, e.g.
        ``form: simple_ddpm``) over the config's."""
        oca = {**self.oca, **(self.variants[variant].get("oca") or {})} if variant else self.oca
        o = {k: oca[k] for k in OCA_KEYS}
        o.update({k: oca[k] for k, d in OCA_SWITCHES.items() if oca.get(k, d) != d})
        if o.get("prune") == "topk":
            o["k"] = int(oca.get("k", 8))
        return {**o, "trace": trace} if trace else o

    def cell_seed(self, cell: Cell) -> int:
        return int(self.run_seed if cell.seed is None else cell.seed)

    def target_name(self, cell: Cell) -> str:
        """The dataset the cell is tested on (its runs' ``target`` tag, its name's ``@...``)."""
        return self.datasets[cell.target]

    @property
    def source_dataset(self) -> str:
        return self.datasets["source"]

    def cell_name(self, cell: Cell) -> str:
        suffix = self.variants[cell.variant]["suffix"]
        return cell.name(suffix, self.target_name(cell), with_seed=len(self.seeds) > 1)

    def run_label(self, uses_oca: bool, trains: bool = False) -> str:
        """The swept values (:attr:`swept`) that act on a run: OCA settings only where it runs
        OCA; for a training stage (``trains``) none of the test-time settings (``scale.eval.*``,
        the Trainer's of :data:`EVAL_TRAINER_ARGS`)."""

        def test_time(k: str) -> bool:
            return k.startswith("scale.eval.") or k.removeprefix("trainer.") in EVAL_TRAINER_ARGS

        return swept_label(
            (k, v)
            for k, v in self.swept
            if (uses_oca or not k.startswith("oca.")) and not (trains and test_time(k))
        )

    def _uses_oca(self, cell: Cell) -> bool:
        v = self.variants[cell.variant]
        return bool(v["train_oca"] or v["eval_oca"])

    def eval_run_name(self, cell: Cell) -> str:
        """The name of the cell's evaluation run: ``eval <cell name>`` with the swept values
        before the target, where they show in a narrow column (``eval matr+oca T=1
        @seven_scenes``; none swept: ``eval matr+oca@seven_scenes``)."""
        name, swept = self.cell_name(cell), self.run_label(self._uses_oca(cell))
        if swept:
            head, _, target = name.partition("@")
            name = f"{head} {swept} @{target}"
        return f"eval {name}"

    def cell_tags(self, cell: Cell, label: str) -> dict:
        """Tags of the cell's eval run (``label``: the baseline's printed name; ``method``:
        the table's row name, ``Matr+OCA``; ``swept``: the job's swept values, where any)."""
        return {
            "kind": "eval",
            "baseline": cell.baseline,
            "baseline_label": label,
            "method": label + self.variants[cell.variant]["suffix"],
            "swept": self.run_label(self._uses_oca(cell)) or None,
            "variant": cell.variant,
            "protocol": self.protocol,
            "source": self.source_dataset,
            "target": self.target_name(cell),
            "experiment": self.name,
            "scale": self.scale["name"],
            "seed": self.cell_seed(cell),
        }

    def _stage(self, baseline: str, role: str, epochs: int, oca, seed: int, **kw) -> dict:
        adapter = self.baselines[baseline]["adapter"]
        data = self.data_identity(role)
        return stage_config(
            baseline,
            adapter,
            self.scale,
            data,
            role=role,
            epochs=epochs,
            oca=oca,
            seed=seed,
            trainer=self.stage_trainer,
            code=self.code["train"],
            **kw,
        )

    def chain(self, cell: Cell) -> StageSpec:
        """The last stage of the cell's chain (its parents hang off it)."""
        b, v = cell.baseline, self.variants[cell.variant]
        t = self.scale["train"]
        e1, e2 = int(t["epochs_pretrain"]), int(t["epochs_continue"])
        tags = {"baseline": b, "protocol": self.protocol, "source": self.source_dataset}
        seed = tags["seed"] = self.cell_seed(cell)
        # the swept values each stage's key holds (run names and tags only, never keys)
        tags["swept"] = self.run_label(False, trains=True) or None
        oca_tags = {**tags, "swept": self.run_label(True, trains=True) or None}
        tail = f"#s{seed}" if len(self.seeds) > 1 else ""  # names: one chain per seed
        spec: StageSpec | None = None
        if b in self.two_stage:
            # stage 1 is the plain Matr recipe, i.e. Matr's own pretraining stage (same key, so
            # trained once for Matr and every two-stage baseline); stage 2 loads it and trains
            # ceil(E1 / 2) more epochs of max_second_stage_pairs with the baseline on (Flow-I2P's
            # code: 20 + ~10 epochs). One-stage baselines listed in scale.train.start_from_matr
            # take the same route at that scale (their additions start fresh on Matr's weights)
            first = self._stage("matr", "source", e1, None, seed)
            spec = StageSpec(
                f"matr/pretrain{tail}", "pretrain", first, None, {**tags, "baseline": "matr"}
            )
            e2nd = max(1, math.ceil(e1 / 2)) if self.max_epochs is None else e1
            done, e1, cap = e1, e2nd, "second_stage"
        else:
            done, cap = 0, "train"
        cfg = self._stage(b, "source", e1, None, seed, cap=cap, epochs_done=done)
        spec = StageSpec(f"{b}/pretrain{tail}", "pretrain", cfg, spec, tags)
        done += e1
        train_oca = self.oca_settings(variant=cell.variant) if v["train_oca"] else None
        # a variant with OCA settings of its own names its stages (matr+simple_ddpm/continue)
        oca_label = f"+{cell.variant}" if v.get("oca") else "+oca"
        if v["continue_stage"]:
            label = oca_label if v["train_oca"] else "+ref"
            cfg = self._stage(b, "source", e2, train_oca, seed, cap="continue", epochs_done=done)
            stage_tags = oca_tags if train_oca else tags
            spec = StageSpec(f"{b}{label}/continue{tail}", "continue", cfg, spec, stage_tags)
            done += e2
        if self.protocol == "fine_tuning" and cell.target != "source":
            e_ft = int(t["epochs_finetune"])
            label = oca_label if v["train_oca"] else ("+ref" if v["continue_stage"] else "")
            cfg = self._stage(b, cell.target, e_ft, train_oca, seed, epochs_done=done)
            name = f"{b}{label}/finetune@{self.target_name(cell)}{tail}"
            stage_tags = {**(oca_tags if train_oca else tags), "target": self.target_name(cell)}
            spec = StageSpec(name, "finetune", cfg, spec, stage_tags)
        return spec

    def eval_identity(self, cell: Cell, last: StageSpec) -> dict:
        """What decides the cell's evaluation, known before training: ``{stage: key of its
        last stage, oca: OCA settings at test (None: off), test: the target's data identity,
        eval: scale.eval, code: the digest of the code that evaluates}``. The evaluation key
        adds the checkpoint's weights (``weights``: their SHA-256, once the stage exists;
        :class:`oca_bench.run.evaluation.Evaluator`), so other weights under the same stage key
        (retrained on another machine or thread count) are evaluated again, never paired
        with the old weights' numbers."""
        v = self.variants[cell.variant]
        return {
            "stage": last.key,
            "oca": self.oca_settings(variant=cell.variant) if v["eval_oca"] else None,
            "test": self.data_identity(cell.target),
            "eval": self.scale["eval"],
            "code": self.code["eval"],
        }


__all__ = [
    "EVAL_TRAINER_ARGS",
    "OCA_KEYS",
    "OCA_SWITCHES",
    "STAGE_TRAINER_ARGS",
    "Cell",
    "Plan",
    "stage_config",
    "stage_seed",
    "trainer_key_args",
]


CODE_FIELD = "code"  # a stage config's / eval identity's code digest (oca_bench.run.code_identity)


def without_code(cfg: dict) -> dict:
    """``cfg`` without its code digest: what the key would be if the code did not count."""
    return {k: v for k, v in cfg.items() if k != CODE_FIELD}


@dataclass(frozen=True)
class StageSpec:
    """One training stage.

    Attributes:
        name: readable, e.g. ``matr/pretrain`` or ``matr+oca/continue``.
        kind: one of STAGE_KINDS.
        config: everything that determines the weights (JSON-able): model, baseline, adapter,
            training data identity, epochs, optimiser, OCA during training, seed.
        parent: the stage whose weights this one starts from.
        tags: extra MLflow tags (not part of the key).
    """

    name: str
    kind: str
    config: dict
    parent: StageSpec | None = None
    tags: dict = field(default_factory=dict, compare=False, hash=False)

    def __post_init__(self):
        if self.kind not in STAGE_KINDS:
            raise ValueError(f"stage {self.name}: kind {self.kind!r} not in {STAGE_KINDS}")

    @property
    def key(self) -> str:
        parent = self.parent.key if self.parent is not None else None
        return content_key({"kind": self.kind, "config": self.config, "parent": parent})

    @property
    def base_key(self) -> str:
        """The key without the code digests of the chain (``cache.code_identity=false`` finds
        a checkpoint by it: the same stage trained by other code)."""
        parent = self.parent.base_key if self.parent is not None else None
        cfg = without_code(self.config)
        return content_key({"kind": self.kind, "config": cfg, "parent": parent})

    def chain(self) -> list[StageSpec]:
        out, s = [], self
        while s is not None:
            out.append(s)
            s = s.parent
        return out[::-1]


STAGE_KINDS = ("pretrain", "continue", "finetune")
