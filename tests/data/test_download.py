"""`python -m oca_bench.data.download`: against a real local HTTP server (127.0.0.1, Range
support switchable), serving tiny archives built here in each dataset's official layout; the
result is read back with our own readers. Nothing leaves the machine."""

from __future__ import annotations

import hashlib
import io
import os
import re
import shutil
import tarfile
import tempfile
import threading
import zipfile
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from urllib.parse import unquote, urlsplit

import numpy as np
import pytest
from conftest import random_frames

from oca_bench.data import download, frames
from oca_bench.data.download import (
    ChecksumError,
    DownloadError,
    ManualDownloadError,
    UnsafeArchiveError,
    download_dataset,
    main,
)
from oca_bench.data.formats import rgbd_v2, seven_scenes, tum

TUM_SEQ = "rgbd_dataset_freiburg1_desk"
K_TUM = (525.0, 525.0, 319.5, 239.5)
K_V2 = (570.3, 570.3, 320.0, 240.0)


# ----------------------------------------------------------------------------- HTTP server


class RangeServer(ThreadingHTTPServer):
    """Serves files under ``root``; logs ``(path, Range header, status)`` per request.
    ``ignore_range`` answers every GET with 200 and the whole file; ``cut_once[path] = n`` sends
    only the first n body bytes of the next response for ``path`` and drops the connection;
    ``html[path] = (content type, body)`` answers ``path`` with that page (a login wall)."""

    daemon_threads = True

    def __init__(self, root: Path):
        super().__init__(("127.0.0.1", 0), RangeHandler)
        self.root = root
        self.requests: list[tuple[str, str | None, int]] = []
        self.ignore_range = False
        self.cut_once: dict[str, int] = {}
        self.html: dict[str, tuple[str, bytes]] = {}

    def url(self, prefix: str) -> str:
        return f"http://127.0.0.1:{self.server_address[1]}/{prefix}"


class RangeHandler(BaseHTTPRequestHandler):
    server: RangeServer

    def do_GET(self):
        path = unquote(urlsplit(self.path).path)
        rng = self.headers.get("Range")
        file = self.server.root / path.lstrip("/")
        if path in self.server.html:
            ctype, page = self.server.html[path]
            self.server.requests.append((path, rng, 200))
            self.send_response(200)
            self.send_header("Content-Type", ctype)
            self.send_header("Content-Length", str(len(page)))
            self.end_headers()
            self.wfile.write(page)
            return
        if not file.is_file():
            self.server.requests.append((path, rng, 404))
            self.send_error(404, "Not Found")
            return
        data = file.read_bytes()
        start, status = 0, 200
        if rng and not self.server.ignore_range:
            start = int(re.fullmatch(r"bytes=(\d+)-", rng).group(1))
            if start >= len(data):
                self.server.requests.append((path, rng, 416))
                self.send_response(416)
                self.send_header("Content-Range", f"bytes */{len(data)}")
                self.send_header("Content-Length", "0")
                self.end_headers()
                return
            status = 206
        self.server.requests.append((path, rng, status))
        body = data[start:]
        self.send_response(status)
        if status == 206:
            self.send_header("Content-Range", f"bytes {start}-{len(data) - 1}/{len(data)}")
        self.send_header("Content-Length", str(len(body)))
        self.end_headers()
        cut = self.server.cut_once.pop(path, None)
        self.wfile.write(body if cut is None else body[:cut])
        self.close_connection = True

    def log_message(self, format, *args):  # quiet
        pass


# ----------------------------------------------------------------------------- archives


