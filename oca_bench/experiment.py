"""Experiment -> cells -> stage chains -> evaluation runs -> table.

``run_experiment(cfg)`` is what ``python -m oca_bench +experiment=NAME`` calls. The experiment
node lists baselines, variants and targets; their product is the set of cells
(``matr+oca@scannet``).
Each cell's variant becomes a stage chain (DESIGN.md):

| variant  | stages                                                   | evaluated with |
|----------|----------------------------------------------------------|----------------|
| base     | pretrain(source, E1, tau = 0)                            | no OCA         |
| ref      | pretrain -> continue(source, E2, tau = 0)                | no OCA         |
| oca      | pretrain -> continue(source, E2, OCA on)                 | OCA            |
| zero_oca | the ref chain                                            | OCA at test    |

Two-stage baselines (Flow-I2P, the LDF-I2P proxy) split the pretraining into a plain-Matr part
and a part with their module on. The fine-tuning protocol appends ``finetune(target train split,
E_ft)``. Stages are trained once per content key (:mod:`oca_bench.stages`); evaluations are keyed
the same way and reused when an identical one already finished in MLflow, so a rerun of an
interrupted experiment finishes it without duplicating anything.

This is the one module (with ``__main__`` and ``lit``) that reads DictConfig; it turns config
into plain dicts for the library code.
"""

from __future__ import annotations

import copy
import logging
import math
import os
import statistics
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from omegaconf import DictConfig

from oca_bench.atomic import atomic_write_text
from oca_bench.console import quiet_libraries, where_to_look
from oca_bench.determinism import derive_seed, environment, seed_worker
from oca_bench.eval_cache import EvalCache
from oca_bench.interrupts import sigterm_interrupts
from oca_bench.options import UsageError, load_option, plain
from oca_bench.stages import StageCache, StageFailed, StageRunner, StageSpec, content_key
from oca_bench.tracking import TAG, Tracker, git_revision
from oca_bench.validate import PROTOCOLS, no_experiment_message

log = logging.getLogger(__name__)

VARIANTS = ("base", "ref", "oca", "zero_oca")
# scale.eval keys that are skeleton arguments (matching at test time); training never matches
EVAL_MODEL_KEYS = (
    "coarse_topk",
    "coarse_threshold",
    "num_correspondences",
    "fine_topk",
    "fine_threshold",
)


@dataclass(frozen=True)
class Cell:
    baseline: str
    variant: str
    target: str  # "source" or a key of cfg.targets
    seed: int | None = None  # the training seed (None: the run's seed)

    def name(self, suffix: str, target_name: str, with_seed: bool = False) -> str:
        tail = f"#s{self.seed}" if with_seed else ""
        return f"{self.baseline}{suffix.lower()}@{target_name}{tail}"


