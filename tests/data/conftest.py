"""Fixtures for the data-layer tests: tiny synthetic datasets (48x64, few frames) per format."""

from __future__ import annotations

import numpy as np
import pytest

from oca_bench.data.frames import Frame, make_K, nominal_K
from oca_bench.data.synthetic import generator as synthetic
from oca_bench.geometry import axis_angle_to_R, make_T

HW = (48, 64)
FORMATS = ("seven_scenes", "tum", "scannet", "rgbd_v2")


@pytest.fixture(scope="session")
def tiny_datasets(tmp_path_factory):
    """fmt -> root of a generated dataset: 1 scene x 2 sequences x 14 frames at 48x64."""
    base = tmp_path_factory.mktemp("synthetic")
    out = {}
    for fmt in FORMATS:
        root = base / fmt
        synthetic.generate(
            root,
            fmt,
            domain="seven_scenes_like",
            scenes=1,
            frames=14,
            seed=3,
            image_hw=HW,
            sequences_per_scene=2,
        )
        out[fmt] = root
    return out


def random_frames(n: int, hw=HW, K640=(585.0, 585.0, 320.0, 240.0), seed: int = 0) -> list[Frame]:
    """Frames with random content and rigid poses, for writer / reader round trips."""
    rng = np.random.default_rng(seed)
    K = nominal_K(make_K(*K640), hw)
    frames = []
    for i in range(n):
        R = axis_angle_to_R(rng.normal(size=3), rng.uniform(0, np.pi))
        T = make_T(R, rng.uniform(-3, 3, 3))
        depth = rng.uniform(0.3, 5.0, hw).astype(np.float32)
        depth[rng.random(hw) < 0.1] = 0
        rgb = rng.integers(0, 256, (*hw, 3), dtype=np.uint8)
        frames.append(Frame(rgb=rgb, depth_m=depth, K=K, T_world_cam=T, frame_id=str(i)))
    return frames
