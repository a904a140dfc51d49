"""Procedural rooms: a :class:`Scene` (objects with textures, lights, the camera's free zone) is
built by placer functions (``_room``, ``_furniture``, ``_clutter``, ``_panels``, ``_relief``,
``_blocks``, ``_posters``; a tabletop domain's ``_table_with_objects``) on a :class:`Layout`
that holds the objects placed so far, in a fixed order and from one random generator
(walls, floor, ceiling, furniture along the walls, clutter, posters, boxes fixed to the walls at
every height, free-standing blocks). :mod:`oca_bench.data.synthetic.render` renders its
frames."""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
import open3d as o3d

from oca_bench.data.frames import Frame
from oca_bench.data.synthetic.domains import Domain
from oca_bench.data.synthetic.render import render_frame
from oca_bench.data.synthetic.textures import make_texture


@dataclass
class Obj:
    mesh: o3d.geometry.TriangleMesh  # in world coordinates
    R: np.ndarray  # (3, 3) object -> world rotation
    c: np.ndarray  # (3,) object centre in world
    tex: np.ndarray  # (TEX, TEX, 3)
    scale_m: float  # metres per texture tile
    offset: np.ndarray  # (2,) texture offset in tiles


def _Rz(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def _box(size, c, yaw=0.0) -> tuple[o3d.geometry.TriangleMesh, np.ndarray]:
    m = o3d.geometry.TriangleMesh.create_box(*size)
    m.translate(-np.asarray(size) / 2)
    R = _Rz(yaw)
    m.rotate(R, center=(0, 0, 0))
    m.translate(c)
    return m, R


class Layout:
    """A room being furnished: the objects placed so far and the bookkeeping the placers below
    share (wall spans in use, surfaces for clutter, relief boxes, the centre table). Every draw
    comes from ``rng``, in the order the placers run (:class:`Scene`)."""

    def __init__(self, dom: Domain, rng: np.random.Generator, size: np.ndarray):
        self.dom, self.rng, self.size = dom, rng, size
        self.objects: list[Obj] = []
        self.wall_used: dict[int, list] = {k: [] for k in range(4)}  # along-wall spans in use
        self.tops: list = []  # (centre xy, size xy, height, yaw) surfaces for clutter
        self.relief: list = []  # (wall, along-wall centre, height centre, depth) per relief box
        self.centre_table = None  # (centre xy, height) of the tabletop layout's table

    def tex(self, kinds=None) -> np.ndarray:
        kinds = kinds or self.dom.textures
        return make_texture(str(self.rng.choice(kinds)), self.rng, self.dom)

    def add(self, mesh_R, c, tex, scale_m):
        mesh, R = mesh_R
        self.objects.append(Obj(mesh, R, np.asarray(c, float), tex, scale_m, self.rng.random(2)))

    def wall_frame(self, wall, Lx, Ly):
        """(origin, along-wall direction, inward normal, wall length) for walls 0..3."""
        return [
            (np.array([0.0, 0.0]), np.array([1.0, 0.0]), np.array([0.0, 1.0]), Lx),
            (np.array([Lx, Ly]), np.array([-1.0, 0.0]), np.array([0.0, -1.0]), Lx),
            (np.array([0.0, Ly]), np.array([0.0, -1.0]), np.array([1.0, 0.0]), Ly),
            (np.array([Lx, 0.0]), np.array([0.0, 1.0]), np.array([-1.0, 0.0]), Ly),
        ][wall]

    def place_on_wall(self, width, Lx, Ly, tries=20):
        for _ in range(tries):
            wall = int(self.rng.integers(0, 4))
            o, a, n, L = self.wall_frame(wall, Lx, Ly)
            if width > L - 0.4:
                continue
            s = float(self.rng.uniform(0.2, L - 0.2 - width))
            if all(s + width < u0 or s > u1 for u0, u1 in self.wall_used[wall]):
                self.wall_used[wall].append((s - 0.05, s + width + 0.05))
                return o, a, n, s
        return None


def _room(lay: Layout, Lx, Ly, H):
    """Floor, ceiling and the four walls (10 cm thick boxes around the Lx x Ly x H room)."""
    t = 0.1
    rng = lay.rng
    specs = [
        ((Lx, Ly, t), (Lx / 2, Ly / 2, -t / 2)),  # floor
        ((Lx, Ly, t), (Lx / 2, Ly / 2, H + t / 2)),  # ceiling
        ((t, Ly, H), (-t / 2, Ly / 2, H / 2)),
        ((t, Ly, H), (Lx + t / 2, Ly / 2, H / 2)),
        ((Lx, t, H), (Lx / 2, -t / 2, H / 2)),
        ((Lx, t, H), (Lx / 2, Ly + t / 2, H / 2)),
    ]
    for size, c in specs:
        lay.add(_box(size, c), c, lay.tex(), float(rng.uniform(1.5, 3.0)))


def _furniture(lay: Layout, Lx, Ly):
    """Cabinets, tables, shelves and chairs along the walls; their tops take clutter."""
    rng = lay.rng
    for _ in range(int(rng.integers(*lay.dom.n_furniture, endpoint=True))):
        kind = rng.choice(["cabinet", "table", "shelf", "chair"], p=[0.35, 0.3, 0.2, 0.15])
        w = float(rng.uniform(0.5, 1.6)) if kind != "chair" else 0.45
        d = float(rng.uniform(0.35, 0.75)) if kind != "chair" else 0.45
        place = lay.place_on_wall(w, Lx, Ly)
        if place is None:
            continue
        o, a, n, s = place
        cxy = o + a * (s + w / 2) + n * (d / 2 + 0.02)
        yaw = float(np.arctan2(a[1], a[0]))
        tex, sc = lay.tex(), float(rng.uniform(0.6, 1.5))
        if kind == "cabinet":
            h = float(rng.uniform(0.5, 1.2))
            c = [*cxy, h / 2]
            lay.add(_box((w, d, h), c, yaw), c, tex, sc)
            lay.tops.append((cxy, (w, d), h, yaw))
        elif kind == "shelf":
            h = float(rng.uniform(1.4, 2.1))
            c = [*cxy, h / 2]
            lay.add(
                _box((w, d, h), c, yaw),
                c,
                lay.tex(("stripes", "poster", "tiles")) if "poster" in lay.dom.textures else tex,
                sc,
            )
        elif kind == "table":
            h = 0.74
            _add_table(lay, cxy, (w, d, h), yaw, tex, sc)
            lay.tops.append((cxy, (w, d), h, yaw))
        else:  # chair: seat + back
            c = [*cxy, 0.45]
            lay.add(_box((w, d, 0.05), c, yaw), c, tex, sc)
            bc = np.r_[cxy - n * (d / 2 - 0.03), 0.75]
            lay.add(_box((w, 0.05, 0.6), bc, yaw), bc, tex, sc)


def _add_table(lay: Layout, cxy, size, yaw, tex, sc):
    """A table of ``size`` (w, d, h) m at ``cxy``: a 4 cm top and four 5 cm legs (no draws)."""
    w, d, h = size
    c = [*cxy, h - 0.02]
    lay.add(_box((w, d, 0.04), c, yaw), c, tex, sc)
    R = _Rz(yaw)
    for sx in (-1, 1):
        for sy in (-1, 1):
            lc = np.r_[
                cxy + (R[:2, :2] @ [sx * (w / 2 - 0.05), sy * (d / 2 - 0.05)]), (h - 0.04) / 2
            ]
            lay.add(_box((0.05, 0.05, h - 0.04), lc, yaw), lc, tex, sc)


def _table_with_objects(lay: Layout, Lx, Ly):
    """The tabletop layout's table in the middle of the room, with objects on it."""
    rng = lay.rng
    cxy = np.array([Lx / 2, Ly / 2]) + rng.uniform(-0.2, 0.2, 2)
    w, d, h = float(rng.uniform(1.0, 1.5)), float(rng.uniform(0.7, 1.0)), 0.74
    yaw = float(rng.uniform(0, np.pi))
    tex, sc = lay.tex(), 1.0
    _add_table(lay, cxy, (w, d, h), yaw, tex, sc)
    lay.centre_table = (cxy, h)
    for _ in range(int(rng.integers(5, 10))):
        _clutter_item(lay, cxy, (w, d), h, yaw)


def _clutter_item(lay: Layout, cxy, wd, h, yaw):
    """A box, cylinder or sphere standing on the surface ``cxy`` (size ``wd``, height ``h``)."""
    rng = lay.rng
    R = _Rz(yaw)
    off = R[:2, :2] @ (rng.uniform(-0.4, 0.4, 2) * np.asarray(wd))
    kind = rng.choice(["box", "cyl", "sphere"], p=[0.5, 0.35, 0.15])
    tex, sc = lay.tex(), float(rng.uniform(0.2, 0.5))
    if kind == "box":
        size = rng.uniform([0.08, 0.08, 0.05], [0.35, 0.3, 0.35])
        c = np.r_[cxy + off, h + size[2] / 2]
        lay.add(_box(tuple(size), c, float(rng.uniform(0, np.pi))), c, tex, sc)
    elif kind == "cyl":
        r, hh = float(rng.uniform(0.03, 0.12)), float(rng.uniform(0.08, 0.35))
        m = o3d.geometry.TriangleMesh.create_cylinder(r, hh, resolution=16)
        c = np.r_[cxy + off, h + hh / 2]
        m.translate(c)
        lay.add((m, np.eye(3)), c, tex, sc)
    else:
        r = float(rng.uniform(0.05, 0.15))
        m = o3d.geometry.TriangleMesh.create_sphere(r, resolution=10)
        c = np.r_[cxy + off, h + r]
        m.translate(c)
        lay.add((m, np.eye(3)), c, tex, sc)


def _clutter(lay: Layout):
    """Clutter on the furniture tops (mostly) or on the floor near a wall."""
    rng = lay.rng
    n = int(rng.integers(*lay.dom.n_clutter, endpoint=True))
    for _ in range(n):
        if lay.tops and rng.random() < 0.7:
            cxy, wd, h, yaw = lay.tops[int(rng.integers(0, len(lay.tops)))]
            _clutter_item(lay, np.asarray(cxy), wd, h, yaw)
        else:  # on the floor near a wall
            Lx, Ly = lay.size[:2]
            place = lay.place_on_wall(0.4, Lx, Ly, tries=5)
            if place is None:
                continue
            o, a, nrm, s = place
            cxy = o + a * (s + 0.2) + nrm * 0.3
            _clutter_item(lay, cxy, (0.3, 0.3), 0.0, 0.0)


def _panels(lay: Layout, Lx, Ly, H):
    """Walls clad with a grid of panels standing out by 0-10 cm (shared textures): depth steps
    on a 20-45 cm grid over the whole wall, each panel edge an image edge too."""
    rng = lay.rng
    if lay.dom.panel_prob <= 0:
        return
    for wall in range(4):
        if rng.random() >= lay.dom.panel_prob:
            continue
        o, a, n, L = lay.wall_frame(wall, Lx, Ly)
        yaw = float(np.arctan2(a[1], a[0]))
        pool = [lay.tex() for _ in range(3)]
        sc = float(rng.uniform(0.5, 1.5))
        tw, th = (float(v) for v in rng.uniform(0.2, 0.45, 2))
        nu, nv = max(1, int(L // tw)), max(1, int(H // th))
        tw, th = L / nu, H / nv
        for i in range(nu):
            for j in range(nv):
                dep = float(rng.uniform(-0.04, 0.1))
                if dep < 0.01:
                    continue  # flush with the wall
                cxy = o + a * ((i + 0.5) * tw) + n * (dep / 2)
                c = [*cxy, (j + 0.5) * th]
                tex = pool[int(rng.integers(0, len(pool)))]
                lay.add(_box((tw - 0.01, dep, th - 0.01), c, yaw), c, tex, sc)


def _relief(lay: Layout, Lx, Ly, H):
    """Boxes fixed to the walls at every height (panels, wall shelves, ducts, sockets): the
    walls' geometry then varies at the 5-50 cm scale that point features can see."""
    rng = lay.rng
    for wall in range(4):
        o, a, n, L = lay.wall_frame(wall, Lx, Ly)
        yaw = float(np.arctan2(a[1], a[0]))
        for _ in range(int(rng.integers(*lay.dom.n_relief, endpoint=True))):
            # log-uniform sizes: many small boxes (cm-scale structure), a few large ones
            w, h = (float(v) for v in np.exp(rng.uniform(np.log(0.05), np.log(0.7), 2)))
            dep = float(rng.uniform(0.02, min(0.3, 0.6 * max(w, h))))
            s = float(rng.uniform(w / 2, max(w / 2 + 1e-3, L - w / 2)))
            zc = float(rng.uniform(h / 2, H - h / 2))
            cxy = o + a * s + n * (dep / 2)
            c = [*cxy, zc]
            lay.add(_box((w, dep, h), c, yaw), c, lay.tex(), float(rng.uniform(0.3, 1.0)))
            lay.relief.append((wall, s, zc, dep))


def _blocks(lay: Layout, Lx, Ly):
    """Free-standing blocks on the floor, some stacked, at random yaw."""
    rng = lay.rng
    for _ in range(int(rng.integers(*lay.dom.n_blocks, endpoint=True))):
        size = rng.uniform([0.15, 0.15, 0.1], [0.6, 0.6, 0.8])
        cxy = rng.uniform([0.3, 0.3], [Lx - 0.3, Ly - 0.3])
        if np.linalg.norm(cxy - [Lx / 2, Ly / 2]) < 0.6:  # keep the camera's zone clear
            continue
        yaw = float(rng.uniform(0, np.pi))
        c = np.r_[cxy, size[2] / 2]
        lay.add(_box(tuple(size), c, yaw), c, lay.tex(), float(rng.uniform(0.3, 1.0)))
        if rng.random() < 0.4:
            top = size * rng.uniform([0.4, 0.4, 0.5], [0.9, 0.9, 1.0])
            c2 = np.r_[cxy + rng.uniform(-0.05, 0.05, 2), size[2] + top[2] / 2]
            lay.add(
                _box(tuple(top), c2, float(rng.uniform(0, np.pi))),
                c2,
                lay.tex(),
                float(rng.uniform(0.3, 1.0)),
            )


def _posters(lay: Layout, Lx, Ly):
    """Thin textured boards on the walls, centred 1.3-2.1 m high."""
    rng = lay.rng
    H = lay.size[2]
    for _ in range(int(rng.integers(*lay.dom.n_posters, endpoint=True))):
        w, h = float(rng.uniform(0.4, 1.2)), float(rng.uniform(0.4, 1.0))
        wall = int(rng.integers(0, 4))
        o, a, n, L = lay.wall_frame(wall, Lx, Ly)
        s = float(rng.uniform(0.2, max(0.3, L - 0.2 - w)))
        zc = float(rng.uniform(1.3, min(H - 0.3, 2.1)))
        cxy = o + a * (s + w / 2) + n * 0.006
        yaw = float(np.arctan2(a[1], a[0]))
        c = [*cxy, zc]
        kinds = ("poster",) if "poster" in lay.dom.textures else lay.dom.textures
        obj_tex = lay.tex(kinds)
        lay.add(_box((w, 0.01, h), c, yaw), c, obj_tex, max(w, h))


# the placers' object groups, in the order Scene runs them (Scene.groups: name -> index range)
GROUPS = ("room", "furniture", "table", "clutter", "panels", "relief", "blocks", "posters")


class Scene:
    """A procedural room: objects with textures, light positions, the camera's free zone.

    Built by the placers above on a :class:`Layout` (walls, furniture, the tabletop layout's
    table, clutter, panels, relief, blocks, posters, in that order); rendered by
    :func:`oca_bench.data.synthetic.render.render_frame`."""

    def __init__(self, dom: Domain, rng: np.random.Generator):
        self.dom, self.rng = dom, rng
        Lx, Ly = (float(v) for v in rng.uniform(*dom.room_xy, size=2))
        H = float(rng.uniform(*dom.room_h))
        self.size = np.array([Lx, Ly, H])
        lay = Layout(dom, rng, self.size)
        marks = []
        _room(lay, Lx, Ly, H)
        marks.append(len(lay.objects))
        _furniture(lay, Lx, Ly)
        marks.append(len(lay.objects))
        if dom.layout == "tabletop":
            _table_with_objects(lay, Lx, Ly)
        marks.append(len(lay.objects))
        _clutter(lay)
        marks.append(len(lay.objects))
        _panels(lay, Lx, Ly, H)
        marks.append(len(lay.objects))
        _relief(lay, Lx, Ly, H)
        marks.append(len(lay.objects))
        _blocks(lay, Lx, Ly)
        marks.append(len(lay.objects))
        _posters(lay, Lx, Ly)
        self.objects: list[Obj] = lay.objects
        # which placer made which objects (object index ranges; no draws)
        bounds = itertools.pairwise([0, *marks, len(lay.objects)])
        self.groups: dict[str, range] = {g: range(a, b) for g, (a, b) in zip(GROUPS, bounds)}
        self.tops, self.relief, self.centre_table = lay.tops, lay.relief, lay.centre_table
        nl = 2 if Lx * Ly > 20 else 1
        self.lights = np.array(
            [[Lx * (k + 1) / (nl + 1), Ly / 2 + rng.uniform(-0.5, 0.5), H - 0.1] for k in range(nl)]
        )
        self.raycast = o3d.t.geometry.RaycastingScene()
        for o in self.objects:
            self.raycast.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(o.mesh))
        self._store_textures()
        self.R_all = np.stack([o.R for o in self.objects])
        self.c_all = np.stack([o.c for o in self.objects])
        self.scale_all = np.array([o.scale_m for o in self.objects])
        self.offset_all = np.stack([o.offset for o in self.objects])

    def _store_textures(self) -> None:
        """The texture atlas: textures shared between objects (wall panels) stored once."""
        slot: dict[int, int] = {}  # id(texture) -> atlas row
        textures = []
        for o in self.objects:
            if id(o.tex) not in slot:
                slot[id(o.tex)] = len(textures)
                textures.append(o.tex)
        self.atlas = np.stack(textures)  # (n_textures, TEX, TEX, 3)
        self.tex_of = np.array([slot[id(o.tex)] for o in self.objects])

    def render(self, K: np.ndarray, hw: tuple[int, int], T_world_cam: np.ndarray, rng) -> Frame:
        """One RGB-D frame seen from ``T_world_cam`` (:func:`render_frame`)."""
        return render_frame(self, K, hw, T_world_cam, rng)
