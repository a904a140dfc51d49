"""Cells and their stage chains, from plain dicts: no I/O, no MLflow, no DictConfig.

In: a :class:`Plan`, i.e. the experiment's resolved settings as plain values

- ``scale``: the ``conf/scale/*.yaml`` node: ``train`` (``epochs_pretrain``,
  ``epochs_continue``, ``epochs_finetune``, ``max_train_pairs`` (int | None), ``lr``,
  ``lr_decay``, ``weight_decay``, optional ``max_continue_pairs`` / ``max_second_stage_pairs``
  (default: ``max_train_pairs``)), ``model`` (the skeleton's arguments), ``eval``;
- ``oca``: ``{T, tau, gamma, omega, form, ...}`` (``conf/oca/``);
- ``variants``: name -> ``{name, suffix, continue_stage, train_oca, eval_oca}``;
- ``baselines``: name -> ``conf/baseline/<name>.yaml`` (``adapter``: the adapter's kwargs), for
  every baseline a stage trains: the experiment's, plus ``matr`` when a chain starts from
  Matr's pretraining; ``cell_baselines`` lists the experiment's, in its order;
- ``protocol`` (standard | fine_tuning | zero_shot), ``targets`` ("source" or a target name),
  ``seeds`` (one chain per training seed), ``run_seed``, ``source_format``;
- ``data_identity(role) -> dict``: what decides a data role's data, by content
  (:meth:`oca_bench.data_roles.DataRoles.identity`); called lazily, when a chain is built.

Out:

- ``plan.cells``: ``Cell(baseline, variant, target, seed)`` for every seed x target x baseline x
  variant, in that nesting order;
- ``plan.chain(cell) -> StageSpec``: the last stage of the cell's chain (its parents hang off
  it; each stage's ``config`` is a :func:`stage_config` dict, keyed by content);
- ``plan.eval_identity(cell, last) -> {stage, oca, test, eval}``: what decides an evaluation;
- ``plan.cell_name(cell)`` (``matr+OCA@scannet``, ``#s<seed>`` with several seeds),
  ``plan.cell_tags(cell)`` (MLflow tags of its eval run, without the ``oca_bench.`` prefix),
  ``plan.cell_seed(cell)``, ``plan.target_name(cell)``, ``plan.oca_settings(trace)``.

The chains (DESIGN.md "Variants are stage chains"):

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
from dataclasses import dataclass

from oca_bench.determinism import derive_seed
from oca_bench.stages import StageSpec, content_key

OCA_KEYS = ("T", "tau", "gamma", "omega", "form")  # the OCA settings a stage or eval records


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
    return derive_seed(int(stage_cfg["seed"]), content_key(stage_cfg))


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
) -> dict:
    """A stage's config (its content key decides its checkpoint).

    ``baseline``: its name; ``adapter``: the ``adapter:`` section of its ``conf/baseline`` option
    (the adapter's kwargs; left empty = none); ``data``: the data identity of ``role``;
    ``oca``: OCA settings during training (None: off). ``cap`` names the scale's training-pair
    cap: ``train`` = ``max_train_pairs``; ``continue`` = ``max_continue_pairs`` and
    ``second_stage`` = ``max_second_stage_pairs`` (each defaults to the train cap). A stage
    after ``epochs_done`` epochs of its chain resumes the step decay there: it starts at
    lr * lr_decay ** epochs_done.

    Returns ``{baseline, adapter, adapter_active, model, optim: {lr, weight_decay, lr_decay},
    train: {epochs, max_pairs, role}, data, oca, seed}``.
    """
    t = scale["train"]
    max_pairs = t["max_train_pairs"]
    if cap != "train":
        max_pairs = t.get(f"max_{cap}_pairs", max_pairs)
    decay = float(t["lr_decay"])
    return {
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
    source_format: str
    data_identity: Callable[[str], dict]
    two_stage: frozenset[str] = frozenset()  # baselines whose chain starts from Matr's stage

    @property
    def cells(self) -> list[Cell]:
        return [
            Cell(b, v, t, s)
            for s in self.seeds
            for t in self.targets
            for b in self.cell_baselines
            for v in self.variants
        ]

    def oca_settings(self, trace: bool = False) -> dict:
        """``{T, tau, gamma, omega, form}`` (+ ``trace: True``: record the attention)."""
        o = {k: self.oca[k] for k in OCA_KEYS}
        return {**o, "trace": trace} if trace else o

    def cell_seed(self, cell: Cell) -> int:
        return int(self.run_seed if cell.seed is None else cell.seed)

    def target_name(self, cell: Cell) -> str:
        return self.source_format if cell.target == "source" else cell.target

    def cell_name(self, cell: Cell) -> str:
        suffix = self.variants[cell.variant]["suffix"]
        return cell.name(suffix, self.target_name(cell), with_seed=len(self.seeds) > 1)

    def cell_tags(self, cell: Cell, label: str) -> dict:
        """Tags of the cell's eval run (``label``: the baseline's printed name)."""
        return {
            "kind": "eval",
            "baseline": cell.baseline,
            "baseline_label": label,
            "variant": cell.variant,
            "protocol": self.protocol,
            "source": self.source_format,
            "target": self.target_name(cell),
            "experiment": self.name,
            "scale": self.scale["name"],
            "seed": self.cell_seed(cell),
        }

    def _stage(self, baseline: str, role: str, epochs: int, oca, seed: int, **kw) -> dict:
        adapter = self.baselines[baseline]["adapter"]
        data = self.data_identity(role)
        return stage_config(
            baseline, adapter, self.scale, data, role=role, epochs=epochs, oca=oca, seed=seed, **kw
        )

    def chain(self, cell: Cell) -> StageSpec:
        """The last stage of the cell's chain (its parents hang off it)."""
        b, v = cell.baseline, self.variants[cell.variant]
        t = self.scale["train"]
        e1, e2 = int(t["epochs_pretrain"]), int(t["epochs_continue"])
        tags = {"baseline": b, "protocol": self.protocol, "source": self.source_format}
        seed = tags["seed"] = self.cell_seed(cell)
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
            done, e1, cap = e1, max(1, math.ceil(e1 / 2)), "second_stage"
        else:
            done, cap = 0, "train"
        cfg = self._stage(b, "source", e1, None, seed, cap=cap, epochs_done=done)
        spec = StageSpec(f"{b}/pretrain{tail}", "pretrain", cfg, spec, tags)
        done += e1
        train_oca = self.oca_settings() if v["train_oca"] else None
        if v["continue_stage"]:
            label = "+oca" if v["train_oca"] else "+ref"
            cfg = self._stage(b, "source", e2, train_oca, seed, cap="continue", epochs_done=done)
            spec = StageSpec(f"{b}{label}/continue{tail}", "continue", cfg, spec, tags)
            done += e2
        if self.protocol == "fine_tuning" and cell.target != "source":
            e_ft = int(t["epochs_finetune"])
            label = "+oca" if v["train_oca"] else ("+ref" if v["continue_stage"] else "")
            cfg = self._stage(b, cell.target, e_ft, train_oca, seed, epochs_done=done)
            name = f"{b}{label}/finetune@{cell.target}{tail}"
            spec = StageSpec(name, "finetune", cfg, spec, {**tags, "target": cell.target})
        return spec

    def eval_identity(self, cell: Cell, last: StageSpec) -> dict:
        """What decides the cell's evaluation: ``{stage: key of its last stage, oca: OCA
        settings at test (None: off), test: the target's data identity, eval: scale.eval}``."""
        v = self.variants[cell.variant]
        return {
            "stage": last.key,
            "oca": self.oca_settings() if v["eval_oca"] else None,
            "test": self.data_identity(cell.target),
            "eval": self.scale["eval"],
        }


__all__ = ["OCA_KEYS", "Cell", "Plan", "stage_config", "stage_seed"]
