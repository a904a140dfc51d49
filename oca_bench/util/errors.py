"""The one usage error: a bad value, an unknown key or an unknown choice, from a config, a
command line or a dataset name. ``str()`` is the one-line message that names the key or file;
the command lines print it as ``error: <message>`` and exit with status 2."""

from __future__ import annotations


class UsageError(ValueError):
    """A bad value, unknown key or unknown choice; ``str()`` is the one-line message."""


__all__ = ["UsageError"]