def _zip(path: Path, members: dict[str, bytes | Path], deflate: bool = False) -> None:
    """A zip of ``members`` (stored, or deflated with ``deflate``)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with zipfile.ZipFile(path, "w") as zf:
        for name, data in members.items():
            zf.writestr(
                zipfile.ZipInfo(name),
                data.read_bytes() if isinstance(data, Path) else data,
                zipfile.ZIP_DEFLATED if deflate else zipfile.ZIP_STORED,
            )


def _tgz(path: Path, members: dict[str, bytes | Path]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with tarfile.open(path, "w:gz") as tf:
        for name, data in members.items():
            raw = data.read_bytes() if isinstance(data, Path) else data
            info = tarfile.TarInfo(name)
            info.size = len(raw)
            tf.addfile(info, io.BytesIO(raw))


def _files(folder: Path, prefix: str) -> dict[str, Path]:
    """Files under ``folder`` as ``{prefix/relative path: path}``."""
    return {
        f"{prefix}/{p.relative_to(folder).as_posix()}": p
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


def _seven_scenes_zip(src: Path, scene: str, out: Path, bad_seq: str | None = None) -> None:
    """The official layout: ``<scene>/seq-XX.zip`` (each holding ``seq-XX/...``) + splits."""
    members: dict[str, bytes | Path] = {}
    for seq in sorted(p for p in (src / scene).iterdir() if p.is_dir()):
        buf = io.BytesIO()
        with zipfile.ZipFile(buf, "w") as zf:
            for name, p in _files(seq, seq.name).items():
                zf.write(p, name)
        members[f"{scene}/{seq.name}.zip"] = b"not a zip" if seq.name == bad_seq else buf.getvalue()
    for split in ("TrainSplit.txt", "TestSplit.txt"):
        members[f"{scene}/{split}"] = src / scene / split
    _zip(out, members)


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    """Source datasets written by our writers (``src/<fmt>``) and the archives built from them
    in the official layouts (``www/...``)."""
    base = tmp_path_factory.mktemp("download")
    src, www = base / "src", base / "www"
    # 7-Scenes: chess with two sequences, heads with a corrupt nested zip
    for folder, scene in (("7s", "chess"), ("7s-bad", "heads")):
        seven_scenes.write_sequence(src / folder, f"{scene}/seq-01", random_frames(2, seed=1))
        seven_scenes.write_sequence(src / folder, f"{scene}/seq-02", random_frames(3, seed=2))
        seven_scenes.write_split(src / folder, scene, [1], [2])
    _seven_scenes_zip(src / "7s", "chess", www / "7scenes" / "chess.zip")
    _seven_scenes_zip(src / "7s-bad", "heads", www / "7scenes" / "heads.zip", bad_seq="seq-02")
    # TUM: one fr1 sequence as <sequence>.tgz under freiburg1/
    times = 100.0 + np.arange(3) / 30.0
    tum.write_sequence(src / "tum", TUM_SEQ, random_frames(3, K640=K_TUM, seed=3), times)
    _tgz(www / "tum" / "freiburg1" / f"{TUM_SEQ}.tgz", _files(src / "tum" / TUM_SEQ, TUM_SEQ))
    # RGB-D Scenes v2: two scenes in the two whole-dataset zips, top folder rgbd-scenes-v2/
    for i, scene in enumerate(("scene_01", "scene_02")):
        rgbd_v2.write_sequence(src / "v2", scene, random_frames(2 + i, K640=K_V2, seed=4 + i))
        (src / "v2" / "pc" / f"0{i + 1}.ply").write_bytes(b"ply\n")
        (src / "v2" / "pc" / f"0{i + 1}.label").write_bytes(b"0\n")
    _zip(www / "v2" / "rgbd-scenes-v2_imgs.zip", _files(src / "v2" / "imgs", "rgbd-scenes-v2/imgs"))
    _zip(www / "v2" / "rgbd-scenes-v2_pc.zip", _files(src / "v2" / "pc", "rgbd-scenes-v2/pc"))
    return {"src": src, "www": www}


@pytest.fixture
def server(site):
    srv = RangeServer(site["www"])
    thread = threading.Thread(target=srv.serve_forever, args=(0.01,), daemon=True)
    thread.start()
    yield srv
    srv.shutdown()
    srv.server_close()


def assert_same_dataset(fmt: str, got: Path, want: Path) -> None:
    """Our reader sees the same sequences, frames and poses in both roots."""
    seqs = frames.list_sequences(fmt, want)
    assert frames.list_sequences(fmt, got) == seqs and seqs
    for seq in seqs:
        a = list(frames.iter_frames(frames.index_sequence(fmt, got, seq, "raise"), "raise"))
        b = list(frames.iter_frames(frames.index_sequence(fmt, want, seq, "raise"), "raise"))
        assert len(a) == len(b) > 0
        for (_, fa), (_, fb) in zip(a, b):
            assert fa.frame_id == fb.frame_id
            np.testing.assert_array_equal(fa.rgb, fb.rgb)
            np.testing.assert_array_equal(fa.depth_m, fb.depth_m)
            np.testing.assert_allclose(fa.T_world_cam, fb.T_world_cam)
            np.testing.assert_allclose(fa.K, fb.K)


def leftovers(root: Path) -> list[str]:
    """What is left in ``<root>/.downloads`` besides the done markers."""
    return sorted(p.name for p in (root / ".downloads").iterdir() if p.suffix != ".done")


# ----------------------------------------------------------------------------- round trips


def test_seven_scenes_round_trip(site, server, tmp_path):
    root = tmp_path / "7s"
    out = download_dataset("seven_scenes", root, ["chess"], base_url=server.url("7scenes"))
    assert out == [root / "chess"]
    assert_same_dataset("seven_scenes", root, site["src"] / "7s")
    assert seven_scenes.official_split(root) == {"chess/seq-01": "train", "chess/seq-02": "test"}
    assert not list((root / "chess").glob("*.zip"))  # nested zips unpacked and removed
    truth = random_frames(3, seed=2)
    got = frames.read_sequence("seven_scenes", root, "chess/seq-02", "raise")
    for f, t in zip(got, truth):
        np.testing.assert_allclose(f.T_world_cam, t.T_world_cam, atol=1e-9)
    assert leftovers(root) == []  # archive deleted, no staging folder left
    assert (root / ".downloads" / "seven_scenes-chess.done").is_file()


def test_tum_round_trip(site, server, tmp_path):
    root = tmp_path / "tum"
    argv = ["tum", "--scenes", TUM_SEQ, "--root", str(root), "--base-url", server.url("tum")]
    assert main(argv) == 0
    assert [r[0] for r in server.requests] == [f"/tum/freiburg1/{TUM_SEQ}.tgz"]
    assert_same_dataset("tum", root, site["src"] / "tum")


def test_rgbd_v2_round_trip_fetches_each_archive_once(site, server, tmp_path):
    root = tmp_path / "v2"
    out = download_dataset("rgbd_v2", root, ["scene_01", "scene_02"], base_url=server.url("v2"))
    assert out == [root / "imgs" / "scene_01", root / "imgs" / "scene_02"]
    assert sorted(r[0] for r in server.requests) == [
        "/v2/rgbd-scenes-v2_imgs.zip",
        "/v2/rgbd-scenes-v2_pc.zip",
    ]
    assert_same_dataset("rgbd_v2", root, site["src"] / "v2")
    assert sorted(p.name for p in (root / "pc").iterdir()) == sorted(
        p.name for p in (site["src"] / "v2" / "pc").iterdir()
    )
    assert not (root / "rgbd-scenes-v2").exists() and leftovers(root) == []


def test_second_run_downloads_nothing(server, tmp_path):
    root = tmp_path / "v2"
    for _ in range(2):
        download_dataset("rgbd_v2", root, ["scene_01"], base_url=server.url("v2"))
    assert len(server.requests) == 2  # the two archives, once
    # a kept archive is not fetched again when the scene has to be unpacked again
    root = tmp_path / "7s"
    url = server.url("7scenes")
    download_dataset("seven_scenes", root, ["chess"], base_url=url, keep_archives=True)
    (root / ".downloads" / "seven_scenes-chess.done").unlink()
    n = len(server.requests)
    download_dataset("seven_scenes", root, ["chess"], base_url=url, keep_archives=True)
    assert len(server.requests) == n
    assert (root / ".downloads" / "chess.zip").is_file()
    assert frames.list_sequences("seven_scenes", root) == ["chess/seq-01", "chess/seq-02"]


# ----------------------------------------------------------------------------- resume


def test_interrupted_download_resumes_with_range(site, server, tmp_path):
    root, url = tmp_path / "7s", server.url("7scenes")
    server.cut_once["/7scenes/chess.zip"] = 1000
    with pytest.raises(DownloadError, match=r"chess\.zip: download interrupted .*run again"):
        download_dataset("seven_scenes", root, ["chess"], base_url=url, retries=0)
    part = root / ".downloads" / "chess.zip.part"
    assert part.stat().st_size == 1000 and not (root / "chess").exists()
    download_dataset("seven_scenes", root, ["chess"], base_url=url, retries=0)
    assert server.requests == [
        ("/7scenes/chess.zip", None, 200),
        ("/7scenes/chess.zip", "bytes=1000-", 206),
    ]
    assert_same_dataset("seven_scenes", root, site["src"] / "7s")


def test_dropped_connection_is_resumed_within_a_run(server, tmp_path):
    root = tmp_path / "7s"
    server.cut_once["/7scenes/chess.zip"] = 777
    download_dataset("seven_scenes", root, ["chess"], base_url=server.url("7scenes"))
    assert [r[1:] for r in server.requests] == [(None, 200), ("bytes=777-", 206)]
    assert frames.list_sequences("seven_scenes", root) == ["chess/seq-01", "chess/seq-02"]


def test_server_ignoring_range_restarts_the_file(site, server, tmp_path):
    root = tmp_path / "7s"
    part = root / ".downloads" / "chess.zip.part"
    part.parent.mkdir(parents=True)
    part.write_bytes(b"x" * 1000)  # garbage: appending to it would corrupt the archive
    server.ignore_range = True
    download_dataset("seven_scenes", root, ["chess"], base_url=server.url("7scenes"))
    assert server.requests == [("/7scenes/chess.zip", "bytes=1000-", 200)]
    assert_same_dataset("seven_scenes", root, site["src"] / "7s")


def test_complete_part_file_is_finished_without_refetching(site, server, tmp_path):
    root = tmp_path / "7s"
    part = root / ".downloads" / "chess.zip.part"
    part.parent.mkdir(parents=True)
    full = (site["www"] / "7scenes" / "chess.zip").read_bytes()
    part.write_bytes(full)
    download_dataset("seven_scenes", root, ["chess"], base_url=server.url("7scenes"))
    assert server.requests == [("/7scenes/chess.zip", f"bytes={len(full)}-", 416)]
    assert frames.list_sequences("seven_scenes", root) == ["chess/seq-01", "chess/seq-02"]


# ----------------------------------------------------------------------------- checksums


def test_checksum_mismatch_is_a_clear_error_and_the_file_is_moved_aside(site, server, tmp_path):
    root, url = tmp_path / "7s", server.url("7scenes")
    data = (site["www"] / "7scenes" / "chess.zip").read_bytes()
    wrong = "sha256:" + "0" * 64
    with pytest.raises(ChecksumError) as err:
        download_dataset(
            "seven_scenes", root, ["chess"], base_url=url, checksums={"chess.zip": wrong}
        )
    msg = str(err.value)
    assert "\n" not in msg and "chess.zip" in msg
    assert "0" * 64 in msg and hashlib.sha256(data).hexdigest() in msg
    downloads = root / ".downloads"
    assert (downloads / "chess.zip.bad").read_bytes() == data
    assert not (downloads / "chess.zip").exists() and not (root / "chess").exists()
    # the right digests (sha256 and md5) pass
    for good in (
        "sha256:" + hashlib.sha256(data).hexdigest(),
        "md5:" + hashlib.md5(data).hexdigest(),
    ):
        sub = tmp_path / good[:3]
        download_dataset(
            "seven_scenes", sub, ["chess"], base_url=url, checksums={"chess.zip": good}
        )
        assert frames.list_sequences("seven_scenes", sub) == ["chess/seq-01", "chess/seq-02"]


def test_a_present_archive_with_a_wrong_digest_is_not_reused(site, server, tmp_path):
    root, url = tmp_path / "7s", server.url("7scenes")
    data = (site["www"] / "7scenes" / "chess.zip").read_bytes()
    good = {"chess.zip": "md5:" + hashlib.md5(data).hexdigest()}
    stale = root / ".downloads" / "chess.zip"
    stale.parent.mkdir(parents=True)
    stale.write_bytes(b"stale")
    with pytest.raises(ChecksumError, match="chess.zip: checksum mismatch"):
        download_dataset("seven_scenes", root, ["chess"], base_url=url, checksums=good)
    assert server.requests == [] and (root / ".downloads" / "chess.zip.bad").is_file()
    download_dataset("seven_scenes", root, ["chess"], base_url=url, checksums=good)
    assert len(server.requests) == 1
    assert frames.list_sequences("seven_scenes", root) == ["chess/seq-01", "chess/seq-02"]


# ----------------------------------------------------------------------------- bad archives


def _evil_7s_outer(www: Path) -> None:
    _zip(www / "7scenes" / "fire.zip", {"fire/TrainSplit.txt": b"", "fire/../../escape.txt": b"x"})


def _evil_7s_inner(www: Path) -> None:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        zf.writestr(zipfile.ZipInfo("/abs/escape.txt"), b"x")
    _zip(www / "7scenes" / "office.zip", {"office/seq-01.zip": buf.getvalue()})


def _evil_tum(www: Path) -> None:
    seq = "rgbd_dataset_freiburg1_evil"
    _tgz(www / "tum" / "freiburg1" / f"{seq}.tgz", {f"{seq}/rgb.txt": b"", "../escape.txt": b"x"})


@pytest.mark.parametrize(
    "build, dataset, scene, archive, member",
    [
        (_evil_7s_outer, "seven_scenes", "fire", "fire.zip", "fire/../../escape.txt"),
        (
            _evil_7s_inner,
            "seven_scenes",
            "office",
            "office.zip:office/seq-01.zip",
            "/abs/escape.txt",
        ),
        (
            _evil_tum,
            "tum",
            "rgbd_dataset_freiburg1_evil",
            "rgbd_dataset_freiburg1_evil.tgz",
            "../escape.txt",
        ),
    ],
)
def test_path_traversal_member_is_rejected(
    server, tmp_path, build, dataset, scene, archive, member
):
    www = tmp_path / "www"
    build(www)
    server.root = www
    root = tmp_path / "data" / "root"
    prefix = "7scenes" if dataset == "seven_scenes" else "tum"
    with pytest.raises(UnsafeArchiveError) as err:
        download_dataset(dataset, root, [scene], base_url=server.url(prefix))
    msg = str(err.value)
    assert "\n" not in msg and msg.startswith(f"{archive}: unsafe member {member!r}")
    assert not list(tmp_path.rglob("escape.txt"))
    assert not (root / scene).exists() and not list((root / ".downloads").glob("unpack-*"))


def test_corrupt_nested_archive_leaves_no_half_scene(server, tmp_path):
    root, url = tmp_path / "7s", server.url("7scenes")
    with pytest.raises(DownloadError, match=r"heads\.zip:heads/seq-02\.zip: corrupt archive"):
        download_dataset("seven_scenes", root, ["heads"], base_url=url)
    assert not (root / "heads").exists()
    assert leftovers(root) == ["heads.zip.bad"]  # moved aside: the next run fetches it again
    assert not (root / ".downloads" / "seven_scenes-heads.done").exists()


def test_half_unpacked_scene_without_marker_is_completed(site, server, tmp_path, caplog):
    """As if a run died while moving the scene in: what is there is the archive's (left as it
    is), the rest is moved in, a file the archive does not hold is untouched, nothing is
    counted as kept."""
    root, src = tmp_path / "7s", site["src"] / "7s"
    (root / "chess").mkdir(parents=True)
    shutil.copytree(src / "chess" / "seq-01", root / "chess" / "seq-01")
    (root / "chess" / "seq-01" / "notes.txt").write_text("mine")
    download_dataset("seven_scenes", root, ["chess"], base_url=server.url("7scenes"))
    assert (root / "chess" / "seq-01" / "notes.txt").read_text() == "mine"
    (root / "chess" / "seq-01" / "notes.txt").unlink()
    assert_same_dataset("seven_scenes", root, src)
    assert leftovers(root) == [] and "kept" not in caplog.text
    marker = root / ".downloads" / "seven_scenes-chess.done"
    assert marker.read_text() == "chess\n"


# ----------------------------------------------------------------------------- CLI edge


def test_scannet_prints_terms_and_downloads_nothing(server, tmp_path, capsys):
    root = tmp_path / "scannet"
    assert main(["scannet", "--root", str(root)]) == 0
    out = capsys.readouterr().out
    for needle in ("Terms of Use", "scannet@googlegroups.com", "SensReader", "--export_poses"):
        assert needle in out
    assert f"{root}/scene0000_00" in out
    assert server.requests == [] and not root.exists()
    with pytest.raises(ManualDownloadError):
        download_dataset("scannet", root)


@pytest.mark.parametrize(
    "argv, bad, choice",
    [
        (["nope"], "'nope'", "seven_scenes"),
        (["seven_scenes", "--scenes", "kitchen"], "'kitchen'", "redkitchen"),
        (["rgbd_v2", "--scenes", "scene_15"], "'scene_15'", "scene_14"),
        (["tum", "--scenes", "desk"], "'desk'", "rgbd_dataset_freiburg[123]_<name>"),
    ],
)
def test_usage_errors_exit_2_with_one_line(tmp_path, capsys, argv, bad, choice):
    assert main([*argv, "--root", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and bad in err and choice in err
    assert not (tmp_path / "r").exists()


def test_http_error_is_one_line_naming_url_and_status(server, tmp_path, capsys):
    url = server.url("tum")
    argv = [
        "tum",
        "--scenes",
        "rgbd_dataset_freiburg2_xyz",
        "--root",
        str(tmp_path),
        "--base-url",
        url,
    ]
    assert main(argv) == 1
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert f"{url}/freiburg2/rgbd_dataset_freiburg2_xyz.tgz: HTTP 404" in err


def test_official_urls():
    assert download.archive_url("seven_scenes", "chess.zip") == (
        "http://download.microsoft.com/download/2/8/5/28564B23-0828-408F-8631-23B1EFF1DAC8/chess.zip"
    )
    info = download.DATASETS["tum"]
    (rel,) = info.archives("rgbd_dataset_freiburg3_long_office_household")
    assert download.archive_url("tum", rel) == (
        "https://cvg.cit.tum.de/rgbd/dataset/freiburg3/"
        "rgbd_dataset_freiburg3_long_office_household.tgz"
    )
    rels = download.DATASETS["rgbd_v2"].archives("scene_01")
    assert [download.archive_url("rgbd_v2", r, "http://mirror/x/") for r in rels] == [
        "http://mirror/x/rgbd-scenes-v2_imgs.zip",
        "http://mirror/x/rgbd-scenes-v2_pc.zip",
    ]


# ----------------------------------------------------------------------------- user files


def _tree(folder: Path) -> dict[str, bytes]:
    """Every file under ``folder`` as ``{relative path: content}``."""
    return {
        p.relative_to(folder).as_posix(): p.read_bytes() for p in folder.rglob("*") if p.is_file()
    }


def test_existing_scene_folder_keeps_the_users_files(site, server, tmp_path, capsys):
    """Issue 23 case 6: your own files in an existing scene folder are never deleted; a file
    the archive also holds, with other content, is kept as yours, counted in one line, and
    installed from the archive once you move it away."""
    root, src = tmp_path / "7s", site["src"] / "7s" / "chess"
    mine = {
        "chess/camera-intrinsics.txt": b"585 585 320 240\n",
        "chess/seq-01/my_annotations.json": b'{"chair": 3}\n',
        "chess/seq-01/frame-000000.pose.txt": b"my corrected pose\n",  # the archive has one too
    }
    for rel, data in mine.items():
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).write_bytes(data)
    argv = ["seven_scenes", "--scenes", "chess", "--root", str(root)]
    assert main([*argv, "--base-url", server.url("7scenes")]) == 0
    err = [line for line in capsys.readouterr().err.splitlines() if "kept" in line]
    assert len(err) == 1
    assert "kept 1 " in err[0] and "chess/seq-01/frame-000000.pose.txt" in err[0]
    got = _tree(root / "chess")
    for rel, data in mine.items():
        assert got[rel.removeprefix("chess/")] == data
    want = _tree(src)
    assert set(got) == set(want) | {"camera-intrinsics.txt", "seq-01/my_annotations.json"}
    installed = set(want) - {"seq-01/frame-000000.pose.txt"}
    assert {k: got[k] for k in installed} == {k: want[k] for k in installed}
    assert leftovers(root) == []
    # a later run leaves it all alone; moving the kept file away installs the archive's one
    n = len(server.requests)
    assert main([*argv, "--base-url", server.url("7scenes")]) == 0
    assert len(server.requests) == n and "kept" not in capsys.readouterr().err
    (root / "chess/seq-01/frame-000000.pose.txt").rename(tmp_path / "my_pose.txt")
    assert main([*argv, "--base-url", server.url("7scenes")]) == 0
    assert "kept" not in capsys.readouterr().err
    got = _tree(root / "chess")
    assert {k: got[k] for k in want} == want
    assert got["camera-intrinsics.txt"] == mine["chess/camera-intrinsics.txt"]
    assert got["seq-01/my_annotations.json"] == mine["chess/seq-01/my_annotations.json"]


def test_a_file_where_the_archive_has_a_folder_is_kept(server, tmp_path, caplog):
    root = tmp_path / "7s"
    (root / "chess").mkdir(parents=True)
    (root / "chess" / "seq-02").write_bytes(b"my file")
    download_dataset("seven_scenes", root, ["chess"], base_url=server.url("7scenes"))
    assert (root / "chess" / "seq-02").read_bytes() == b"my file"
    assert (root / "chess" / "seq-01" / "frame-000001.color.png").is_file()
    (line,) = [r.getMessage() for r in caplog.records if "kept" in r.getMessage()]
    assert "kept 1 " in line and "chess/seq-02" in line


def test_a_symlinked_scene_folder_on_another_disk_is_filled_not_replaced(site, server, tmp_path):
    """``<root>/chess`` a link to a folder on another file system: the link stays, the files are
    copied into its target (a rename cannot cross file systems), your file there untouched."""
    other = Path("/dev/shm")
    if not other.is_dir() or not os.access(other, os.W_OK):
        pytest.skip("no /dev/shm to stand for another disk")
    if other.stat().st_dev == tmp_path.stat().st_dev:
        pytest.skip("/dev/shm is on the same file system as tmp_path")
    target = Path(tempfile.mkdtemp(dir=other, prefix="oca-download-test-"))
    try:
        (target / "mine.txt").write_text("mine")
        root = tmp_path / "7s"
        root.mkdir()
        (root / "chess").symlink_to(target)
        download_dataset("seven_scenes", root, ["chess"], base_url=server.url("7scenes"))
        assert (root / "chess").is_symlink() and (target / "mine.txt").read_text() == "mine"
        (target / "mine.txt").unlink()
        assert_same_dataset("seven_scenes", root, site["src"] / "7s")
        assert not list(target.rglob("*.download")) and leftovers(root) == []
    finally:
        shutil.rmtree(target, ignore_errors=True)


# ----------------------------------------------------------------------------- size limits


def _seven_scenes_members(scene: str, extra: dict[str, bytes], seq: dict[str, bytes]) -> dict:
    """A valid 7-Scenes scene zip's members (splits, one seq-01.zip holding a frame and
    ``seq``) plus ``extra`` in the outer zip."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("seq-01/frame-000000.pose.txt", b"1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n")
        for name, data in seq.items():
            zf.writestr(name, data)
    return {
        f"{scene}/TrainSplit.txt": b"sequence1\n",
        f"{scene}/TestSplit.txt": b"sequence1\n",
        f"{scene}/seq-01.zip": buf.getvalue(),
        **extra,
    }


