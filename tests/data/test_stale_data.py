"""Data that changes under a run, or that should not be trusted (issue 23, items 4, 11, 12, 14
and 16): the fingerprint sees same-length edits with the mtime put back and survives symlink
loops; a run reading a pair index keeps it while another run rebuilds; a 2D3D-MATR cloud with
nan is a counted skip; a planted pickle never runs."""

from __future__ import annotations

import json
import logging
import os
import pickle
import shutil
import subprocess
import sys
import textwrap
import threading
from collections import OrderedDict
from pathlib import Path

import cv2
import numpy as np
import pytest
from test_pairs import PARAMS  # the same small pair settings

from oca_bench.data import fingerprint as fp_mod
from oca_bench.data import pairs as pairs_mod
from oca_bench.data.build import build_pair_datasets
from oca_bench.data.errors import DatasetError, NonFiniteError, SkipCounter, UnsafePickleError
from oca_bench.data.fingerprint import fingerprint
from oca_bench.data.formats.matr_pkl import read_records
from oca_bench.data.pairs import PairParams, build_pair_index


def edit_pose_in_place(pose: Path, dx: float = 2.0) -> None:
    """Moves the camera of a 7-Scenes pose file by ``dx`` metres in x with the file's length
    and mtime unchanged (a same-length edit, then ``touch -d`` back)."""
    st = pose.stat()
    rows = [line.split() for line in pose.read_text().splitlines()]
    old = rows[0][3]
    new = f"{float(old) + dx:.{max(1, len(old.split('.')[-1]))}f}"
    new = new[: len(old)].ljust(len(old), "0")
    assert new != old
    text = pose.read_text().replace(old, new, 1)
    assert len(text) == st.st_size
    pose.write_text(text)
    os.utime(pose, ns=(st.st_atime_ns, st.st_mtime_ns))
    after = pose.stat()
    assert (after.st_size, after.st_mtime_ns) == (st.st_size, st.st_mtime_ns)


def touch(path: Path) -> None:
    """Moves ``path``'s mtime one second on."""
    st = path.stat()
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))


@pytest.fixture
def root(tiny_datasets, tmp_path) -> Path:
    out = tmp_path / "data"
    shutil.copytree(tiny_datasets["seven_scenes"], out)
    return out


# ----------------------------------------------------------------------------- item 4


def test_same_length_pose_edit_with_mtime_restored_rebuilds_the_pair_index(root, tmp_path):
    cache = tmp_path / "cache"
    before = fingerprint(root)
    a = build_pair_index("seven_scenes", root, params=PairParams(**PARAMS), cache_dir=cache)
    pose = root / "scene00" / "seq-01" / "frame-000003.pose.txt"
    edit_pose_in_place(pose)
    after = fingerprint(root)
    assert after["sha256"] != before["sha256"] and after["files"] == before["files"]
    b = build_pair_index("seven_scenes", root, params=PairParams(**PARAMS), cache_dir=cache)
    assert b["key"] != a["key"] and b["dir"] != a["dir"]

    # the fragment that holds frame 3 is fused again with the moved camera
    def cloud(index, rec):
        return np.load(Path(index["dir"]) / "fragments" / rec["cloud_file"])

    old = {r["pair_id"]: r for r in a["records"]}
    changed = [
        r["pair_id"]
        for r in b["records"]
        if r["pair_id"] not in old
        or cloud(b, r).shape != cloud(a, old[r["pair_id"]]).shape
        or not np.array_equal(cloud(b, r), cloud(a, old[r["pair_id"]]))
    ]
    assert changed or len(b["records"]) != len(a["records"])


