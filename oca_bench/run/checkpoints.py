"""Loading a trained stage back: :func:`load_stage_module` takes an MLflow run id, a stage key
(with its cache root) or a ``model.pt`` path, checks the checkpoint's SHA-256 against its meta
and loads the LightningModule with ``weights_only=True``; a store that was moved finds its
checkpoints beside it. ``oca_bench.stages.load_stage_module`` (printed into stored checkpoint
cards) is this function."""

from __future__ import annotations

import json
import logging
import os
from dataclasses import dataclass
from pathlib import Path

import torch

from oca_bench.config.options import plain
from oca_bench.run.runtime import make_module
from oca_bench.run.stage_cache import (
    CHECKPOINT_SHA_TAG,
    CHECKPOINT_TAG,
    CheckpointError,
    StageCache,
)
from oca_bench.tracking.tracker import TAG, sqlite_path
from oca_bench.util.determinism import state_dict_sha256
from oca_bench.util.keys import file_sha256

log = logging.getLogger(__name__)

STAGE_OCA = "stage"  # load_stage_module's default: the OCA settings the stage trained with


def _resolve_checkpoint(
    ref: str | os.PathLike, cache_root, tracking_uri
) -> tuple[Path, str | None, dict | None, dict | None]:
    """``(model.pt, its expected SHA-256, the cache meta, the run's checkpoint card)`` of a
    checkpoint path, a stage key (in ``cache_root``) or a train run id (``tracking_uri``)."""
    ref_s = str(ref)
    if Path(ref_s).is_file():
        path = Path(ref_s).resolve()
        side = path.parent / "meta.json"
        meta = json.loads(side.read_text()) if side.is_file() else None
        return path, (meta or {}).get("sha256"), meta, None
    if cache_root is not None and StageCache(cache_root).done(ref_s):
        cache = StageCache(cache_root)
        meta = cache.meta(ref_s)
        card = _card(tracking_uri, meta.get("run_id")) if tracking_uri else None
        return cache.ckpt(ref_s).resolve(), meta.get("sha256"), meta, card
    if tracking_uri is None:
        raise ValueError(
            f"load_stage_module({ref_s!r}): not a checkpoint file, not a stage key in "
            f"cache_root={cache_root!r}; a train run id needs tracking_uri"
        )
    from mlflow.tracking import MlflowClient

    tags = MlflowClient(tracking_uri).get_run(ref_s).data.tags
    if CHECKPOINT_TAG not in tags:
        raise ValueError(f"run {ref_s} has no {CHECKPOINT_TAG} tag (not a trained stage's run)")
    card = _card(tracking_uri, ref_s)
    path = Path(tags[CHECKPOINT_TAG])
    moved = _beside_store(tracking_uri, tags.get(TAG + "stage_key"))
    if not path.is_file() and moved is not None:  # the outputs folder moved with its store
        path = moved
    if not path.is_file():  # the cache moved or is gone: the run's copy, where it has one
        import tempfile

        try:
            got = MlflowClient(tracking_uri).download_artifacts(
                ref_s, "checkpoint/model.pt", tempfile.mkdtemp(prefix="oca_ckpt_")
            )
        except Exception as e:  # noqa: BLE001
            raise CheckpointError(
                f"run {ref_s}: checkpoint {path} is gone and the run has no copy "
                f"(tracking.log_checkpoints=true logs one): {e}"
            ) from e
        path = Path(got)
    return path, tags.get(CHECKPOINT_SHA_TAG), None, card


def _beside_store(tracking_uri: str, stage_key: str | None) -> Path | None:
    """``<outputs>/cache/stages/<stage_key>/model.pt`` of a SQLite store at
    ``<outputs>/mlflow.db`` (where a moved outputs folder keeps it), or None."""
    db = sqlite_path(tracking_uri)
    if db is None or not stage_key:
        return None
    return db.resolve().parent / "cache" / "stages" / stage_key / "model.pt"


def _card(tracking_uri: str, run_id: str | None) -> dict | None:
    if not run_id:
        return None
    import tempfile

    from mlflow.tracking import MlflowClient

    with tempfile.TemporaryDirectory() as tmp:
        try:
            p = MlflowClient(tracking_uri).download_artifacts(run_id, "checkpoint/meta.json", tmp)
        except Exception:  # noqa: BLE001 - an older run without the card
            return None
        return json.loads(Path(p).read_text())


@dataclass(frozen=True)
class LoadedCheckpoint:
    """A stage checkpoint read back and checked (:func:`load_checkpoint`): ``path`` (the
    ``model.pt`` read), ``sha256`` (its file's SHA-256), ``state_dict``, ``config`` (the stage
    config it was trained with), ``meta`` (the cache's ``meta.json``: key, name, weights'
    SHA-256, ...; None where there is none) and ``card`` (the train run's
    ``checkpoint/meta.json``; None without a run)."""

    path: Path
    sha256: str
    state_dict: dict
    config: dict
    meta: dict | None
    card: dict | None

    @property
    def info(self) -> dict:
        """The stage's record: the cache meta, else the run's card, else the file's own."""
        return self.meta or self.card or {}


