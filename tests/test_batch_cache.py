"""The evaluation batch cache (oca_bench/run/batch_cache.py, DataRoles.eval_loader): later passes
are served from memory, a changed setting never is, and the records do not change."""

from __future__ import annotations

import json

import pytest
import torch
from e2e_utils import compose_cfg, data_roles

from oca_bench.run.batch_cache import BatchCache, batch_bytes


class _Pairs:
    """A toy map-style dataset counting its reads."""

    def __init__(self, n: int, scale: float = 1.0):
        self.n, self.scale, self.reads = n, scale, 0

    def __len__(self):
        return self.n

    def __getitem__(self, i):
        self.reads += 1
        return {"x": torch.full((10,), float(i) * self.scale), "pair_id": str(i)}


def _collate(items):
    (s,) = items
    return {"x": s["x"] * 2, "lst": [s["x"][:3]], "pair_id": s["pair_id"]}


def _pass(ds):
    return [ds[i] for i in range(len(ds))]


def test_second_pass_is_served_and_equal():
    cache, base = BatchCache(), _Pairs(5)
    first = _pass(cache.dataset("k", base, _collate))
    assert base.reads == 5 and cache.made == 5 and cache.served == 0
    second = _pass(cache.dataset("k", base, _collate))
    assert base.reads == 5 and cache.served == 5
    for a, b in zip(first, second, strict=True):
        assert a["pair_id"] == b["pair_id"] and torch.equal(a["x"], b["x"])
    assert cache.nbytes == 5 * batch_bytes(first[0]) == 5 * (10 + 3) * 4


def test_another_key_is_not_served_from_the_cache():
    cache, base, other = BatchCache(), _Pairs(4), _Pairs(4, scale=3.0)
    _pass(cache.dataset("k", base, _collate))
    got = _pass(cache.dataset("k2", other, _collate))
    assert other.reads == 4 and cache.served == 0
    assert [float(b["x"][0]) for b in got] == [0.0, 6.0, 12.0, 18.0]


def test_budget_drops_the_least_recent_key_and_never_serves_what_it_did_not_keep():
    one = batch_bytes(_collate([_Pairs(1)[0]]))
    cache = BatchCache(max_bytes=5 * one)
    a, b = _Pairs(4), _Pairs(4, scale=2.0)
    _pass(cache.dataset("a", a, _collate))
    _pass(cache.dataset("b", b, _collate))  # room for 5: "a" goes
    assert cache.keys() == ["b"] and cache.nbytes == 4 * one
    got = _pass(cache.dataset("a", a, _collate))
    assert a.reads == 8 and [float(x["x"][1]) for x in got] == [0.0, 2.0, 4.0, 6.0]
    tiny, c = BatchCache(max_bytes=one - 1), _Pairs(3)
    _pass(tiny.dataset("c", c, _collate))
    _pass(tiny.dataset("c", c, _collate))
    assert c.reads == 6 and tiny.nbytes == 0 and tiny.served == 0
    with pytest.raises(ValueError, match="max_bytes"):
        BatchCache(max_bytes=-1)


# ------------------------------------------------------------- through DataRoles and a model