def test_same_length_pose_edit_changes_the_data_identity(root, tmp_path):
    """The identity that enters every stage and evaluation key of a run on this root follows
    the same edit (so its stages retrain and its cells re-evaluate)."""
    sys.path.insert(0, str(Path(__file__).parents[1]))
    from e2e_utils import FAST, compose_cfg, data_roles

    overrides = ["+experiment=standard", *FAST, "experiment.baselines=[matr]"]
    cfg = compose_cfg([*overrides, "data@source=seven_scenes", f"source.root={root}"])

    def identity() -> dict:
        return data_roles(cfg, tmp_path).identity("source")

    a = identity()
    edit_pose_in_place(root / "scene00" / "seq-01" / "frame-000003.pose.txt")
    b = identity()
    assert b["fingerprint"] != a["fingerprint"] and {**b, "fingerprint": 0} == {
        **a,
        "fingerprint": 0,
    }


def cached_hashes(data: Path, cache: Path) -> dict:
    """path -> cache entry of the fingerprint's sidecar for ``data`` ({} if none was written)."""
    sidecar = fp_mod.cache_file(data, cache)
    return json.loads(sidecar.read_text())["files"] if sidecar.is_file() else {}


def test_large_files_are_hashed_once_and_same_size_edits_seen(tmp_path, monkeypatch, caplog):
    """With a cache folder, large files' content enters through the sidecar: an unchanged file
    is not read again, a same-size edit with the mtime put back is seen (its ctime moved)."""
    data = tmp_path / "big"
    data.mkdir()
    image = data / "frame-000000.depth.png"
    image.write_bytes(bytes(range(256)) * 400)  # 100 KiB: a large file
    (data / "frame-000000.pose.txt").write_text("1 0 0 0\n")
    cache = tmp_path / "cache"
    no_cache = fingerprint(data)
    assert no_cache["content"] == "small"
    # a file changed a moment ago is hashed but not cached (the racy-git rule)
    first = fingerprint(data, cache)
    assert first["content"] == "all" and first["sha256"] != no_cache["sha256"]
    assert cached_hashes(data, cache) == {}
    monkeypatch.setattr(fp_mod, "RACY_S", 0.0)  # as if the files were older
    assert fingerprint(data, cache)["sha256"] == first["sha256"]
    assert list(cached_hashes(data, cache)) == ["frame-000000.depth.png"]
    with caplog.at_level(logging.INFO, logger="oca_bench.data"):
        again = fingerprint(data, cache)
    assert again == first and "hashed" not in caplog.text  # read from the sidecar
    st = image.stat()
    raw = bytearray(image.read_bytes())
    raw[5000] ^= 0xFF
    image.write_bytes(bytes(raw))
    os.utime(image, ns=(st.st_atime_ns, st.st_mtime_ns))
    assert (image.stat().st_size, image.stat().st_mtime_ns) == (st.st_size, st.st_mtime_ns)
    assert fingerprint(data, cache)["sha256"] != first["sha256"]
    assert fingerprint(data)["sha256"] == no_cache["sha256"]  # without a cache: size + mtime


# ----------------------------------------------------------------------------- item 12


def _fingerprint_within(root: Path, seconds: float) -> dict:
    """fingerprint(root) run in a thread; fails the test if it is not done in ``seconds``."""
    out: dict = {}
    t = threading.Thread(target=lambda: out.update(fingerprint(root)), daemon=True)
    t.start()
    t.join(seconds)
    assert not t.is_alive(), f"fingerprint({root}) still walking after {seconds} s"
    return out


def test_symlink_loops_are_skipped_counted_and_logged(tmp_path, caplog):
    data = tmp_path / "loops"
    (data / "seq-01").mkdir(parents=True)
    (data / "seq-01" / "frame-000000.pose.txt").write_text("1 0 0 0\n")
    (data / "seq-01" / "frame-000001.pose.txt").write_text("1 0 0 1\n")
    plain = _fingerprint_within(data, 20)
    os.symlink(".", data / "a")  # two self-symlinks in the data root
    os.symlink(data, data / "b")
    os.symlink("self", data / "seq-01" / "self")  # a link to itself
    with caplog.at_level(logging.INFO, logger="oca_bench.data"):
        looped = _fingerprint_within(data, 20)
    assert looped["files"] == 2 and looped["symlinks_skipped"] == 3
    assert "symlink loop" in caplog.text and "a -> ." in caplog.text
    assert looped["sha256"] != plain["sha256"]  # the links are part of the layout
    # a second name for a folder is entered once; removing it changes the fingerprint
    os.symlink("seq-01", data / "seq-02")
    aliased = _fingerprint_within(data, 20)
    assert aliased["files"] == 2 and aliased["symlinks_skipped"] == 4
    assert aliased["sha256"] != looped["sha256"]
    (data / "seq-02").unlink()
    assert _fingerprint_within(data, 20)["sha256"] == looped["sha256"]