@pytest.mark.parametrize(
    "scene, nested, archive",
    [("fire", False, "fire.zip"), ("office", True, "office.zip:office/seq-01.zip")],
)
def test_zip_bomb_is_refused_before_unpacking(server, tmp_path, capsys, scene, nested, archive):
    """80 MiB of zeros deflate to ~80 kB: a small zip bomb, in the scene zip or in its nested
    seq-01.zip (which counts against the downloaded file's size)."""
    zeros = bytes(80 << 20)
    extra = {} if nested else {f"{scene}/big.bin": zeros}
    seq = {"seq-01/big.bin": zeros} if nested else {}
    www = tmp_path / "www"
    _zip(www / "7scenes" / f"{scene}.zip", _seven_scenes_members(scene, extra, seq), deflate=True)
    server.root = www
    root = tmp_path / "root"
    argv = ["seven_scenes", "--scenes", scene, "--root", str(root)]
    assert main([*argv, "--base-url", server.url("7scenes")]) == 1
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err.startswith(f"{download.PROG}: error: {archive}: declares ")
    assert "zip bomb" in err and "nothing unpacked" in err
    assert not (root / scene).exists() and leftovers(root) == [f"{scene}.zip"]  # kept
    assert sum(p.stat().st_size for p in root.rglob("*") if p.is_file()) < 1 << 20


