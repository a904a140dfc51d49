"""The synthetic generator: determinism, the once-only cache, and real shifts between domains."""

from __future__ import annotations

import hashlib
import json
from dataclasses import replace

import cv2
import numpy as np
import pytest

from oca_bench.data.frames import FORMATS, list_sequences, read_sequence
from oca_bench.data.synthetic import cache, generator
from oca_bench.data.synthetic.domains import DOMAINS
from oca_bench.data.synthetic.generator import generate, generator_identity
from oca_bench.data.synthetic.paint import plain_paint
from oca_bench.data.synthetic.scenes import GROUPS, Scene
from oca_bench.data.synthetic.writers import WRITERS


def tree_hash(root):
    h = hashlib.sha256()
    for p in sorted(root.rglob("*")):
        if p.is_file():
            h.update(str(p.relative_to(root)).encode())
            h.update(p.read_bytes())
    return h.hexdigest()


def test_generate_is_deterministic_per_seed(tmp_path):
    kw = dict(scenes=1, frames=4, image_hw=(24, 32), sequences_per_scene=1)
    generate(tmp_path / "a", "rgbd_v2", seed=5, **kw)
    generate(tmp_path / "b", "rgbd_v2", seed=5, **kw)
    generate(tmp_path / "c", "rgbd_v2", seed=6, **kw)
    assert tree_hash(tmp_path / "a") == tree_hash(tmp_path / "b")
    assert tree_hash(tmp_path / "a") != tree_hash(tmp_path / "c")


def test_scenes_written_by_two_processes_are_the_same_files(tmp_path):
    """``processes=2``: scene 0 here, scene 1 in a spawned process; the same tree (names and
    bytes) as one process writes, and the same summary."""
    kw = dict(scenes=2, frames=3, image_hw=(24, 32), sequences_per_scene=2, seed=3)
    one = generate(tmp_path / "one", "seven_scenes", **kw)
    two = generate(tmp_path / "two", "seven_scenes", processes=2, **kw)
    assert tree_hash(tmp_path / "one") == tree_hash(tmp_path / "two")
    assert (
        one["sequences"]
        == two["sequences"]
        == ["scene00/seq-01", "scene00/seq-02", "scene01/seq-01", "scene01/seq-02"]
    )


def test_ensure_synthetic_once_then_regenerates_on_new_parameters(tmp_path, monkeypatch):
    root = tmp_path / "ds"
    kw = dict(
        domain="tum_like", scenes=1, frames=3, seed=0, image_hw=(24, 32), sequences_per_scene=1
    )
    calls = []
    real = generator.generate
    monkeypatch.setattr(generator, "generate", lambda *a, **k: calls.append(a) or real(*a, **k))
    assert cache.ensure_synthetic(root, "tum", **kw) == root
    marker = json.loads((root / cache.MARKER).read_text())
    assert marker["params"]["frames"] == 3 and marker["params"]["format"] == "tum"
    assert len(calls) == 1 and calls[0][0] != root  # generated elsewhere, renamed into place
    cache.ensure_synthetic(root, "tum", **kw)
    assert len(calls) == 1
    cache.ensure_synthetic(root, "tum", **{**kw, "frames": 5})
    assert len(calls) == 2
    (seq,) = list_sequences("tum", root)
    assert len(read_sequence("tum", root, seq, on_bad_frame="raise")) == 5
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []


def test_every_raw_format_has_one_writer():
    assert tuple(WRITERS) == FORMATS


def test_unknown_domain_and_format():
    with pytest.raises(ValueError, match="unknown synthetic domain"):
        generate("/nonexistent", "tum", domain="mars")
    with pytest.raises(ValueError, match="unknown raw format"):
        generate("/nonexistent", "kitti")


FAST = cv2.FastFeatureDetector_create(threshold=20)


def _stats(tmp_path, domain):
    root = tmp_path / domain
    generate(
        root,
        "seven_scenes",
        domain=domain,
        scenes=2,
        frames=6,
        seed=1,
        image_hw=(60, 80),
        sequences_per_scene=1,
    )
    grad, valid = [], []
    for seq in list_sequences("seven_scenes", root):
        for f in read_sequence("seven_scenes", root, seq, on_bad_frame="raise"):
            grey = cv2.cvtColor(f.rgb, cv2.COLOR_RGB2GRAY)
            grad.append(len(FAST.detect(grey, None)))  # corners: what local features feed on
            valid.append((f.depth_m > 0).mean())
    return float(np.mean(grad)), float(np.mean(valid)), f.K[0, 0]


