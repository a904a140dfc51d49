"""The writers, one per raw format: ``WRITERS[fmt](root, scene, sequences) -> names`` writes one
scene's :class:`Sequence` s (frames rendered on demand, their poses) in format ``fmt`` under
``root``, naming them as that dataset does, and returns the names. A new raw format adds one
writer and one entry in :data:`WRITERS`; :func:`oca_bench.data.synthetic.generator.generate`
has no per-format code."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from oca_bench.data.formats import rgbd_v2, scannet, seven_scenes, tum
from oca_bench.data.frames import Frame
from oca_bench.geometry import R_to_quat, slerp


@dataclass
class Sequence:
    """One camera pass through a scene, to be written: ``frames`` (an iterator, rendered one at a
    time), ``poses`` (their T_world_cam: TUM's ground truth is written from them) and ``rng``
    (the sequence's generator, which the frames draw from as they render)."""

    frames: Iterator[Frame]
    poses: list[np.ndarray]
    rng: np.random.Generator


def write_seven_scenes(root: Path, scene: int, sequences: list[Sequence]) -> list[str]:
    """``sceneSS/seq-QQ`` (Q from 1), and the scene's split when it has two sequences or more:
    the last one is the test split."""
    names = [f"scene{scene:02d}/seq-{q + 1:02d}" for q in range(len(sequences))]
    for name, seq in zip(names, sequences, strict=True):
        seven_scenes.write_sequence(root, name, seq.frames)
    if len(sequences) >= 2:
        ids = list(range(1, len(sequences) + 1))
        seven_scenes.write_split(root, f"scene{scene:02d}", ids[:-1], ids[-1:])
    return names


def write_tum(root: Path, scene: int, sequences: list[Sequence]) -> list[str]:
    """``rgbd_dataset_synthetic_sSS_QQ`` (Q from 1) at 30 Hz from a random start time, with
    ground truth at twice the frame rate: the frame poses and midpoints between them."""
    names = [f"rgbd_dataset_synthetic_s{scene:02d}_{q + 1:02d}" for q in range(len(sequences))]
    for name, seq in zip(names, sequences, strict=True):
        poses = seq.poses
        t0 = 1305031100.0 + float(seq.rng.uniform(0, 1000))
        times = t0 + np.arange(len(poses)) / 30.0
        gt_t, gt_p, gt_q = [], [], []
        for k, T in enumerate(poses):
            q0 = R_to_quat(T[:3, :3])
            gt_t.append(times[k])
            gt_p.append(T[:3, 3])
            gt_q.append(q0)
            if k + 1 < len(poses):
                g = poses[k + 1]
                gt_t.append((times[k] + times[k + 1]) / 2)
                gt_p.append((T[:3, 3] + g[:3, 3]) / 2)
                gt_q.append(slerp(q0, R_to_quat(g[:3, :3]), 0.5))
        gt = (np.array(gt_t), np.array(gt_p), np.array(gt_q))
        tum.write_sequence(root, name, seq.frames, times, gt=gt)
    return names


def write_scannet(root: Path, scene: int, sequences: list[Sequence]) -> list[str]:
    """``sceneSSSS_QQ`` (Q from 0), as ScanNet's scans of one room."""
    names = [f"scene{scene:04d}_{q:02d}" for q in range(len(sequences))]
    for name, seq in zip(names, sequences, strict=True):
        scannet.write_sequence(root, name, seq.frames)
    return names


def write_rgbd_v2(root: Path, scene: int, sequences: list[Sequence]) -> list[str]:
    """``scene_NN``, numbered from 1 across scenes (RGB-D Scenes v2 has one sequence a scene)."""
    first = scene * len(sequences) + 1
    names = [f"scene_{first + q:02d}" for q in range(len(sequences))]
    for name, seq in zip(names, sequences, strict=True):
        rgbd_v2.write_sequence(root, name, seq.frames)
    return names


Writer = Callable[[Path, int, list[Sequence]], list[str]]

# raw format (oca_bench.data.frames.FORMATS) -> its writer
WRITERS: dict[str, Writer] = {
    "seven_scenes": write_seven_scenes,
    "tum": write_tum,
    "scannet": write_scannet,
    "rgbd_v2": write_rgbd_v2,
}
