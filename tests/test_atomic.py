"""Atomic writes keep the old file (and leave no temp file) when writing fails."""

import pytest

from oca_bench.atomic import atomic_open, atomic_write_text


def test_failed_write_keeps_the_old_file(tmp_path):
    p = atomic_write_text(tmp_path / "sub" / "a.txt", "old")
    with pytest.raises(RuntimeError), atomic_open(p) as f:
        f.write("half")
        raise RuntimeError("killed")
    assert p.read_text() == "old"
    assert sorted(x.name for x in p.parent.iterdir()) == ["a.txt"]
    atomic_write_text(p, "new")
    assert p.read_text() == "new"
