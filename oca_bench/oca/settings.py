"""The OCA layer's settings as plain data, without torch: the choice lists the layer, the forms
and the config schema all read (each defined here once) and the keys a layer is built from."""

from __future__ import annotations

FORMS = ("paper", "reference", "simple_ddpm", "simple_fm")
FAST_FORMS = ("paper", "reference")  # the forms the layer's fast path runs
PRUNES = ("softmax", "topk")  # ρ(A): softmax(γA) (the paper's) or its top-K, renormalised
SETTINGS_KEYS = ("T", "tau", "gamma", "omega", "form", "trace", "prune", "k", "normalise")

__all__ = ["FAST_FORMS", "FORMS", "PRUNES", "SETTINGS_KEYS"]
