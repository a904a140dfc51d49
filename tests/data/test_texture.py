"""The texture measure (oca_bench.data.texture): literal images of known texture, then the
synthetic textureless domain against the source on generated frames."""

from __future__ import annotations

import math

import numpy as np
import pytest

from oca_bench.data import texture
from oca_bench.data.synthetic import generator as synthetic
from oca_bench.data.texture import dataset_texture, surface_mask, texture_energy

H, W = 40, 48


def plane(a=0.5, b=0.0, c=0.0) -> np.ndarray:
    """(H, W) depth of a plane: 1 / z affine in the pixel (u, v), as any plane is."""
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    return (1.0 / (a + b * (u - W / 2) + c * (v - H / 2))).astype(np.float32)


def grey_image(value) -> np.ndarray:
    g = np.broadcast_to(np.asarray(value, np.float64), (H, W))
    return np.repeat((g * 255).round().astype(np.uint8)[..., None], 3, axis=2)


def checker(k=4, lo=0.3, hi=0.7) -> np.ndarray:
    v, u = np.mgrid[0:H, 0:W]
    return np.where(((u // k) + (v // k)) % 2 == 0, lo, hi)


def test_a_flat_image_has_no_texture_on_any_plane():
    flat = grey_image(0.5)
    for depth in (plane(), plane(0.5, 0.004, -0.003)):  # facing the camera, tilted
        assert texture_energy(flat, depth) == 0.0
        mask = surface_mask(depth)
        assert mask[3:-3, 3:-3].all()  # a plane is smooth, however tilted
        assert not mask[:2].any() and not mask[:, :2].any()  # windows off the image: out


def test_a_checkerboard_on_a_plane_is_texture():
    tex = texture_energy(grey_image(checker()), plane())
    assert tex > 1e-3
    # twice the contrast, four times the energy
    assert texture_energy(grey_image(checker(lo=0.1, hi=0.9)), plane()) == pytest.approx(4 * tex)
    # an albedo edge on one surface counts too: it is texture, not geometry
    v, u = np.mgrid[0:H, 0:W]
    assert texture_energy(grey_image(np.where(u < W // 2, 0.2, 0.8)), plane()) > 1e-3


def test_a_depth_edge_alone_does_not_count():
    v, u = np.mgrid[0:H, 0:W]
    left = u < W // 2
    image = grey_image(np.where(left, 0.2, 0.8))  # an object boundary: colour and depth step
    step = np.where(left, 1.0, 2.0).astype(np.float32)
    out = texture.frame_texture_arrays(image, step)
    assert out["texture"] == 0.0 and out["total"] > 1e-3 and out["coverage"] > 0.3
    mask = surface_mask(step)
    # the boundary lies between columns W/2 - 1 and W/2: a pixel is in where its 3x3 Sobel
    # window holds only pixels whose 5x5 plane-fit window does not straddle it
    assert not mask[:, W // 2 - 3 : W // 2 + 3].any()
    assert mask[3:-3, W // 2 - 4].all() and mask[3:-3, W // 2 + 3].all()
    # a crease (two walls meeting at a corner, each lit differently) does not count either
    crease = (1.0 / (0.5 + 0.01 * np.abs(u - W / 2))).astype(np.float32)
    assert texture_energy(image, crease) == 0.0
    assert surface_mask(crease)[3:-3, 4:10].all() and not surface_mask(crease)[:, 22:27].any()


def test_invalid_depth_is_left_out():
    depth = plane()
    depth[:, : W // 2] = 0.0  # no depth on the left: its checkerboard is not measured
    image = grey_image(np.where(np.mgrid[0:H, 0:W][1] < W // 2, checker(), 0.5))
    assert texture_energy(image, depth) == 0.0
    assert math.isnan(texture_energy(image, np.zeros((H, W), np.float32)))
    with pytest.raises(ValueError, match="differ in size"):
        texture_energy(image, plane()[:-1])


def test_textureless_frames_carry_far_less_texture_than_the_sources(tmp_path):
    kw = dict(scenes=2, frames=6, seed=1, image_hw=texture.DEFAULT_HW, sequences_per_scene=1)
    got = {}
    for domain in ("seven_scenes_like", "textureless"):
        synthetic.generate(tmp_path / domain, "seven_scenes", domain=domain, **kw)
        got[domain] = dataset_texture("seven_scenes", tmp_path / domain, max_frames=12)
    src, flat = got["seven_scenes_like"], got["textureless"]
    assert src["frames"] == flat["frames"] == 12 and len(src["per_frame"]) == 12
    assert flat["texture"] < 0.25 * src["texture"], (flat["texture"], src["texture"])
    # the same surfaces are measured: the textureless twin has the source's depth maps
    assert flat["coverage"] == src["coverage"] > 0.05