class Experiment:
    """A resolved experiment: its cells, datasets, stage runner and tracker."""

    def __init__(self, cfg: DictConfig):
        exp = cfg.experiment
        if exp is None:
            raise UsageError(no_experiment_message())
        self.cfg = cfg
        self.name = str(exp.name)
        self.protocol = str(exp.protocol)
        if self.protocol not in PROTOCOLS:
            raise UsageError(
                f"experiment {self.name}: protocol {self.protocol!r} not in {PROTOCOLS}"
            )
        self.scale = plain(cfg.scale)
        self.oca = plain(cfg.oca)
        self.source = plain(cfg.source)
        self.targets = plain(cfg.targets) or {}
        for t in exp.targets:
            if t != "source" and t not in self.targets:
                raise UsageError(f"experiment {self.name}: target {t!r} has no data config")
        self.baselines = {b: load_option("baseline", b, cfg.baseline) for b in exp.baselines}
        self.start_from_matr = set(self.scale.get("train", {}).get("start_from_matr") or [])
        for b in self.start_from_matr:
            try:
                if b == "matr":
                    raise UsageError("matr is the baseline they start from")
                load_option("baseline", b)
            except ValueError as e:
                raise UsageError(f"scale.train.start_from_matr: {b!r}: {e}") from None
        self.variants = {v: load_option("variant", v, cfg.variant) for v in exp.variants}
        from oca_bench.data.dataset import check_data_settings

        self.roles = ["source", *sorted(self.targets)]  # the data roles it reads
        for role in self.roles:
            data = self.source if role == "source" else self.targets[role]
            try:
                check_data_settings(data, self.scale["data"], role_key(role))
            except ValueError as e:
                raise UsageError(str(e)) from None
        # one chain per training seed (experiment.seeds; default: the run's seed)
        self.seeds = [int(s) for s in (exp.get("seeds") or [cfg.seed])]
        self.cells = [
            Cell(b, v, t, s)
            for s in self.seeds
            for t in exp.targets
            for b in exp.baselines
            for v in exp.variants
        ]
        paths = plain(cfg.paths)
        self.cache_dir = Path(paths["cache"])
        self.tracker = Tracker(cfg.tracking.uri, cfg.tracking.artifact_root, self.name)
        if str(cfg.trainer.strategy).startswith("ddp_spawn"):
            import torch.multiprocessing as mp

            # tensors travel to the spawned ranks through files: robust on CPU and small /dev/shm
            mp.set_sharing_strategy("file_system")
        if cfg.trainer.get("num_threads"):
            import torch

            torch.set_num_threads(int(cfg.trainer.num_threads))
        self._datasets: dict[str, dict] = {}
        self._fingerprints: dict[str, dict] = {}
        self._neighbor_limits: list[int] | None = None
        self.skips: dict[str, dict] = {}

    # ------------------------------------------------------------------ data

    def data_config(self, role: str) -> dict:
        cfg = copy.deepcopy(self.source if role == "source" else self.targets[role])
        if cfg.get("synthetic"):
            if cfg.get("root"):
                cfg["synthetic"] = False  # a root given by the user is real data: never generate
            else:
                name = f"{cfg['domain']}-{cfg['format']}-{self.scale['name']}"
                cfg["root"] = str(Path(plain(self.cfg.paths)["data"]) / name)
        return cfg

    def data_identity(self, role: str, split_protocol: str) -> dict:
        """What decides a role's data, by content: the reader settings (the data config less
        its root), the scale's data section, the split, and for real data the root's content
        fingerprint (:mod:`oca_bench.data.fingerprint`), for synthetic data the generator's
        identity. The root's path never enters: a moved dataset or outputs folder keeps its
        keys, a dataset fixed in place gets new ones."""
        data = self.data_config(role)
        reader = {k: v for k, v in data.items() if k != "root"}
        ident = {"data": reader, "scale_data": self.scale["data"], "split": split_protocol}
        if data.get("synthetic"):
            from oca_bench.data.synthetic import generator_identity

            ident["generator"] = generator_identity(data["domain"])
        else:
            ident["fingerprint"] = self.fingerprint(role)["sha256"]
        return ident

    def fingerprint(self, role: str) -> dict:
        """The content fingerprint of a real data root (computed once per run)."""
        if role not in self._fingerprints:
            from oca_bench.data.fingerprint import fingerprint

            root = self.data_config(role)["root"]
            key = role_key(role)
            if not root or str(root) == "???":
                raise UsageError(f"{key}.root: no data root given (e.g. {key}.root=/data/7scenes)")
            try:
                self._fingerprints[role] = {"root": str(root), **fingerprint(root)}
            except FileNotFoundError as e:
                raise UsageError(f"{key}.root: {e}") from None
        return self._fingerprints[role]

    def data_sources(self) -> dict:
        """Root and fingerprint (real data) or generator identity (synthetic) of every role
        this experiment reads, for the logs."""
        out = {}
        for role in self.roles:
            data = self.data_config(role)
            if data.get("synthetic"):
                out[role] = {"root": data["root"], "synthetic": True, "domain": data["domain"]}
            else:
                out[role] = self.fingerprint(role)
        return out

    def datasets(self, role: str, split_protocol: str) -> dict:
        key = f"{role}:{split_protocol}"
        if key not in self._datasets:
            from oca_bench.data.dataset import build_source_datasets
            from oca_bench.losses import MatrLoss

            loss = self.scale["model"].get("loss") or {}
            ds = build_source_datasets(
                self.data_config(role),
                self.scale["data"],
                cache_dir=self.cache_dir / "pairs",
                split_protocol=split_protocol,
                seed=int(self.cfg.seed),
                gt_correspondences=MatrLoss.uses_gt_correspondences(loss.get("fine_patches")),
                name=role_key(role),
            )
            self._datasets[key] = ds
            skips = getattr(ds["train"], "skips", None)
            if skips is not None:
                self.skips[key] = dict(getattr(skips, "counts", {}))
            sizes = {s: len(d) for s, d in ds.items()}
            log.info("data %s (%s): %s", role, split_protocol, sizes)
            if not sizes.get("test") and not sizes.get("train"):
                raise ValueError(
                    f"data {role}: no pairs at all in {self.data_config(role)['root']}"
                )
        return self._datasets[key]

    def _split_protocol(self, role: str) -> str:
        if self.protocol == "fine_tuning" and role != "source":
            return "finetune"
        return self.data_config(role).get("split_protocol", "official")

    def collate(self):
        from oca_bench.data.dataset import PyramidCollate, calibrate_neighbors

        d, m = self.scale["data"], self.scale["model"]
        kw = {  # the model's pyramid settings must equal the data's
            "num_stages": int(d.get("num_stages", m.get("num_stages", 4))),
            "base_voxel_m": float(d.get("base_voxel_m", m.get("base_voxel_m", 0.025))),
            "radius_factor": float(d.get("radius_factor", m.get("radius_factor", 2.5))),
        }
        if self._neighbor_limits is None:
            import json

            ident = self.data_identity("source", self._split_protocol("source"))
            path = self.cache_dir / "neighbors" / f"{content_key(ident)}.json"
            if path.is_file():
                self._neighbor_limits = json.loads(path.read_text())
            else:
                train = self.datasets("source", self._split_protocol("source"))["train"]
                self._neighbor_limits = calibrate_neighbors(train, kw, max_samples=200)
                path.parent.mkdir(parents=True, exist_ok=True)
                atomic_write_text(path, json.dumps(self._neighbor_limits))
        return PyramidCollate(neighbor_limits=self._neighbor_limits, **kw)

    def loader(
        self,
        role: str,
        split_protocol: str,
        split: str,
        shuffle: bool,
        limit: int | None,
        seed: int | None = None,
    ):
        """A DataLoader of one split; ``seed`` (default: the run's) orders the shuffle."""
        import torch
        from torch.utils.data import DataLoader, Subset

        ds = self.datasets(role, split_protocol)[split]
        if limit is not None and len(ds) > limit:
            step = len(ds) / limit
            ds = Subset(ds, [int(i * step) for i in range(limit)])
        if len(ds) == 0:
            raise ValueError(f"data {role} ({split_protocol}): the {split} split is empty")
        g = torch.Generator().manual_seed(int(self.cfg.seed) if seed is None else seed)
        return DataLoader(
            ds,
            batch_size=1,
            shuffle=shuffle,
            collate_fn=self.collate(),
            num_workers=int(self.cfg.trainer.num_workers),
            worker_init_fn=seed_worker,
            generator=g,
        )

    # ------------------------------------------------------------------ stages

    def oca_settings(self, trace: bool = False) -> dict:
        o = {k: self.oca[k] for k in ("T", "tau", "gamma", "omega", "form")}
        return {**o, "trace": trace} if trace else o

    def _stage_config(
        self,
        baseline: str,
        role: str,
        split_protocol: str,
        epochs: int,
        oca,
        cap="train",
        epochs_done: int = 0,
        *,
        seed: int,
    ):
        """A stage's config; ``cap`` names the scale's training-pair cap: ``train`` =
        ``max_train_pairs``; ``continue`` = ``max_continue_pairs`` and ``second_stage`` =
        ``max_second_stage_pairs`` (each defaults to the train cap). A stage after
        ``epochs_done`` epochs of its chain resumes the step decay there: it starts at
        lr * lr_decay ** epochs_done."""
        b = self.baselines.get(baseline) or load_option("baseline", baseline, None)
        t = self.scale["train"]
        max_pairs = t.get("max_train_pairs")
        if cap != "train":
            max_pairs = t.get(f"max_{cap}_pairs", max_pairs)
        decay = float(t.get("lr_decay", 0.95))
        return {
            "baseline": baseline,
            "adapter": b.get("adapter", {}) or {},
            "adapter_active": True,
            "model": self.scale["model"],
            "optim": {
                "lr": float(t.get("lr", 1e-4)) * decay**epochs_done,
                "weight_decay": float(t.get("weight_decay", 1e-6)),
                "lr_decay": decay,
            },
            "train": {"epochs": int(epochs), "max_pairs": max_pairs, "role": role},
            "data": self.data_identity(role, split_protocol),
            "oca": oca,
            "seed": int(seed),
        }

    def chain(self, cell: Cell) -> StageSpec:
        """The last stage of the cell's chain (its parents hang off it)."""
        b, v = cell.baseline, self.variants[cell.variant]
        t = self.scale["train"]
        e1, e2 = int(t["epochs_pretrain"]), int(t["epochs_continue"])
        sp = self._split_protocol("source")
        tags = {"baseline": b, "protocol": self.protocol, "source": self.source.get("format")}
        seed = tags["seed"] = self.cell_seed(cell)
        tail = f"#s{seed}" if len(self.seeds) > 1 else ""  # names: one chain per seed
        spec: StageSpec | None = None
        if self.baselines[b].get("schedule") == "two_stage" or b in self.start_from_matr:
            # stage 1 is the plain Matr recipe, i.e. Matr's own pretraining stage (same key, so
            # trained once for Matr and every two-stage baseline); stage 2 loads it and trains
            # ceil(E1 / 2) more epochs of max_second_stage_pairs with the baseline on (Flow-I2P's
            # code: 20 + ~10 epochs). One-stage baselines listed in scale.train.start_from_matr
            # take the same route at that scale (their additions start fresh on Matr's weights)
            spec = StageSpec(
                f"matr/pretrain{tail}",
                "pretrain",
                self._stage_config("matr", "source", sp, e1, None, seed=seed),
                None,
                {**tags, "baseline": "matr"},
            )
            done, e1, cap = e1, max(1, math.ceil(e1 / 2)), "second_stage"
        else:
            done, cap = 0, "train"
        spec = StageSpec(
            f"{b}/pretrain{tail}",
            "pretrain",
            self._stage_config(b, "source", sp, e1, None, cap=cap, epochs_done=done, seed=seed),
            spec,
            tags,
        )
        done += e1
        train_oca = self.oca_settings() if v["train_oca"] else None
        if v["continue_stage"]:
            label = "+oca" if v["train_oca"] else "+ref"
            spec = StageSpec(
                f"{b}{label}/continue{tail}",
                "continue",
                self._stage_config(
                    b, "source", sp, e2, train_oca, cap="continue", epochs_done=done, seed=seed
                ),
                spec,
                tags,
            )
            done += e2
        if self.protocol == "fine_tuning" and cell.target != "source":
            e_ft = int(t.get("epochs_finetune", e2))
            label = "+oca" if v["train_oca"] else ("+ref" if v["continue_stage"] else "")
            spec = StageSpec(
                f"{b}{label}/finetune@{cell.target}{tail}",
                "finetune",
                self._stage_config(
                    b, cell.target, "finetune", e_ft, train_oca, epochs_done=done, seed=seed
                ),
                spec,
                {**tags, "target": cell.target},
            )
        return spec

    def make_module(self, stage_cfg: dict, oca: dict | None = None):
        """The LightningModule of a stage; the test-time settings (``scale.eval``: matching
        thresholds and top-k, PnP) come from the current config, not from the stage."""
        from oca_bench.lit import I2PLitModule

        ev = self.scale.get("eval") or {}
        model = {**stage_cfg["model"], **{k: ev[k] for k in EVAL_MODEL_KEYS if k in ev}}
        pnp_iterations = int(ev.get("pnp_iterations", 50000))
        pnp_reprojection_px = float(ev.get("pnp_reprojection_px", 8.0))
        return I2PLitModule(
            model=model,
            baseline=stage_cfg["baseline"],
            baseline_kwargs=stage_cfg["adapter"],
            oca=oca if oca is not None else stage_cfg["oca"],
            adapter_active=stage_cfg["adapter_active"],
            pnp_iterations=pnp_iterations,
            pnp_reprojection_px=pnp_reprojection_px,
            rng_seed=stage_seed(stage_cfg),
            pnp_method=str(ev.get("pnp_method", "ransac")),
            pnp_refine=bool(ev.get("pnp_refine", False)),
            num_examples=int(self.cfg.tracking.get("overlay_pairs", 3)),
            **stage_cfg["optim"],
        )

    def make_loaders(self, stage_cfg: dict):
        role = stage_cfg["train"]["role"]
        sp = stage_cfg["data"]["split"]
        seed = stage_seed(stage_cfg)
        train = self.loader(role, sp, "train", True, stage_cfg["train"].get("max_pairs"), seed)
        return train, None

    def trainer_kwargs(self) -> dict:
        t = plain(self.cfg.trainer)
        kw = {
            "accelerator": t["accelerator"],
            "devices": t["devices"],
            "strategy": t["strategy"],
            "precision": t["precision"],
            "log_every_n_steps": int(t["log_every_n_steps"]),
            "enable_progress_bar": bool(t["enable_progress_bar"]),
        }
        d = t.get("deterministic", False)
        kw["deterministic"] = d if d == "warn" else bool(d)
        if t.get("gradient_clip_val") is not None:
            kw["gradient_clip_val"] = float(t["gradient_clip_val"])
        return kw

    # ------------------------------------------------------------------ evaluation

    def eval_identity(self, cell: Cell, last: StageSpec) -> dict:
        v = self.variants[cell.variant]
        role = cell.target
        return {
            "stage": last.key,
            "oca": self.oca_settings() if v["eval_oca"] else None,
            "test": self.data_identity(role, self._split_protocol(role)),
            "eval": self.scale.get("eval") or {},
        }

    def cell_tags(self, cell: Cell) -> dict:
        return {
            TAG + "kind": "eval",
            TAG + "baseline": cell.baseline,
            TAG + "baseline_label": self.baselines[cell.baseline].get("label", cell.baseline),
            TAG + "variant": cell.variant,
            TAG + "protocol": self.protocol,
            TAG + "source": self.source.get("format"),
            TAG + "target": self.target_name(cell),
            TAG + "experiment": self.name,
            TAG + "scale": self.scale["name"],
            TAG + "seed": self.cell_seed(cell),
        }

    def target_name(self, cell: Cell) -> str:
        return self.source.get("format") if cell.target == "source" else cell.target

    def cell_name(self, cell: Cell) -> str:
        suffix = self.variants[cell.variant].get("suffix", "")
        return cell.name(suffix, self.target_name(cell), with_seed=len(self.seeds) > 1)

    def cell_seed(self, cell: Cell) -> int:
        return int(self.cfg.seed if cell.seed is None else cell.seed)

    def eval_tags(self, cell: Cell, last: StageSpec, ident: dict) -> dict:
        return {
            **self.cell_tags(cell),
            TAG + "eval_key": content_key(ident),
            TAG + "stage_key": last.key,
        }

    def evaluate(
        self, cell: Cell, last: StageSpec, ident: dict, parent: str, runner: StageRunner
    ) -> tuple[str, dict]:
        """Evaluate ``cell`` (its chain ends in ``last``; ``ident`` = its eval identity) in a
        new MLflow run; returns the run id and the result (metrics, params, records)."""
        import lightning as L

        run_id = self.tracker.create_run(
            self.cell_name(cell), self.eval_tags(cell, last, ident), parent
        )
        try:
            v = self.variants[cell.variant]
            module = self.make_module(last.config, oca=None)
            module.load_state_dict(runner.cache.load(last.key)["state_dict"])
            module.set_oca(
                {**self.oca_settings(trace=True), "enabled": True} if v["eval_oca"] else None
            )
            role = cell.target
            loader = self.loader(
                role, self._split_protocol(role), "test", False, ident["eval"].get("max_test_pairs")
            )
            trainer = L.Trainer(
                logger=False,
                enable_checkpointing=False,
                enable_model_summary=False,
                default_root_dir=str(self.cache_dir / "eval"),
                # evaluation runs in this process (its records are read here), on one device
                **{**self.trainer_kwargs(), "devices": 1, "strategy": "auto"},
            )
            trainer.test(module, loader, verbose=False)
            result = self.eval_result(cell, ident, module)
            self.log_eval(run_id, ident, result)
            self.log_examples(run_id, cell, module)
        except Exception as e:
            self.tracker.end_run(run_id, "FAILED", f"evaluation failed: {type(e).__name__}: {e}")
            raise
        except BaseException:
            self.tracker.end_run(run_id, "KILLED", "interrupted")
            raise
        self.tracker.end_run(run_id, "FINISHED")
        return run_id, result

    def eval_result(self, cell: Cell, ident: dict, module) -> dict:
        """What an evaluation produced, as plain JSON: metrics, params, per-pair records."""
        m = {f"test/{k}": float(v) for k, v in module.test_metrics.items() if _is_number(v)}
        recs = [_jsonable(r) for r in module.test_records]
        if recs:
            m["test/time_s"] = statistics.median(r["time_model_s"] for r in recs)
            m["test/time_pnp_s"] = statistics.median(r["time_pnp_s"] for r in recs)
        params = {
            "baseline": cell.baseline,
            "variant": cell.variant,
            "target": self.target_name(cell),
            "protocol": self.protocol,
            "scale": self.scale["name"],
            "eval_oca": bool(ident["oca"]),
            "num_test_pairs": len(recs),
            "seed": self.cell_seed(cell),
            **{f"oca.{k}": v for k, v in self.oca_settings().items()},
            **{f"eval.{k}": v for k, v in ident["eval"].items()},
            **{f"env.{k}": v for k, v in environment().items()},
        }
        return {"metrics": m, "params": params, "records": recs}

    def log_eval(self, run_id: str, ident: dict, result: dict) -> None:
        self.tracker.log_metrics(run_id, result["metrics"])
        self.tracker.log_params(run_id, result["params"])
        self.tracker.log_dict(run_id, plain(self.cfg), "config/resolved.json")
        self.tracker.log_dict(run_id, ident, "config/eval_identity.json")
        self.tracker.log_dict(run_id, self.data_sources(), "config/data_sources.json")
        self.tracker.log_dict(run_id, result["records"], "records/pairs.json")
        self.tracker.client.set_tag(run_id, TAG + "git", git_revision())

    def log_examples(self, run_id: str, cell: Cell, module) -> None:
        from oca_bench import viz

        with tempfile.TemporaryDirectory() as tmp:
            for i, ex in enumerate(module.test_examples):
                p = viz.plot_correspondences(
                    ex["image"],
                    ex["corr_uv"],
                    ex["inliers"],
                    Path(tmp) / f"corr_{i}_{_safe(ex['pair_id'])}.png",
                    title=f"{self.cell_name(cell)} {ex['pair_id']} IR={ex['IR']:.2f}",
                )
                self.tracker.log_file(run_id, p, "plots")
            traces = [ex["oca_trace"] for ex in module.test_examples if ex.get("oca_trace")]
            if traces:
                p = viz.plot_attention_evolution(
                    traces, Path(tmp) / "oca_attention.png", title=self.cell_name(cell)
                )
                self.tracker.log_file(run_id, p, "plots")
                self.tracker.log_dict(run_id, traces, "records/oca_trace.json")

    def restore_eval(
        self, cell: Cell, last: StageSpec, ident: dict, parent: str, result: dict
    ) -> str:
        """A FINISHED eval run logged from a cached result (its MLflow run is gone, e.g. a new
        store): metrics and records are read back, not recomputed; plots are not redrawn."""
        tags = {**self.eval_tags(cell, last, ident), TAG + "restored_from": result.get("run_id")}
        run_id = self.tracker.create_run(self.cell_name(cell), tags, parent)
        try:
            self.log_eval(run_id, ident, result)
        except BaseException:
            self.tracker.end_run(run_id, "FAILED", "restoring a cached evaluation failed")
            raise
        self.tracker.end_run(run_id, "FINISHED")
        return run_id

    def run_cell(self, cell: Cell, parent: str, runner: StageRunner, evals: EvalCache) -> dict:
        """One cell under its evaluation's lock: reuse the cached result (and its MLflow run),
        else train what its chain lacks and evaluate."""
        name = self.cell_name(cell)
        last = self.chain(cell)
        ident = self.eval_identity(cell, last)
        key = content_key(ident)
        with evals.lock(key):
            cached = evals.get(key)
            done = self.tracker.find_finished(TAG + "eval_key", key)
            if cached is not None:
                if done is None:
                    return {
                        "run_id": self.restore_eval(cell, last, ident, parent, cached),
                        "status": "reused",
                    }
                return {"run_id": done.info.run_id, "status": "reused"}
            if done is not None:  # a store from before the evaluation cache
                return {"run_id": done.info.run_id, "status": "reused"}
            killed = self.tracker.kill_stale({TAG + "kind": "eval", TAG + "eval_key": key})
            if killed:
                log.warning("cell %s: %d interrupted evaluation(s) marked KILLED", name, killed)
            try:
                runner.ensure(last)
                run_id, result = self.evaluate(cell, last, ident, parent, runner)
            except StageFailed as e:
                log.error("cell %s: %s", name, e)
                run_id = self.tracker.create_run(name, self.eval_tags(cell, last, ident), parent)
                self.tracker.end_run(run_id, "FAILED", str(e))
                return {"run_id": run_id, "status": "failed", "reason": str(e)}
            evals.put(key, {**result, "identity": ident, "run_id": run_id, "experiment": self.name})
            return {"run_id": run_id, "status": "finished"}

    # ------------------------------------------------------------------ the whole run

    def invocation_key(self) -> str:
        c = plain(self.cfg)
        c.pop("hydra", None)
        return content_key({"cfg": c, "cells": [str(x) for x in self.cells]})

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
        }
        sweep_parent = sweep_parent_run()
        in_sweep = sweep_parent is not None
        parent = sweep_parent or self.tracker.parent_for_invocation(
            self.name, self.invocation_key(), tags
        )
        with sigterm_interrupts():
            try:
                summary = self._run(parent, in_sweep, t0)
            except Exception as e:
                self.tracker.end_run(parent, "FAILED", f"{type(e).__name__}: {e}")
                raise
            except BaseException as e:
                self.tracker.end_run(parent, "KILLED", f"interrupted ({type(e).__name__})")
                raise
        return summary

    def _run(self, parent: str, in_sweep: bool, t0: float) -> dict:
        from tqdm.auto import tqdm

        runner = StageRunner(
            cache=StageCache(self.cache_dir / "stages"),
            tracker=self.tracker,
            parent_run_id=parent,
            make_module=self.make_module,
            make_loaders=self.make_loaders,
            trainer_kwargs=self.trainer_kwargs(),
            nan_stages=tuple(str(s) for s in _as_list(self.cfg.debug.get("nan_stage"))),
        )
        evals = EvalCache(self.cache_dir / "evals")
        sources = self.data_sources()
        self.tracker.log_dict(parent, sources, f"data/sources_{content_key(sources)}.json")
        self.tracker.log_params(
            parent,
            {
                f"data.{role}.fingerprint": d.get("sha256", "synthetic")
                for role, d in sources.items()
            },
        )
        results: dict[str, dict] = {}
        bar = tqdm(self.cells, desc=f"{self.name} cells", unit="cell", disable=None)
        for cell in bar:
            bar.set_postfix_str(self.cell_name(cell))
            results[self.cell_name(cell)] = self.run_cell(cell, parent, runner, evals)
        cells_file = f"cells/{content_key(results)}.json"  # one file per job of a sweep
        self.tracker.log_dict(parent, results, cells_file)
        self.tracker.log_dict(parent, self.skips, "data/skips.json")
        self.tracker.log_metrics(
            parent,
            {
                "run/stages_trained": len(runner.trained),
                "run/stages_reused": len(set(runner.reused)),
                "run/checkpoints_quarantined": len(runner.quarantined),
                "run/wall_time_s": time.time() - t0,
                **{
                    f"data/skipped/{k.replace(':', '_')}": sum(v.values())
                    for k, v in self.skips.items()
                },
            },
        )
        summary = {
            "parent_run_id": parent,
            "cells": results,
            "stages_trained": list(runner.trained),
            "stages_reused": sorted(set(runner.reused)),
            "checkpoints_quarantined": list(runner.quarantined),
            "skips": self.skips,
            "data_sources": sources,
            "wall_time_s": time.time() - t0,
        }
        if not in_sweep:
            from oca_bench.tables import regenerate

            text = regenerate(self.tracker, parent, list(self.cfg.experiment.tables))
            summary["table"] = text
            if text:
                print(text)
            failed = [n for n, r in results.items() if r["status"] == "failed"]
            self.tracker.end_run(parent, "FINISHED")
            t = self.tracker
            print(where_to_look(t.uri, t.experiment_name, t.experiment_id, parent))
            if failed:
                log.warning("%d cell(s) failed: %s", len(failed), ", ".join(failed))
        return summary


