"""Camera trajectories: :func:`trajectory` flies smooth hand-held camera poses (T_world_cam)
through a :class:`~oca_bench.data.synthetic.scenes.Scene`'s free zone (a room's middle, or an
orbit around a tabletop domain's table), at the domain's speed."""

from __future__ import annotations

import numpy as np

from oca_bench.data.synthetic.scenes import Scene
from oca_bench.geometry import make_T


def _look_R(yaw: float, pitch: float, roll: float) -> np.ndarray:
    """Camera -> world rotation (OpenCV camera: x right, y down, z forward; world z up)."""
    f = np.array([np.cos(pitch) * np.cos(yaw), np.cos(pitch) * np.sin(yaw), np.sin(pitch)])
    right = np.cross(f, [0, 0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(f, right)
    c, s = np.cos(roll), np.sin(roll)
    r2, d2 = c * right + s * down, -s * right + c * down
    return np.stack([r2, d2, f], 1)


def trajectory(scene: Scene, frames: int, rng) -> list[np.ndarray]:
    """Smooth hand-held camera poses (T_world_cam) in the room's free zone. The domain's
    ``motion_scale`` scales the trajectory time, so every speed (turning, walking, wobble)."""
    Lx, Ly, H = scene.size
    s = np.arange(frames, dtype=np.float64) * scene.dom.motion_scale  # trajectory time
    P = rng.uniform([120, 45, 60, 70, 90], [220, 90, 110, 130, 160])
    ph = rng.uniform(0, 2 * np.pi, 8)

    def wiggle(k: int, a: float, b: float) -> np.ndarray:
        slow = np.sin(2 * np.pi * s / P[k] + ph[k])
        fast = np.sin(2 * np.pi * s / P[(k + 1) % 5] + ph[k + 3])
        return a * slow + b * fast

    direction = rng.choice([-1.0, 1.0])
    omega = np.deg2rad(rng.uniform(*scene.dom.yaw_deg_per_frame)) * direction
    if scene.dom.layout == "tabletop":
        cxy, th = scene.centre_table
        ang = rng.uniform(0, 2 * np.pi) + omega * s + 0.15 * np.sin(2 * np.pi * s / P[1] + ph[1])
        rad = scene.dom.extra.get("orbit_m", 1.5) + wiggle(2, 0.2, 0.1)  # orbit radius, m
        pos = np.stack(
            [cxy[0] + rad * np.cos(ang), cxy[1] + rad * np.sin(ang), 1.35 + wiggle(3, 0.12, 0.05)],
            1,
        )
        target = np.stack(
            [
                cxy[0] + wiggle(0, 0.15, 0.05),
                cxy[1] + wiggle(4, 0.15, 0.05),
                np.full_like(s, th + 0.1),
            ],
            1,
        )
        vec = target - pos
        yaw = np.arctan2(vec[:, 1], vec[:, 0])
        pitch = np.arctan2(vec[:, 2], np.linalg.norm(vec[:, :2], axis=1))
    else:
        m = 1.45
        ax, ay = max(0.05, Lx / 2 - m), max(0.05, Ly / 2 - m)
        pos = np.stack(
            [
                Lx / 2 + ax * wiggle(0, 0.65, 0.35),
                Ly / 2 + ay * wiggle(1, 0.65, 0.35),
                1.45 + wiggle(2, 0.12, 0.06),
            ],
            1,
        )
        yaw = rng.uniform(0, 2 * np.pi) + omega * s + 0.3 * np.sin(2 * np.pi * s / P[3] + ph[5])
        pitch = -0.3 + 0.12 * np.sin(2 * np.pi * s / P[4] + ph[6])
    roll = 0.06 * np.sin(2 * np.pi * s / P[2] + ph[7])
    return [make_T(_look_R(yaw[k], pitch[k], roll[k]), pos[k]) for k in range(frames)]