# ----------------------------------------------------------------------------- item 11

READER = textwrap.dedent(
    """
    import json, sys
    from pathlib import Path
    import numpy as np
    from oca_bench.data.pairs import PairParams, build_pair_index

    root, cache, params = sys.argv[1], sys.argv[2], json.loads(sys.argv[3])
    index = build_pair_index("seven_scenes", root, params=PairParams(**params), cache_dir=cache)
    print(json.dumps({"dir": index["dir"], "key": index["key"]}), flush=True)
    sys.stdin.readline()  # the other run rebuilds meanwhile
    frag = Path(index["dir"]) / "fragments"
    n = sum(len(np.load(frag / r["cloud_file"])) > 0 for r in index["records"])
    print(f"read {n} of {len(index['records'])}", flush=True)
    """
)


def test_a_rebuild_never_removes_the_index_another_process_reads(root, tmp_path):
    cache = tmp_path / "cache"
    reader = subprocess.Popen(
        [sys.executable, "-c", READER, str(root), str(cache), json.dumps(PARAMS)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        held = json.loads(reader.stdout.readline() or "{}")
        assert held, reader.stderr.read()
        touch(root / "scene00" / "seq-01" / "frame-000003.pose.txt")  # the data is touched
        new = build_pair_index("seven_scenes", root, params=PairParams(**PARAMS), cache_dir=cache)
        assert new["key"] != held["key"]
        assert os.path.isdir(held["dir"])  # kept: the first run still reads it
        out, err = reader.communicate("go\n", timeout=60)
    finally:
        reader.kill()
    assert reader.returncode == 0, err
    n = len(json.loads((Path(held["dir"]) / "index.json").read_text())["records"])
    assert out.strip() == f"read {n} of {n}"
    # once no process reads them, the next build removes the stale indexes
    pairs_mod.release_pair_indexes()
    touch(root / "scene00" / "seq-01" / "frame-000004.pose.txt")
    last = build_pair_index("seven_scenes", root, params=PairParams(**PARAMS), cache_dir=cache)
    assert os.path.isdir(last["dir"])
    assert not os.path.exists(held["dir"]) and not os.path.exists(new["dir"])


def test_an_incomplete_index_is_swapped_under_its_readers(root, tmp_path):
    """A same-key rebuild (a fragment went missing) puts the files back under the same paths."""
    cache = tmp_path / "cache"
    a = build_pair_index("seven_scenes", root, params=PairParams(**PARAMS), cache_dir=cache)
    frag = Path(a["dir"]) / "fragments" / a["records"][0]["cloud_file"]
    frag.unlink()
    b = build_pair_index("seven_scenes", root, params=PairParams(**PARAMS), cache_dir=cache)
    assert b["dir"] == a["dir"] and frag.is_file()
    assert not any(p.name.startswith(".tmp") for p in cache.iterdir())


# ----------------------------------------------------------------------------- items 14, 16


def matr_root(base: Path, clouds: list[np.ndarray], protocol: int = pickle.DEFAULT_PROTOCOL):
    """A 2D3D-MATR layout with one pair per cloud (48x64 frames), metadata in ``test-full.pkl``
    (and one-pair train / val files) as a list of dicts with numpy 4x4 poses."""
    rng = np.random.default_rng(0)
    scene = base / "data" / "chess" / "seq-01"
    scene.mkdir(parents=True)
    K = np.array([[60.0, 0, 32], [0, 60.0, 24], [0, 0, 1]])
    np.savetxt(base / "data" / "chess" / "camera-intrinsics.txt", K)
    entries = []
    for i, cloud in enumerate(clouds):
        cv2.imwrite(str(scene / f"color_{i:03d}.png"), rng.integers(0, 255, (48, 64, 3), np.uint8))
        depth = rng.integers(500, 3000, (48, 64)).astype(np.uint16)
        cv2.imwrite(str(scene / f"depth_{i:03d}.png"), depth)
        np.save(scene / f"cloud_{i:03d}.npy", cloud)
        entries.append(
            OrderedDict(
                scene_name="chess",
                image_file=f"chess/seq-01/color_{i:03d}.png",
                depth_file=f"chess/seq-01/depth_{i:03d}.png",
                cloud_file=f"chess/seq-01/cloud_{i:03d}.npy",
                overlap=np.float64(0.8),
                cloud_to_image=np.eye(4),
            )
        )
    (base / "metadata").mkdir()
    for subset in ("train", "val", "test"):
        with open(base / "metadata" / f"{subset}-full.pkl", "wb") as f:
            pickle.dump(entries if subset == "test" else entries[:1], f, protocol=protocol)
    return base


def _clouds(n: int, nan_at: int | None = None) -> list[np.ndarray]:
    rng = np.random.default_rng(1)
    out = [rng.uniform(-1, 1, (200, 3)).astype(np.float32) + [0, 0, 2] for _ in range(n)]
    if nan_at is not None:
        out[nan_at][7, 1] = np.nan
    return out


def test_matr_cloud_with_nan_is_a_counted_skip(tmp_path, caplog):
    base = matr_root(tmp_path / "matr", _clouds(3, nan_at=1))
    skips = SkipCounter()
    with caplog.at_level(logging.WARNING, logger="oca_bench.data"):
        recs = read_records(base, "test", on_bad_frame="skip", skips=skips)
    assert [Path(r["cloud_file"]).name for r in recs] == ["cloud_000.npy", "cloud_002.npy"]
    assert skips.as_dict() == {"non_finite": 1}
    assert "cloud_001.npy" in caplog.text and "nan" in caplog.text
    # the run goes on: every kept pair loads
    ds = build_pair_datasets(
        "matr_pkl", base, image_hw=(48, 64), max_points=128, cache_dir=tmp_path / "unused"
    )
    assert len(ds["test"]) == 2 and dict(ds["test"].skips) == {"non_finite": 1}
    for i in range(len(ds["test"])):
        assert np.isfinite(ds["test"][i]["points"]).all()
    with pytest.raises(NonFiniteError, match="cloud_001.npy: point cloud holds 1 nan/inf") as e:
        read_records(base, "test", on_bad_frame="raise")
    assert isinstance(e.value, DatasetError)


class Planted:
    """What a malicious dataset could pickle: unpickling it runs a shell command."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


@pytest.mark.parametrize("on_bad_frame", ["skip", "raise"])
def test_planted_pickle_is_refused_and_never_runs(tmp_path, on_bad_frame):
    base = matr_root(tmp_path / "matr", _clouds(1))
    marker = tmp_path / "X"
    with open(base / "metadata" / "test-full.pkl", "wb") as f:
        pickle.dump([Planted(marker)], f)
    with pytest.raises(UnsafePickleError, match=r"test-full\.pkl: refused .*(posix|os)\.system"):
        read_records(base, "test", on_bad_frame=on_bad_frame, skips=SkipCounter())
    assert not marker.exists()


@pytest.mark.parametrize("protocol", [0, 2, 4, 5])
def test_matr_metadata_loads_under_every_protocol(tmp_path, protocol):
    """2D3D-MATR's metadata shape (dicts of str, numpy floats and 4x4 arrays) still loads."""
    base = matr_root(tmp_path / "matr", _clouds(2), protocol=protocol)
    recs = read_records(base, "test", on_bad_frame="raise")
    assert len(recs) == 2 and recs[0]["T_cam_cloud"] == np.eye(4).tolist()
    assert recs[0]["overlap"] == 0.8
