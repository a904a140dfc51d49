"""Helpers of the plot tests (test_viz.py, test_plots.py): read a PNG back, check a folder holds
one file, count pixels near a colour."""

from __future__ import annotations

import matplotlib.image as mpimg
import numpy as np

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def read_png(path) -> np.ndarray:
    """(H, W, 3) float in [0, 1], after checking the file really is a PNG."""
    with open(path, "rb") as f:
        assert f.read(8) == PNG_SIGNATURE, f"{path} is not a PNG"
    img = mpimg.imread(path)
    assert img.ndim == 3 and img.shape[2] in (3, 4)
    assert img.shape[0] > 50 and img.shape[1] > 50
    return img[..., :3].astype(np.float64)


def only_file(folder, name):
    """The folder holds exactly ``name``: no temporary files left behind."""
    assert sorted(p.name for p in folder.iterdir()) == [name]


def count_near(img: np.ndarray, rgb, tol=0.04) -> int:
    return int((np.abs(img - np.asarray(rgb)[None, None, :]).max(axis=2) < tol).sum())