def test_domains_differ(tmp_path):
    src = _stats(tmp_path, "seven_scenes_like")
    flat = _stats(tmp_path, "textureless")
    v2 = _stats(tmp_path, "rgbd_v2_like")
    tum = _stats(tmp_path, "tum_like")
    assert flat[0] < 0.5 * src[0], (flat, src)  # texture makes most of the corners
    assert v2[1] < src[1] - 0.15  # sparser depth
    assert src[1] > 0.85
    assert tum[2] < src[2]  # wider field of view (525 vs 585 px at 640)


def test_source_walls_carry_relief_at_every_height():
    """The source's walls are not bare planes: boxes stand out of every wall, low and high."""
    scene = Scene(DOMAINS["seven_scenes_like"], np.random.default_rng(0))
    walls = {w for w, *_ in scene.relief}
    z = np.array([zc for _, _, zc, _ in scene.relief])
    depth = np.array([d for *_, d in scene.relief])
    assert walls == {0, 1, 2, 3}
    assert len(scene.relief) >= 4 * 24
    assert z.min() < 0.6 and z.max() > 1.8  # below and above the camera's height (~1.45 m)
    assert (depth >= 0.02).all() and (depth <= 0.3).all()
    assert (depth < 0.1).mean() > 0.3  # many small boxes: structure at the cm scale
    plain = replace(DOMAINS["seven_scenes_like"], n_relief=(0, 0), panel_prob=0.0)
    bare = Scene(plain, np.random.default_rng(0))
    assert bare.relief == []
    # panel-clad walls: many more objects than textures (panels share their wall's few)
    assert len(scene.objects) > len(bare.objects) + 200
    assert len(scene.objects) - len(scene.atlas) > 50  # shared textures stored once
    assert scene.tex_of.max() == len(scene.atlas) - 1


def test_textureless_is_the_sources_twin_repainted(tmp_path):
    """Same seed and sizes: the textureless domain's poses and depth maps are the source's,
    its colours plain (walls, and what is fixed to them, one paint)."""
    kw = dict(scenes=1, frames=3, seed=2, image_hw=(24, 32), sequences_per_scene=1)
    frames = {}
    for domain in ("seven_scenes_like", "textureless"):
        generate(tmp_path / domain, "seven_scenes", domain=domain, **kw)
        (seq,) = list_sequences("seven_scenes", tmp_path / domain)
        frames[domain] = read_sequence("seven_scenes", tmp_path / domain, seq, on_bad_frame="raise")
    for a, b in zip(frames["seven_scenes_like"], frames["textureless"], strict=True):
        assert np.array_equal(a.depth_m, b.depth_m) and np.allclose(a.T_world_cam, b.T_world_cam)
        assert not np.array_equal(a.rgb, b.rgb)
    dom = DOMAINS["textureless"]
    scene = Scene(DOMAINS["seven_scenes_like"], np.random.default_rng(0))
    n_textures = len(scene.atlas)
    plain_paint(scene, dom, np.random.default_rng(1))
    assert scene.dom is dom and len(scene.atlas) < n_textures
    walls = [i for g in ("panels", "relief", "posters") for i in scene.groups[g]]
    assert len(walls) > 100 and {scene.tex_of[i] for i in [*walls, 1, 2, 3, 4, 5]} == {
        scene.tex_of[2]
    }
    assert scene.tex_of[0] != scene.tex_of[2]  # the floor
    spread = scene.atlas.reshape(len(scene.atlas), -1, 3).std(1).max()
    assert spread < 0.003  # no albedo texture, only a faint texel noise
    # the groups partition the objects, in the placers' order
    ranges = [scene.groups[g] for g in GROUPS]
    assert [i for r in ranges for i in r] == list(range(len(scene.objects)))


def test_generator_identity_of_the_twin_names_the_source():
    src = generator_identity("seven_scenes_like")
    assert set(src) == {"version", "domain_params"}  # unchanged for the untwinned domains
    twin = generator_identity("textureless")
    assert twin["twin_params"] == src["domain_params"]
    assert twin["domain_params"]["extra"]["twin_of"] == "seven_scenes_like"
