"""Plain paint, the ``textureless`` domain's appearance: :func:`plain_paint` repaints a built
:class:`~oca_bench.data.synthetic.scenes.Scene` (the source's geometry, a twin of its draws)
with one off-white for the walls and what is fixed to them, a grey floor and one uniform colour
per object texture."""

from __future__ import annotations

import numpy as np

from oca_bench.data.synthetic.domains import Domain
from oca_bench.data.synthetic.scenes import GROUPS, Scene
from oca_bench.data.synthetic.textures import TEX, hsv_colour


def plain_paint(scene: Scene, dom: Domain, rng: np.random.Generator) -> Scene:
    """Repaint ``scene`` in place with plain paint, as domain ``dom`` says (its ``extra``:
    ``wall_saturation``, ``wall_value``, ``floor_value``, ``texel_noise``; ``saturation`` and
    ``value`` for the objects): one off-white for the walls, the ceiling and what is fixed to
    the walls (panels, relief, posters), a grey floor, one uniform colour per object texture
    of the furniture, clutter and blocks (objects that shared a texture share a paint). The
    geometry is kept; ``scene.dom`` becomes ``dom``. Draws from ``rng`` only."""
    ex = dom.extra
    noise = float(ex.get("texel_noise", 0.0))

    def paint(colour: np.ndarray) -> np.ndarray:
        tex = np.broadcast_to(colour, (TEX, TEX, 3)).astype(np.float32)
        tex = tex + (rng.random((TEX, TEX, 1)).astype(np.float32) - 0.5) * noise
        return np.clip(tex, 0, 1)

    wall = paint(hsv_colour(rng, tuple(ex["wall_saturation"]), tuple(ex["wall_value"])))
    floor = paint(hsv_colour(rng, tuple(ex["wall_saturation"]), tuple(ex["floor_value"])))
    by_tex: dict[int, np.ndarray] = {}  # id(old texture) -> its paint
    for group in GROUPS:
        for i in scene.groups[group]:
            o = scene.objects[i]
            if group == "room":
                o.tex = floor if i == 0 else wall  # the floor is _room's first box
            elif group in ("panels", "relief", "posters"):
                o.tex = wall
            else:
                key = id(o.tex)
                if key not in by_tex:
                    by_tex[key] = paint(hsv_colour(rng, dom.saturation, dom.value))
                o.tex = by_tex[key]
    scene.dom = dom
    scene._store_textures()
    return scene