def test_unpacked_size_cap_is_enforced_while_unpacking(server, tmp_path, capsys):
    """A tgz has no table of sizes up front: the cap holds while it streams (each member under
    it, their sum over it); what was written is thrown away, nothing of the sequence moved in."""
    seq = "rgbd_dataset_freiburg1_big"
    rng = np.random.default_rng(0)
    members = {f"{seq}/{n}.txt": b"" for n in ("rgb", "depth", "groundtruth")}
    members |= {f"{seq}/rgb/{i:03d}.png": rng.bytes(100_000) for i in range(30)}  # 3 MB
    www = tmp_path / "www"
    _tgz(www / "tum" / "freiburg1" / f"{seq}.tgz", members)
    server.root = www
    root = tmp_path / "root"
    argv = ["tum", "--scenes", seq, "--root", str(root), "--base-url", server.url("tum")]
    assert main([*argv, "--max-unpacked-gb", "0.001"]) == 1
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert f"error: {seq}.tgz: declares more than 1 MB unpacked (the --max-unpacked-gb" in err
    assert not (root / seq).exists() and leftovers(root) == [f"{seq}.tgz"]
    # with room for it the kept archive unpacks, without a second download
    assert main([*argv, "--max-unpacked-gb", "0.01"]) == 0
    assert len(list((root / seq / "rgb").iterdir())) == 30 and len(server.requests) == 1


