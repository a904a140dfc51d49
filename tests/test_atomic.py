"""Atomic writes keep the old file (and leave no temp file) when writing fails."""

import pytest

from oca_bench.util.atomic import atomic_open, atomic_write_text


def test_failed_write_keeps_the_old_file(tmp_path):
    p = atomic_write_text(tmp_path / "sub" / "a.txt", "old")
    with pytest.raises(RuntimeError), atomic_open(p) as f:
        f.write("half")
        raise RuntimeError("killed")
    assert p.read_text() == "old"
    assert sorted(x.name for x in p.parent.iterdir()) == ["a.txt"]
    atomic_write_text(p, "new")
    assert p.read_text() == "new"


def test_move_aside_keeps_the_folder_and_why(tmp_path):
    from oca_bench.util.atomic import move_aside

    bad = tmp_path / "abc"
    bad.mkdir()
    (bad / "model.pt").write_bytes(b"junk")
    dest = move_aside(bad, tmp_path / "quarantine", "checksum mismatch")
    assert not bad.exists() and dest.parent == tmp_path / "quarantine"
    assert dest.name.startswith("abc-") and (dest / "model.pt").read_bytes() == b"junk"
    assert (dest / "reason.txt").read_text() == "checksum mismatch\n"


def test_unreadable_evaluation_result_is_moved_aside(tmp_path):
    from oca_bench.run.eval_cache import EvalCache

    cache = EvalCache(tmp_path)
    cache.put("k1", {"metrics": {"test/IR": 0.5}})
    assert cache.get("k1")["metrics"] == {"test/IR": 0.5}
    cache.path("k1").write_text("{ truncated")
    assert cache.get("k1") is None and not cache.path("k1").exists()
    (kept,) = (tmp_path / "quarantine").glob("k1-*")
    assert (kept / "result.json").read_text() == "{ truncated"
    assert "unreadable result" in (kept / "reason.txt").read_text()
