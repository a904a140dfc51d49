"""Synthetic indoor RGB-D sequences written in a real dataset's raw format, one idea a module:
``domains`` (the domain table), ``textures`` (procedural albedo tiles), ``scenes`` (procedural
rooms), ``paint`` (the textureless domain's plain repaint), ``trajectories`` (hand-held camera
paths), ``render`` (one RGB-D frame of a scene), ``writers`` (one writer per raw format, the
``WRITERS`` registry), ``generator`` (``generate``: scenes -> trajectories -> frames -> writer;
the generator's identity) and ``cache`` (``ensure_synthetic``: generate once per parameter set).
``generate(root, fmt, ...)`` writes a dataset ``read_sequence`` reads."""

from oca_bench.data.synthetic.generator import generate

__all__ = ["generate"]