def test_unpacked_size_cap_refuses_a_zip_from_its_declared_sizes(server, tmp_path):
    root = tmp_path / "7s"
    with pytest.raises(download.UnpackLimitError, match=r"^chess\.zip: declares more than 10 kB"):
        download_dataset(
            "seven_scenes", root, ["chess"], base_url=server.url("7scenes"), max_unpacked_gb=1e-5
        )
    assert not (root / "chess").exists() and leftovers(root) == ["chess.zip"]


def test_budget_counts_the_bytes_written():
    """The backstop behind the declared sizes: bytes actually written count too."""
    budget = download.UnpackBudget("a.zip", packed=1000, max_bytes=5000)
    budget.add("a.zip:b.zip", 4000)
    with pytest.raises(download.UnpackLimitError, match=r"^a\.zip:b\.zip: writes more than 5 kB"):
        budget.add("a.zip:b.zip", 1001)
    big = download.UnpackBudget("c.tgz", packed=10**6, max_bytes=10**12)
    big.add("c.tgz", download.RATIO_FLOOR)  # ratio 67 < 100: fine
    with pytest.raises(download.UnpackLimitError, match=r"^c\.tgz: writes 1.\d+ GB unpacked from"):
        big.add("c.tgz", 10**9)


@pytest.mark.parametrize("value", ["0", "-1", "abc", "nan"])
def test_max_unpacked_gb_must_be_positive(tmp_path, capsys, value):
    argv = ["tum", "--root", str(tmp_path / "r"), "--max-unpacked-gb", value]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "--max-unpacked-gb" in err and "> 0" in err
    assert not (tmp_path / "r").exists()


