"""Synthetic indoor RGB-D sequences, written in a real dataset's raw format.

``generate(root, fmt, domain=..., scenes=..., frames=..., seed=0)`` builds ``scenes`` procedural
rooms (:class:`~oca_bench.data.synthetic.scenes.Scene`, in the domain's parameters:
:data:`~oca_bench.data.synthetic.domains.DOMAINS`), flies ``sequences_per_scene`` smooth
hand-held camera trajectories of ``frames`` frames through each
(:func:`~oca_bench.data.synthetic.trajectories.trajectory`), renders colour and depth with
Open3D's CPU ray casting (:mod:`oca_bench.data.synthetic.render`) and writes them with the
format's writer (:data:`~oca_bench.data.synthetic.writers.WRITERS`), so that
:func:`oca_bench.data.frames.read_sequence` reads them back. Deterministic for a seed: each
scene and each sequence draws from its own generator, seeded by (seed, scene, sequence, domain).

Appearance: every object carries a procedural texture (:mod:`oca_bench.data.synthetic.textures`)
looked up by box projection in the object's own frame, so a surface point keeps its colour from
every view; Lambertian shading from ceiling lights; per-domain tint, exposure jitter, blur and
sensor noise. Depth: the rendered z with a Kinect-like noise model (sigma = a + b (z - 0.4)^2),
holes at grazing angles and depth edges, dropout, a range cut. A twin domain
(``extra["twin_of"]``: ``textureless``) builds the twinned domain's rooms and trajectories and
repaints them (:func:`~oca_bench.data.synthetic.paint.plain_paint`).

:func:`generator_identity` is what, besides the sizes and seed, decides the output;
:func:`oca_bench.data.synthetic.cache.ensure_synthetic` generates a dataset once per parameter
set.
"""

from __future__ import annotations

import time
import zlib
from dataclasses import asdict
from pathlib import Path

import numpy as np

from oca_bench.data.frames import make_K, nominal_K
from oca_bench.data.synthetic.domains import DOMAINS
from oca_bench.data.synthetic.paint import plain_paint
from oca_bench.data.synthetic.scenes import Scene
from oca_bench.data.synthetic.trajectories import trajectory
from oca_bench.data.synthetic.writers import WRITERS, Sequence
from oca_bench.geometry import make_T, quat_to_R

GENERATOR_VERSION = 4  # bump when the output changes for the same parameters


def _render_frames(scene: Scene, K, hw, poses, G, rng):
    for k, T in enumerate(poses):
        f = scene.render(K, hw, T, rng)
        f.T_world_cam = G @ T
        f.frame_id = str(k)
        yield f


def _sequence(scene: Scene, frames: int, K, hw, G, rng) -> Sequence:
    """One sequence of ``scene`` in world frame ``G``: its trajectory drawn now from ``rng``,
    its frames rendered from ``rng`` one at a time as its writer reads them."""
    poses = trajectory(scene, frames, rng)
    return Sequence(_render_frames(scene, K, hw, poses, G, rng), [G @ T for T in poses], rng)


def _seed(*parts) -> list[int]:
    return [
        int(p) if isinstance(p, int | np.integer) else zlib.crc32(str(p).encode()) for p in parts
    ]


def _write_scene(
    root: Path, fmt: str, domain: str, sc: int, frames: int, seed: int, hw, sequences_per_scene: int
) -> list[str]:
    """Scene ``sc`` of :func:`generate` built, rendered and written; returns its sequence names.
    A function of its arguments alone (its draws are seeded by them), so scenes may be written
    in any order or in other processes with the same bytes."""
    dom = DOMAINS[domain]
    K = nominal_K(make_K(*dom.K640), hw)
    # a twin domain (extra["twin_of"]) builds its rooms and trajectories from the draws of the
    # domain it twins, then repaints them: same geometry, poses and depth, other appearance
    geo = str(dom.extra.get("twin_of") or domain)
    rng = np.random.default_rng(_seed(seed, sc, geo, "scene"))
    scene = Scene(DOMAINS[geo], rng)
    # an arbitrary world frame per scene, as real datasets have
    G = make_T(quat_to_R(rng.normal(size=4) * [0.05, 0.05, 1, 1]), rng.uniform(-2, 2, 3))
    if geo != domain:
        plain_paint(scene, dom, np.random.default_rng(_seed(seed, sc, domain, "paint")))
    sequences = [
        _sequence(scene, frames, K, hw, G, np.random.default_rng(_seed(seed, sc, q, geo, "seq")))
        for q in range(sequences_per_scene)
    ]
    return WRITERS[fmt](root, sc, sequences)


def generate(
    root: str | Path,
    fmt: str,
    domain: str = "seven_scenes_like",
    scenes: int = 2,
    frames: int = 100,
    seed: int = 0,
    image_hw: tuple[int, int] = (120, 160),
    sequences_per_scene: int = 2,
    processes: int = 1,
) -> dict:
    """Write ``scenes`` x ``sequences_per_scene`` sequences of ``frames`` frames in format
    ``fmt`` under ``root``. Returns a summary dict (sequence names, frame count, seconds).
    ``processes`` > 1: the scenes are written by up to that many processes at once (this one
    and fresh interpreters: ``spawn``), the same files as one process writes."""
    if domain not in DOMAINS:
        raise ValueError(f"unknown synthetic domain {domain!r}; expected one of {sorted(DOMAINS)}")
    if fmt not in WRITERS:
        raise ValueError(f"unknown raw format {fmt!r}; expected one of {tuple(WRITERS)}")
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    hw = (int(image_hw[0]), int(image_hw[1]))
    t_start = time.perf_counter()
    args = [(root, fmt, domain, sc, frames, seed, hw, sequences_per_scene) for sc in range(scenes)]
    helpers = min(int(processes), scenes) - 1
    if helpers < 1:
        names = [n for a in args for n in _write_scene(*a)]
    else:
        import concurrent.futures as cf
        import multiprocessing as mp

        # scene 0 here while helpers write the others, in scene order
        with cf.ProcessPoolExecutor(helpers, mp_context=mp.get_context("spawn")) as pool:
            later = [pool.submit(_write_scene, *a) for a in args[1:]]
            first = _write_scene(*args[0])
            names = first + [n for f in later for n in f.result()]
    return {
        "sequences": names,
        "frames": scenes * sequences_per_scene * frames,
        "seconds": time.perf_counter() - t_start,
    }


def generator_identity(domain: str) -> dict:
    """What, besides the sizes and seed, decides the generated data: the generator version and
    the domain's parameters (stage and evaluation keys include it, so that data generated by
    other code or another domain definition never reuses their results)."""
    if domain not in DOMAINS:
        raise ValueError(f"unknown synthetic domain {domain!r}; expected one of {sorted(DOMAINS)}")
    ident = {"version": GENERATOR_VERSION, "domain_params": asdict(DOMAINS[domain])}
    twin = DOMAINS[domain].extra.get("twin_of")
    if twin:  # its geometry is the twinned domain's: that domain's parameters decide it too
        ident["twin_params"] = asdict(DOMAINS[twin])
    return ident