def sweep_parent_run() -> str | None:
    """The sweep's parent run id: from the environment (local launchers) or, where the
    environment does not travel (remote launchers), from ``<sweep dir>/parent_run.json``."""
    from oca_bench.tracking import PARENT_ENV, PARENT_FILE

    if os.environ.get(PARENT_ENV):
        return os.environ[PARENT_ENV]
    try:
        from hydra.core.hydra_config import HydraConfig

        hc = HydraConfig.get()
    except (ImportError, ValueError):
        return None
    if str(hc.mode) != "RunMode.MULTIRUN":
        return None
    path = Path(hc.sweep.dir) / PARENT_FILE
    if path.is_file():
        import json

        return json.loads(path.read_text())["run_id"]
    return None


def command_line() -> str | None:
    """The command that runs this job: ``python -m oca_bench`` and its overrides (from Hydra;
    None when composed in-process)."""
    try:
        from hydra.core.hydra_config import HydraConfig

        task = list(HydraConfig.get().overrides.task)
    except (ImportError, ValueError):
        return None
    return " ".join(["python -m oca_bench", *task])


def stage_seed(stage_cfg: dict) -> int:
    """The seed of one stage's random draws (initial weights, each step's draws, the shuffle):
    from the run's seed and the stage's own config, so that a continue stage never replays the
    draws of the pretraining it starts from."""
    return derive_seed(int(stage_cfg["seed"]), content_key(stage_cfg))


def role_key(role: str) -> str:
    """The config key of a data role: ``source`` or ``targets.<name>``."""
    return "source" if role == "source" else f"targets.{role}"


def _as_list(v) -> list:
    if v is None:
        return []
    if isinstance(v, str):
        return [v]
    return list(v)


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


def run_experiment(cfg: DictConfig) -> dict:
    return Experiment(cfg).run()


__all__ = ["Cell", "Experiment", "run_experiment"]