@pytest.fixture(scope="module")
def smoke_roles(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("batch_cache")
    return data_roles(compose_cfg(["scale=smoke"]), tmp, "zero_shot"), tmp


def _eval_args(roles):
    return "source", roles.split_protocol("source"), "test", 4


def test_eval_loader_is_the_plain_loader_and_served_the_second_time(smoke_roles):
    roles, _ = smoke_roles
    args = _eval_args(roles)
    plain = list(roles.loader(*args[:3], False, args[3]))
    made = roles.batch_cache.made
    first = list(roles.eval_loader(*args))
    assert roles.batch_cache.made == made + len(plain) > made
    second = list(roles.eval_loader(*args))
    assert roles.batch_cache.made == made + len(plain)  # nothing collated again
    for p, a, b in zip(plain, first, second, strict=True):
        assert a.keys() == {*p.keys(), "memo"} and b is a  # memo: the model's (below)
        for k, v in p.items():
            if isinstance(v, list):
                assert all(torch.equal(x, y) for x, y in zip(v, a[k], strict=True)), k
            elif isinstance(v, torch.Tensor):
                assert torch.equal(v, a[k]), k
            else:
                assert v == a[k], k


def test_a_changed_setting_is_a_new_key(smoke_roles):
    roles, tmp = smoke_roles
    args = _eval_args(roles)
    key = roles.eval_batches_key(*args)
    assert key == roles.eval_batches_key(*args)
    assert roles.eval_batches_key("source", args[1], "test", 3) != key
    cfg = compose_cfg(["scale=smoke", "scale.data.max_points=300"])
    other = data_roles(cfg, tmp, "zero_shot")
    assert other.eval_batches_key(*_eval_args(other)) != key
    seeded = data_roles(compose_cfg(["scale=smoke"]), tmp, "zero_shot")
    seeded.seed = 1
    assert seeded.eval_batches_key(*_eval_args(seeded)) != key
    limits = data_roles(
        compose_cfg(["scale=smoke", "scale.data.neighbor_limits=[9,9,9,9]"]), tmp, "zero_shot"
    )
    assert limits.eval_batches_key(*_eval_args(limits)) != key


def test_records_are_the_same_with_and_without_the_cache(smoke_roles):
    import lightning as L

    from oca_bench.bench import scale_config
    from oca_bench.bench.model import _module

    roles, tmp = smoke_roles
    args = _eval_args(roles)
    module = _module(scale_config("smoke"))
    module.model.fine_threshold = 0.0  # a random init's matches pass: PnP runs on them

    def records(loader):
        trainer = L.Trainer(
            logger=False,
            enable_checkpointing=False,
            enable_model_summary=False,
            enable_progress_bar=False,
            default_root_dir=str(tmp / "eval"),
            accelerator="cpu",
            devices=1,
        )
        trainer.test(module, loader, verbose=False)
        drop = ("time_model_s", "time_pnp_s")
        recs = [{k: v for k, v in r.items() if k not in drop} for r in module.test_records]
        return json.dumps(recs, sort_keys=True, default=float)  # NaN == NaN as text

    plain = records(roles.loader(*args[:3], False, args[3]))
    first = records(roles.eval_loader(*args))
    served = roles.batch_cache.served
    memos = [b["memo"] for b in roles.eval_loader(*args)]
    assert all(m.hits == 0 for m in memos)
    second = records(roles.eval_loader(*args))
    assert roles.batch_cache.served == served + 8
    # the second pass took the node partition and GT node pairs the first kept in each memo
    assert all(m.hits == 1 for m in memos)
    recs = json.loads(plain)
    assert len(recs) == 4 and all(r["n_corr"] > 10 for r in recs)
    assert plain == first == second


def test_the_memo_gives_what_the_pair_gives_and_only_for_the_same_settings(smoke_roles):
    """A batch's memo serves the node partition and GT node pairs its first encoding derived
    (the same tensors, equal to a memo-less encoding's) and nothing to a skeleton with other
    sizes or radii, which derives and keeps its own."""
    from oca_bench.bench import scale_config
    from oca_bench.bench.model import _module

    roles, _ = smoke_roles
    from oca_bench.models.skeleton_nodes import PairMemo

    served = next(iter(roles.eval_loader(*_eval_args(roles))))
    assert isinstance(served["memo"], PairMemo)
    bare = {k: v for k, v in served.items() if k != "memo"}
    batch = {**bare, "memo": PairMemo()}  # one no other test has filled
    model = _module(scale_config("smoke")).model.eval()
    keys = ("img_patches", "pcd_patch_idx", "pcd_node_mask", "gt_node_img", "gt_node_pcd")
    with torch.no_grad():
        want = model.encode(bare, compute_gt=True)
        first = model.encode(batch, compute_gt=True)
        again = model.encode(batch, compute_gt=True)
        assert batch["memo"].hits == 1
        for k in keys:
            assert again[k] is first[k], k
            a, b = (want[k], again[k]) if k != "img_patches" else (want[k][0], again[k][0])
            assert torch.equal(a, b), k
        model.gt_radius_3d *= 2  # other radii: derived again, kept apart
        wider = model.encode(batch, compute_gt=True)
        assert batch["memo"].hits == 1 and wider["gt_node_img"] is not first["gt_node_img"]
        assert len(wider["gt_node_img"]) >= len(first["gt_node_img"])
        model.encode(batch, compute_gt=False)  # no GT: a key of its own too
        assert batch["memo"].hits == 1
