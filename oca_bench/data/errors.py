"""Bad input: named errors that say which file and what is wrong, and the skip counter.

Every problem found in raw data is a :class:`DatasetError` subclass carrying ``path`` (the file)
and ``problem`` (a sentence). With ``on_bad_frame="skip"`` the readers do not raise: they record
the problem in a :class:`SkipCounter` (counts per ``reason``, the file logged through
``logging``) and leave the frame out, so a run can report how much it skipped and why.

Reasons: ``bad_input``, ``missing_file``, ``corrupt_image``, ``wrong_size`` (a frame whose
depth and colour sizes differ, or whose size differs from its sequence's), ``invalid_pose``
(including an RGB-D v2 quaternion whose norm is off by more than 1e-3), ``parse_error`` (a whole
text file, or one line of a TUM list / ground truth or an RGB-D v2 pose file, that does not
parse), ``empty_fragment``, ``missing_sequence``, ``empty_sequence``; the TUM reader also counts
``unassociated`` (no depth within 0.02 s), ``depth_taken`` (the depths in reach matched to other
colour frames), ``no_pose`` (before / after the ground truth's time span) and ``pose_gap`` (in a
gap between its samples), and the ScanNet reader non-finite poses as ``invalid_pose``;
``non_finite`` is a point cloud holding nan / inf coordinates (2D3D-MATR's ``.npy`` clouds);
``unsafe_pickle`` a pickle that names a global outside the allowed numpy / builtin types (never
skipped: the whole file is refused).
"""

from __future__ import annotations

import logging
from collections import Counter
from collections.abc import Iterator, Mapping
from pathlib import Path

log = logging.getLogger("oca_bench.data")

ON_BAD_FRAME = ("skip", "raise", "error")  # "error" = "raise"


class DatasetError(Exception):
    """A problem with one file of a dataset. ``reason`` is the short key used for skip counts."""

    reason = "bad_input"

    def __init__(self, path: str | Path, problem: str):
        self.path = str(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")


class MissingFileError(DatasetError):
    reason = "missing_file"


class CorruptImageError(DatasetError):
    reason = "corrupt_image"


class ImageSizeError(DatasetError):
    reason = "wrong_size"


class InvalidPoseError(DatasetError):
    reason = "invalid_pose"


class ParseError(DatasetError):
    reason = "parse_error"


class EmptyFragmentError(DatasetError):
    reason = "empty_fragment"


class MissingSequenceError(MissingFileError):
    """A sequence's folder (or the file that makes a folder a sequence) is missing, e.g. one named
    in a 7-Scenes TrainSplit.txt / TestSplit.txt that is not on disk."""

    reason = "missing_sequence"


class EmptySequenceError(DatasetError):
    """A sequence's folder (or frame list) exists but holds no frames at all."""

    reason = "empty_sequence"


class NonFiniteError(ParseError):
    """A point cloud (or other array) holds nan / inf values."""

    reason = "non_finite"


class UnsafePickleError(ParseError):
    """A pickle names a global (a function or class) that a restricted unpickler refuses:
    loading it could run arbitrary code."""

    reason = "unsafe_pickle"


def check_on_bad_frame(on_bad_frame: str) -> str:
    if on_bad_frame not in ON_BAD_FRAME:
        raise ValueError(f"on_bad_frame must be one of {ON_BAD_FRAME}, got {on_bad_frame!r}")
    return on_bad_frame


class SkipCounter(Mapping):
    """Counts skipped frames per reason and logs each one (file and problem).

    A read-only mapping reason -> number of skipped items (``dict(counter)``, ``counter.counts``
    and ``as_dict()`` all give it); ``examples`` keeps the first few messages per reason so a
    run can show them.
    """

    def __init__(self, max_examples: int = 5):
        self.counts: Counter[str] = Counter()
        self.examples: dict[str, list[str]] = {}
        self.max_examples = max_examples

    def add(
        self, reason: str, path: str | Path, problem: str, n: int = 1, level: int = logging.WARNING
    ) -> None:
        self.counts[reason] += n
        ex = self.examples.setdefault(reason, [])
        msg = f"{path}: {problem}"
        if len(ex) < self.max_examples:
            ex.append(msg)
        log.log(level, "skipped (%s): %s", reason, msg)

    def add_error(self, err: DatasetError) -> None:
        self.add(err.reason, err.path, err.problem)

    def update(self, other: SkipCounter) -> None:
        for reason, n in other.counts.items():
            self.counts[reason] += n
            ex = self.examples.setdefault(reason, [])
            ex.extend(other.examples.get(reason, [])[: max(0, self.max_examples - len(ex))])

    def __getitem__(self, reason: str) -> int:
        return int(self.counts[reason]) if reason in self.counts else self._missing(reason)

    @staticmethod
    def _missing(reason: str) -> int:
        raise KeyError(reason)

    def __iter__(self) -> Iterator[str]:
        return iter(sorted(self.counts))

    def __len__(self) -> int:
        return len(self.counts)

    @property
    def total(self) -> int:
        return int(sum(self.counts.values()))

    def as_dict(self) -> dict[str, int]:
        return {k: int(v) for k, v in sorted(self.counts.items())}

    def __repr__(self) -> str:
        return f"SkipCounter({self.as_dict()})"


def handle(err: DatasetError, on_bad_frame: str, skips: SkipCounter | None) -> None:
    """Raise ``err`` (``on_bad_frame="raise"`` or ``"error"``) or count and log it as a skip."""
    if on_bad_frame in ("raise", "error"):
        raise err
    if skips is None:
        log.warning("skipped (%s): %s", err.reason, err)
    else:
        skips.add_error(err)
