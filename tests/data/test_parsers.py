"""Property-based tests (hypothesis) for the text parsers: TUM lists and ground truth, pose
files, split files, and TUM's timestamp association."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from oca_bench.data.errors import ParseError
from oca_bench.data.formats import rgbd_v2, seven_scenes, tum
from oca_bench.data.frames import parse_matrix

SETTINGS = settings(max_examples=60, deadline=None)
times = st.floats(min_value=0, max_value=2e9, allow_nan=False, allow_infinity=False)
names = st.from_regex(r"[a-z]{1,8}/[0-9]{1,10}\.png", fullmatch=True)
finite = st.floats(min_value=-1e4, max_value=1e4, allow_nan=False, allow_infinity=False)


@SETTINGS
@given(st.lists(st.tuples(times, names), max_size=20))
def test_tum_file_list_round_trip(entries):
    text = tum.format_file_list(entries, "color images")
    back = tum.parse_file_list(text)
    assert [n for _, n in back] == [n for _, n in entries]
    np.testing.assert_allclose([t for t, _ in back], [t for t, _ in entries], atol=1e-6, rtol=0)


@SETTINGS
@given(st.lists(st.tuples(times, names), min_size=1, max_size=5), st.integers(0, 4))
def test_tum_file_list_rejects_extra_fields(entries, k):
    lines = tum.format_file_list(entries, "x").splitlines()
    i = 3 + k % len(entries)
    lines[i] = lines[i] + " extra"
    with pytest.raises(ParseError, match=f"line {i + 1} has 3 fields"):
        tum.parse_file_list("\n".join(lines))


@SETTINGS
@given(st.lists(st.tuples(times, st.lists(finite, min_size=7, max_size=7)), max_size=15))
def test_tum_groundtruth_round_trip_sorted(rows):
    t = np.array([r[0] for r in rows], dtype=float).reshape(-1)
    vals = np.array([r[1] for r in rows], dtype=float).reshape(-1, 7)
    text = tum.format_groundtruth(t, vals[:, :3], vals[:, 3:])
    t2, p2, q2 = tum.parse_groundtruth(text)
    order = np.argsort(np.round(t, 6), kind="stable")
    assert np.all(np.diff(t2) >= 0)
    np.testing.assert_allclose(t2, np.round(t, 6)[order], atol=1e-6)
    np.testing.assert_allclose(np.c_[p2, q2], vals[order], atol=1e-9)


@SETTINGS
@given(st.text(alphabet="0123456789 .e-abc\n#", max_size=80))
def test_tum_groundtruth_never_crashes_unexpectedly(text):
    try:
        t, p, q = tum.parse_groundtruth(text)
    except ParseError:
        return
    assert len(t) == len(p) == len(q)


@SETTINGS
@given(st.lists(st.integers(1, 99), max_size=10), st.integers(0, 3))
def test_split_file_round_trip(ids, blank_lines):
    text = seven_scenes.format_split_file(ids) + "\n" * blank_lines
    assert seven_scenes.parse_split_file(text) == ids


@SETTINGS
@given(st.text(min_size=1, max_size=12).filter(lambda s: s.strip() and s.splitlines() == [s]))
def test_split_file_rejects_other_lines(line):
    if seven_scenes._SPLIT_RE.match(line.strip()):
        return
    with pytest.raises(ParseError, match="line 2"):
        seven_scenes.parse_split_file("sequence1\n" + line + "\n")


@SETTINGS
@given(
    st.lists(
        st.tuples(
            st.lists(st.floats(-1, 1), min_size=4, max_size=4).filter(
                lambda q: np.linalg.norm(q) > 0.1
            ),
            st.lists(finite, min_size=3, max_size=3),
        ),
        min_size=1,
        max_size=8,
    )
)
def test_rgbd_v2_pose_file_round_trip(rows):
    from oca_bench.geometry import make_T, quat_to_R

    Ts = [make_T(quat_to_R(np.array(q)), t) for q, t in rows]
    back = rgbd_v2.parse_pose_file(rgbd_v2.format_pose_file(Ts))
    assert back.shape == (len(rows), 7)
    for T, row in zip(Ts, back):
        T2 = rgbd_v2.pose_from_row(row, "x", 1)
        np.testing.assert_allclose(T2, T, atol=1e-7)


@SETTINGS
@given(st.lists(finite, min_size=0, max_size=20), st.sampled_from([(4, 4), (3, 3)]))
def test_parse_matrix_counts(vals, shape):
    text = " ".join(repr(v) for v in vals)
    if len(vals) == shape[0] * shape[1]:
        np.testing.assert_array_equal(
            parse_matrix(text, shape, "f", "m"), np.array(vals).reshape(shape)
        )
    else:
        with pytest.raises(ParseError, match=f"{len(vals)} numbers"):
            parse_matrix(text, shape, "f", "m")


def literal_associate(a, b, max_difference):
    """TUM associate.py, literally: all candidate pairs, smallest difference first."""
    potential = [
        (abs(x - y), i, j)
        for i, x in enumerate(a)
        for j, y in enumerate(b)
        if abs(x - y) < max_difference
    ]
    potential.sort()
    first, second, out = set(a_i for a_i in range(len(a))), set(range(len(b))), []
    for _, i, j in potential:
        if i in first and j in second:
            first.remove(i)
            second.remove(j)
            out.append((i, j))
    return sorted(out)


@SETTINGS
@given(
    st.lists(st.floats(0, 2, allow_nan=False), max_size=25),
    st.lists(st.floats(0, 2, allow_nan=False), max_size=25),
)
def test_associate_matches_literal_greedy(a, b):
    got = tum.associate(a, b, max_difference=0.02)
    assert got == literal_associate(a, b, 0.02)
    assert len({i for i, _ in got}) == len(got) == len({j for _, j in got})
    assert all(abs(a[i] - b[j]) < 0.02 for i, j in got)
