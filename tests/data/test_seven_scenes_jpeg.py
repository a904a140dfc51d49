"""7-Scenes copies with JPEG colour (``frame-NNNNNN.color.jpg``, as many public copies of
7-Scenes and 3DMatch re-encode it) read in place, nothing converted on disk."""

import cv2
import numpy as np
import pytest

from oca_bench.data.frames import read_sequence
from oca_bench.data.synthetic.generator import generate


def _to_jpeg(root):
    """Re-encode every colour PNG of a 7-Scenes tree as JPEG (quality 95) and drop the PNGs."""
    pngs = sorted(root.rglob("frame-*.color.png"))
    for png in pngs:
        img = cv2.imread(str(png), cv2.IMREAD_COLOR)
        assert cv2.imwrite(str(png.with_name(png.name.replace(".png", ".jpg"))), img)
        png.unlink()
    return len(pngs)


def test_jpeg_colour_reads_in_place(tmp_path):
    png_root, jpg_root = tmp_path / "png", tmp_path / "jpg"
    generate(png_root, "seven_scenes", scenes=1, frames=4, seed=3)
    generate(jpg_root, "seven_scenes", scenes=1, frames=4, seed=3)
    assert _to_jpeg(jpg_root) > 0
    seq = sorted(p.parent.relative_to(png_root) for p in png_root.rglob("frame-000000.pose.txt"))[0]
    a = read_sequence("seven_scenes", png_root, str(seq), on_bad_frame="raise")
    b = read_sequence("seven_scenes", jpg_root, str(seq), on_bad_frame="raise")
    assert len(a) == len(b) == 4
    for fa, fb in zip(a, b):
        assert fa.frame_id == fb.frame_id
        np.testing.assert_array_equal(fa.depth_m, fb.depth_m)
        np.testing.assert_array_equal(fa.K, fb.K)
        np.testing.assert_array_equal(fa.T_world_cam, fb.T_world_cam)
        assert fb.rgb.shape == fa.rgb.shape and fb.rgb.dtype == np.uint8
        # lossy, but the same picture
        err = np.abs(fa.rgb.astype(int) - fb.rgb.astype(int)).mean()
        assert err < 8.0, err
    assert not list(jpg_root.rglob("*.color.png"))  # nothing was converted back


def test_a_frame_without_any_colour_file_is_named(tmp_path):
    generate(tmp_path, "seven_scenes", scenes=1, frames=3, seed=1)
    _to_jpeg(tmp_path)
    victim = sorted(tmp_path.rglob("frame-000001.color.jpg"))[0]
    victim.unlink()
    seq = str(victim.parent.relative_to(tmp_path))
    with pytest.raises(Exception, match=r"frame-000001\.color\.png.*missing"):
        read_sequence("seven_scenes", tmp_path, seq, on_bad_frame="raise")
    assert len(read_sequence("seven_scenes", tmp_path, seq)) == 2  # skip: the rest still reads