# ----------------------------------------------------------------------------- duplicates


@pytest.mark.parametrize(
    "members, member",
    [
        ([("fire/seq-02", b"a file"), ("fire/seq-02/", b"")], "fire/seq-02"),
        ([("fire/seq-02", b"a file"), ("fire/seq-02/x.txt", b"x")], "fire/seq-02/x.txt"),
        ([("fire/notes.txt", b"one"), ("fire/notes.txt", b"two")], "fire/notes.txt"),
    ],
)
def test_duplicate_member_is_a_one_line_error(server, tmp_path, capsys, members, member):
    www = tmp_path / "www"
    path = www / "7scenes" / "fire.zip"
    valid = _seven_scenes_members("fire", {}, {})
    path.parent.mkdir(parents=True)
    with pytest.warns(UserWarning) if members[0][0] == members[1][0] else _no_warning():
        with zipfile.ZipFile(path, "w") as zf:
            for name, data in [*valid.items(), *members]:
                zf.writestr(name, data)
    server.root = www
    root = tmp_path / "root"
    argv = ["seven_scenes", "--scenes", "fire", "--root", str(root)]
    assert main([*argv, "--base-url", server.url("7scenes")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith(f"{download.PROG}: error: fire.zip: duplicate member {member!r}")
    assert not any("Traceback" in line for line in err)
    assert not (root / "fire").exists() and not list((root / ".downloads").glob("unpack-*"))


def _no_warning():
    import contextlib

    return contextlib.nullcontext()


# ----------------------------------------------------------------------------- HTML answers


LOGIN = b"<!DOCTYPE html>\n<html><head><title>Sign in</title></head><body>login</body></html>\n"


@pytest.mark.parametrize("ctype", ["text/html; charset=utf-8", "application/octet-stream"])
def test_html_answer_is_named_and_never_saved(server, tmp_path, capsys, ctype):
    root, url = tmp_path / "7s", server.url("7scenes")
    server.html["/7scenes/chess.zip"] = (ctype, LOGIN)
    argv = ["seven_scenes", "--scenes", "chess", "--root", str(root), "--base-url", url]
    assert main(argv) == 1
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err.startswith(f"{download.PROG}: error: {url}/chess.zip: got an HTML page (")
    assert "not the archive" in err
    assert leftovers(root) == [] and not (root / "chess").exists()


def test_an_archive_mislabelled_as_html_is_taken_by_its_content(site, server, tmp_path):
    root = tmp_path / "7s"
    data = (site["www"] / "7scenes" / "chess.zip").read_bytes()
    server.html["/7scenes/chess.zip"] = ("text/html", data)
    download_dataset("seven_scenes", root, ["chess"], base_url=server.url("7scenes"))
    assert_same_dataset("seven_scenes", root, site["src"] / "7s")


def test_a_root_that_cannot_be_made_is_one_line(tmp_path, capsys):
    (tmp_path / "file").write_text("not a folder")
    argv = ["tum", "--scenes", TUM_SEQ, "--root", str(tmp_path / "file" / "root")]
    assert main([*argv, "--base-url", "http://127.0.0.1:9/"]) == 1
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and err.startswith(f"{download.PROG}: error: {tmp_path / 'file'}")


def test_html_answer_to_a_resume_leaves_the_part_file(site, server, tmp_path):
    root, url = tmp_path / "7s", server.url("7scenes")
    part = root / ".downloads" / "chess.zip.part"
    part.parent.mkdir(parents=True)
    head = (site["www"] / "7scenes" / "chess.zip").read_bytes()[:1000]
    part.write_bytes(head)
    server.html["/7scenes/chess.zip"] = ("text/html", LOGIN)
    with pytest.raises(DownloadError, match=r"chess\.zip: got an HTML page \(Content-Type"):
        download_dataset("seven_scenes", root, ["chess"], base_url=url)
    assert part.read_bytes() == head  # not truncated: the next run can still resume it
    del server.html["/7scenes/chess.zip"]
    download_dataset("seven_scenes", root, ["chess"], base_url=url)
    assert server.requests[-1] == ("/7scenes/chess.zip", "bytes=1000-", 206)
    assert frames.list_sequences("seven_scenes", root) == ["chess/seq-01", "chess/seq-02"]


@pytest.mark.parametrize(
    "saved, why",
    [(LOGIN, "an HTML page, not an archive"), (b"garbage" * 100, "corrupt archive")],
    ids=["html", "garbage"],
)
def test_a_bad_file_saved_as_the_archive_is_one_line(server, tmp_path, capsys, saved, why):
    """An HTML page saved as the archive (by an older version) is named as such; any other
    garbage is one line too (tarfile's ReadError spans several)."""
    root = tmp_path / "7s"
    (root / ".downloads").mkdir(parents=True)
    (root / ".downloads" / "chess.zip").write_bytes(saved)
    argv = ["seven_scenes", "--scenes", "chess", "--root", str(root)]
    assert main([*argv, "--base-url", server.url("7scenes")]) == 1
    err = capsys.readouterr().err.strip().splitlines()[-1]  # after the log lines
    assert err.startswith(f"{download.PROG}: error: chess.zip: {why}") and "moved aside" in err
    assert leftovers(root) == ["chess.zip.bad"] and server.requests == []
