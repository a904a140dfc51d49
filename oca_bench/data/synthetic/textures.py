"""Procedural textures: ``make_texture(kind, rng, dom)`` draws one (TEX, TEX, 3) albedo tile
(value noise, checkers, stripes, tiles, wood, blobs, posters with shapes, flat colour) in a
domain's colours and contrast; objects look it up by box projection in their own frame, so a
surface point keeps its colour from every view."""

from __future__ import annotations

import cv2
import numpy as np

from oca_bench.data.synthetic.domains import Domain

TEX = 128  # texture resolution (texels per tile side)


def hsv_colour(rng, sat: tuple[float, float], val: tuple[int, int] = (90, 250)) -> np.ndarray:
    hsv = np.uint8([[[rng.integers(0, 180), int(255 * rng.uniform(*sat)), rng.integers(*val)]]])
    return cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)[0, 0].astype(np.float32) / 255.0


def _noise(rng, octaves=(4, 8, 16, 32)) -> np.ndarray:
    out = np.zeros((TEX, TEX), np.float32)
    amp, total = 1.0, 0.0
    for s in octaves:
        g = rng.random((s, s)).astype(np.float32)
        g = np.pad(g, 1, mode="wrap")  # tile-able
        up = cv2.resize(g, (TEX + 2 * TEX // s, TEX + 2 * TEX // s), interpolation=cv2.INTER_CUBIC)
        off = TEX // s
        out += amp * up[off : off + TEX, off : off + TEX]
        total += amp
        amp *= 0.6
    out /= total
    return (out - out.min()) / max(1e-6, out.max() - out.min())


def make_texture(kind: str, rng, dom: Domain) -> np.ndarray:
    """(TEX, TEX, 3) float32 albedo in [0, 1]."""
    c0, c1 = (
        hsv_colour(rng, dom.saturation, dom.value),
        hsv_colour(rng, dom.saturation, dom.value),
    )
    if kind == "flat":
        tex = np.broadcast_to(c0, (TEX, TEX, 3)).copy()
        tex += (rng.random((TEX, TEX, 1)).astype(np.float32) - 0.5) * 0.02
        return np.clip(tex, 0, 1)
    i, j = np.mgrid[0:TEX, 0:TEX].astype(np.float32)
    if kind == "noise":
        m = _noise(rng)
    elif kind == "checker":
        k = int(rng.choice([8, 16, 32]))
        m = (((i // k) + (j // k)) % 2).astype(np.float32) * 0.8 + 0.2 * _noise(rng)
    elif kind == "stripes":
        k = int(rng.choice([1, 2, 4, 8]))
        a = rng.choice([0.0, np.pi / 2, np.pi / 4])
        m = 0.5 + 0.5 * np.sin(2 * np.pi * k * (i * np.cos(a) + j * np.sin(a)) / TEX)
        m = 0.75 * (m > 0.5) + 0.25 * _noise(rng)
    elif kind == "tiles":
        k = int(rng.choice([16, 32]))
        mortar = ((i % k) < 2) | ((j % k) < 2)
        per = rng.random((TEX // k + 1, TEX // k + 1)).astype(np.float32)
        m = 0.3 + 0.6 * per[(i // k).astype(int), (j // k).astype(int)]
        m = np.where(mortar, 0.05, m) + 0.1 * _noise(rng)
    elif kind == "wood":
        n = _noise(rng, (4, 8))
        f = rng.uniform(6, 14)
        m = 0.5 + 0.5 * np.sin(2 * np.pi * (f * j / TEX + 2.0 * n))
    elif kind == "blobs":
        img = np.zeros((TEX, TEX), np.float32)
        for _ in range(int(rng.integers(6, 14))):
            cv2.circle(
                img,
                (int(rng.integers(0, TEX)), int(rng.integers(0, TEX))),
                int(rng.integers(4, 20)),
                float(rng.uniform(0.4, 1.0)),
                -1,
            )
        m = 0.8 * img + 0.2 * _noise(rng)
    elif kind == "poster":
        img = np.broadcast_to(c0, (TEX, TEX, 3)).copy()
        for _ in range(int(rng.integers(5, 12))):
            col = tuple(float(v) for v in hsv_colour(rng, (0.3, 1.0)))
            x0, y0 = (int(v) for v in rng.integers(0, TEX, 2))
            if rng.random() < 0.5:
                x1, y1 = (int(v) for v in rng.integers(0, TEX, 2))
                cv2.rectangle(img, (x0, y0), (x1, y1), col, -1)
            else:
                cv2.circle(img, (x0, y0), int(rng.integers(5, 30)), col, -1)
        for _ in range(int(rng.integers(2, 6))):  # text-like lines
            y = int(rng.integers(5, TEX - 5))
            x0 = int(rng.integers(0, TEX // 2))
            cv2.line(img, (x0, y), (x0 + int(rng.integers(20, 60)), y), (0.05, 0.05, 0.05), 2)
        return _apply_contrast(img, dom.contrast)
    else:
        raise ValueError(f"unknown texture kind {kind!r}")
    tex = c0[None, None] * (1 - m[..., None]) + c1[None, None] * m[..., None]
    return _apply_contrast(tex, dom.contrast)


def _apply_contrast(tex: np.ndarray, contrast: float) -> np.ndarray:
    mean = tex.reshape(-1, 3).mean(0)
    return np.clip(mean + contrast * (tex - mean), 0, 1).astype(np.float32)
