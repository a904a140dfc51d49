"""The stage cache's file layout: ``model.pt`` holds the state dict's tensors as views of one
buffer per dtype (``stage_cache.packed``), loads as the plain dict of tensors the checkpoint card
names, with the same weights hash, and files of the earlier layout (one storage per tensor) still
load."""

import torch

from oca_bench.run.stage_cache import StageCache, packed
from oca_bench.util.determinism import state_dict_sha256


def _state() -> dict:
    g = torch.Generator().manual_seed(0)
    net = torch.nn.Sequential(
        torch.nn.Conv2d(3, 4, 3), torch.nn.BatchNorm2d(4), torch.nn.Flatten(), torch.nn.Linear(4, 2)
    )
    for p in net.parameters():
        p.data.copy_(torch.randn(p.shape, generator=g))
    sd = net.state_dict()  # float weights, float running stats, an int64 counter
    sd["mask"] = torch.rand(5, generator=g) > 0.5  # a bool buffer
    sd["empty"] = torch.zeros(0, 3)
    sd["scalar"] = torch.tensor(2.5)
    sd["strided"] = torch.randn(4, 6, generator=g)[:, ::2]  # not contiguous
    return sd


def test_packed_keeps_names_order_shapes_dtypes_and_values():
    sd = _state()
    out = packed(sd)
    assert list(out) == list(sd)
    for name, t in sd.items():
        assert out[name].dtype == t.dtype and out[name].shape == t.shape, name
        assert torch.equal(out[name], t), name
    assert state_dict_sha256(out) == state_dict_sha256(sd)
    # one storage per dtype
    storages = {}
    for t in out.values():
        storages.setdefault(t.dtype, set()).add(t.untyped_storage().data_ptr())
    assert all(len(s) == 1 for s in storages.values()), storages
    assert {torch.float32, torch.int64, torch.bool} <= set(storages)
    # the views do not alias the source: writing the source leaves the packed copy
    sd["0.weight"].add_(1.0)
    assert not torch.equal(out["0.weight"], sd["0.weight"])


def test_saved_stage_loads_as_plain_tensors_and_old_files_still_load(tmp_path):
    sd = _state()
    cache = StageCache(tmp_path)
    cache.save("k", sd, {"weights_sha256": state_dict_sha256(sd)})
    cache.verify("k")  # checksum, plain tensors, the weights its meta names
    # what the checkpoint card tells a user to run
    plain = torch.load(cache.ckpt("k"), map_location="cpu", weights_only=True)["state_dict"]
    assert list(plain) == list(sd)
    assert all(torch.equal(plain[n], sd[n]) for n in sd)
    # a file of the earlier layout (one storage per tensor), e.g. a cache from before
    torch.save({"state_dict": sd, "meta": {}}, cache.ckpt("k"))
    old = cache.load("k")["state_dict"]
    assert all(torch.equal(old[n], sd[n]) for n in sd)