def load_checkpoint(
    ref: str | os.PathLike,
    *,
    cache_root: str | os.PathLike | None = None,
    tracking_uri: str | None = None,
) -> LoadedCheckpoint:
    """The checkpoint of a train run id (``tracking_uri``), a stage key (``cache_root``) or a
    ``model.pt`` path, checked against its recorded SHA-256 (a file rewritten since with the
    same weights passes) and read with ``weights_only=True``; :class:`CheckpointError` for a
    file that fails, ``ValueError`` for a reference that names nothing."""
    path, want, meta, card = _resolve_checkpoint(ref, cache_root, tracking_uri)
    got = file_sha256(path)
    try:
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001 - name the file
        raise CheckpointError(f"stage checkpoint {path} is unreadable: {e}") from e
    state = obj.get("state_dict") if isinstance(obj, dict) else None
    if not isinstance(state, dict):
        raise CheckpointError(f"stage checkpoint {path} holds no state_dict")
    if want is not None and got != want:
        # the same stage retrained since (same key, a new file): the same weights are fine
        weights = (card or meta or {}).get("weights_sha256")
        if weights is None or state_dict_sha256(state) != weights:
            raise CheckpointError(
                f"checkpoint {path}: SHA-256 is not the recorded {want[:12]} and its weights "
                "are not the run's (the stage was retrained since, with other weights)"
            )
        log.info("checkpoint %s: rewritten since, with the same weights", path)
    own = obj.get("meta") if isinstance(obj.get("meta"), dict) else None
    stage_cfg = (own or meta or card or {}).get("config")
    if not isinstance(stage_cfg, dict):
        raise CheckpointError(f"stage checkpoint {path} names no stage config")
    return LoadedCheckpoint(path, got, state, stage_cfg, meta or own, card)


def _scale_eval(scale: str) -> dict:
    """``scale.eval`` of a scale option (``smoke`` | ``cpu`` | ``paper``) of the package's
    config."""
    from oca_bench.config.compose import compose

    return plain(compose([f"scale={scale}"], app_search_path=True).scale.eval)


def load_stage_module(
    ref: str | os.PathLike,
    *,
    cache_root: str | os.PathLike | None = None,
    tracking_uri: str | None = None,
    scale_eval: dict | str | None = None,
    oca: dict | str | None = STAGE_OCA,
    num_examples: int = 0,
):
    """A trained stage's ``I2PLitModule`` with its weights, in eval mode.

    ``ref``: a train run id (with ``tracking_uri``; its tag ``oca_bench.checkpoint``, or its
    ``checkpoint/model.pt`` copy when the cache is gone), a stage key (with ``cache_root`` =
    ``<outputs>/cache/stages``) or a ``model.pt`` path. The file must match its recorded
    SHA-256 and loads with ``torch.load(weights_only=True)``. The module is built as the
    evaluation builds it (:func:`oca_bench.run.runtime.make_module` with the stage config) when
    ``scale_eval`` (a ``scale.eval`` dict, or a scale name such as ``"cpu"``) is given, else from
    the constructor arguments on the run's ``checkpoint/meta.json`` (the test-time settings the
    stage trained under). ``oca``: OCA at test time (default: the stage's training OCA; None:
    off; a ``{T, tau, gamma, omega, form}`` dict, e.g. for Zero-OCA)."""
    from oca_bench.models.lit import I2PLitModule

    ck = load_checkpoint(ref, cache_root=cache_root, tracking_uri=tracking_uri)
    obj, stage_cfg, card = {"state_dict": ck.state_dict}, ck.config, ck.card
    test_oca = stage_cfg.get("oca") if oca == STAGE_OCA else oca
    if scale_eval is not None:
        ev = _scale_eval(scale_eval) if isinstance(scale_eval, str) else scale_eval
        module = make_module(stage_cfg, test_oca, ev, num_examples)
    elif card is not None and card.get("module_kwargs"):
        kwargs = {**card["module_kwargs"], "oca": test_oca, "num_examples": int(num_examples)}
        module = I2PLitModule(**kwargs)
    else:
        raise ValueError(
            f"load_stage_module({str(ref)!r}): pass scale_eval= (a scale.eval dict or a scale "
            "name such as 'cpu'), or a train run id / stage key with tracking_uri (its "
            "checkpoint/meta.json has the module's arguments)"
        )
    module.load_state_dict(obj["state_dict"])
    return module.eval()
