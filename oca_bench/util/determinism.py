"""Reproducible runs on one machine: seeds, deterministic kernels, thread counts, fingerprints.

What makes two runs of one command (same seed, same machine) give the same weights and the
same per-pair records:

- every random draw comes from a generator seeded by the run's seed and *where* it happens,
  never from process history: the weights are initialised under ``forked_rng(seed)``
  (:class:`oca_bench.models.lit.I2PLitModule`), each training step runs under
  ``derive_seed(seed, "train", rank, step)`` and each evaluated pair under
  ``derive_seed(seed, "eval", pair_id)`` (losses and baselines draw from that step's explicit
  ``torch.Generator``); a training sample's augmentation is seeded by (dataset seed, index,
  epoch, draw) (:class:`oca_bench.data.pair_dataset.PairDataset`); PnP-RANSAC sets
  ``cv2.setRNGSeed`` before each call (:func:`oca_bench.geometry.pnp_ransac`).
- deterministic kernels come from the trainer config (``trainer.deterministic``, Lightning's
  ``torch.use_deterministic_algorithms``); ``environment()`` records what still decides the
  floating-point results (thread counts, library versions, CPU capability, device).

Across machines the numbers may still differ in the last bits, which then grow during training:
other BLAS / oneDNN kernels (CPU capability AVX2 vs AVX-512, MKL vs OpenBLAS), another
``torch.get_num_threads()`` (reductions split differently), CPU vs GPU kernels, other versions of
torch / numpy / OpenCV / scipy.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import platform
import random
from collections.abc import Iterator, Mapping

import numpy as np
import torch

_MASK63 = (1 << 63) - 1


def derive_seed(*parts) -> int:
    """A 63-bit seed from ``parts`` (ints, strings, ...), stable across processes and machines
    (SHA-256 of their ``repr``; Python's ``hash`` of a string is salted per process)."""
    h = hashlib.sha256(repr(tuple(parts)).encode()).digest()
    return int.from_bytes(h[:8], "little") & _MASK63


def generator(seed: int) -> torch.Generator:
    """A CPU ``torch.Generator`` seeded with ``seed`` (draw on CPU, then move the result)."""
    return torch.Generator().manual_seed(int(seed) & _MASK63)


def _devices(device) -> list[int]:
    device = torch.device(device) if device is not None else torch.device("cpu")
    if device.type == "cuda":
        return [device.index if device.index is not None else torch.cuda.current_device()]
    return []


@contextlib.contextmanager
def forked_rng(seed: int, device=None) -> Iterator[None]:
    """Run the body with torch's global RNG (CPU, and ``device``'s when it is a GPU) seeded
    with ``seed``; the caller's RNG state is restored afterwards. Anything in the body that
    draws from the global RNG (dropout, ``randperm`` without a generator) is then a function
    of ``seed`` alone, not of what ran before in the process."""
    devices = _devices(device)
    with torch.random.fork_rng(devices=devices):
        seed = int(seed) & _MASK63
        # the generators the body draws from, not torch.manual_seed's every backend: on a
        # machine without them it queues a lazy call per backend with a formatted stack
        torch.default_generator.manual_seed(seed)
        for d in devices:
            with torch.cuda.device(d):
                torch.cuda.manual_seed(seed)
        yield


def rng_state(generator: torch.Generator | None, device=None) -> tuple:
    """The global RNG states (CPU, and ``device``'s when it is a GPU) and ``generator``'s: what
    :func:`set_rng_state` puts back, so that two computations start from the same draws."""
    devs = _devices(device)
    gpu = [torch.cuda.get_rng_state(d) for d in devs]
    return torch.get_rng_state(), gpu, None if generator is None else generator.get_state()


def set_rng_state(state: tuple, generator: torch.Generator | None, device=None) -> None:
    """Restore a :func:`rng_state` (the same ``generator`` and ``device``)."""
    cpu, gpu, gen = state
    torch.set_rng_state(cpu)
    for d, s in zip(_devices(device), gpu, strict=True):
        torch.cuda.set_rng_state(s, d)
    if generator is not None:
        generator.set_state(gen)


def seed_all(seed: int) -> None:
    """Seed Python's, numpy's, torch's (all devices) and OpenCV's global RNGs."""
    seed = int(seed)
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed & _MASK63)
    try:
        import cv2

        cv2.setRNGSeed(seed % 2**31)
    except ImportError:  # pragma: no cover
        pass


def seed_worker(worker_id: int) -> None:
    """DataLoader ``worker_init_fn``: numpy's and Python's global RNGs of a worker from the
    worker's torch seed (itself from the loader's seeded generator), as torch advises."""
    s = torch.initial_seed()
    np.random.seed(s % 2**32)
    random.seed(s)


def environment() -> dict:
    """What decides the floating-point results besides the seed (for the run's params)."""
    import lightning

    env = {
        "torch": torch.__version__,
        "numpy": np.__version__,
        "lightning": lightning.__version__,
        "python": platform.python_version(),
        "machine": platform.machine(),
        "torch_threads": torch.get_num_threads(),
        "torch_interop_threads": torch.get_num_interop_threads(),
        "omp_num_threads": os.environ.get("OMP_NUM_THREADS", ""),
        "deterministic_algorithms": torch.are_deterministic_algorithms_enabled(),
        "cpu_capability": _cpu_capability(),
        "device": _device_name(),
    }
    try:
        import cv2

        env["opencv"] = cv2.__version__
        env["opencv_threads"] = cv2.getNumThreads()
    except ImportError:  # pragma: no cover
        pass
    return env


def _cpu_capability() -> str:
    try:
        return str(torch.backends.cpu.get_cpu_capability())
    except AttributeError:  # pragma: no cover - old torch
        return ""


def _device_name() -> str:
    if torch.cuda.is_available():
        return torch.cuda.get_device_name(0)
    return platform.processor() or platform.machine()


# ----------------------------------------------------------------------------- explicit draws
# Model and loss code draws through these: with a generator the result depends on it alone (it
# is drawn on the generator's device, then moved); without one, torch's global RNG of the
# tensor's device, as before.


def randperm(n: int, device=None, generator: torch.Generator | None = None) -> torch.Tensor:
    if generator is None:
        return torch.randperm(n, device=device)
    return torch.randperm(n, generator=generator, device=generator.device).to(device)


def rand(shape, like: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
    """Uniform [0, 1) of ``like``'s dtype and device."""
    if generator is None:
        return torch.rand(shape, device=like.device, dtype=like.dtype)
    return torch.rand(shape, generator=generator, device=generator.device, dtype=like.dtype).to(
        like.device
    )


def randn(shape, like: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
    """Standard normal of ``like``'s dtype and device."""
    if generator is None:
        return torch.randn(shape, device=like.device, dtype=like.dtype)
    return torch.randn(shape, generator=generator, device=generator.device, dtype=like.dtype).to(
        like.device
    )


def dropout(x: torch.Tensor, p: float, generator: torch.Generator | None = None) -> torch.Tensor:
    """``F.dropout(x, p, training=True)`` with the mask drawn from ``generator``."""
    if generator is None:
        return torch.nn.functional.dropout(x, p, training=True)
    if p <= 0.0:
        return x
    if p >= 1.0:
        return x * 0.0
    keep = rand(x.shape, x, generator) >= p
    return x * keep / (1.0 - p)


def state_dict_sha256(state_dict: Mapping[str, torch.Tensor]) -> str:
    """SHA-256 of a state dict's names, dtypes, shapes and bytes (the file's own hash also
    covers pickling details; this one only the weights)."""
    h = hashlib.sha256()
    for name in sorted(state_dict):
        t = state_dict[name]
        h.update(name.encode())
        if isinstance(t, torch.Tensor):
            t = t.detach().cpu().contiguous()
            h.update(f"{t.dtype}{tuple(t.shape)}".encode())
            h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes() if t.numel() else b"")
        else:
            h.update(repr(t).encode())
    return h.hexdigest()


__all__ = [
    "derive_seed",
    "dropout",
    "environment",
    "forked_rng",
    "generator",
    "rand",
    "randn",
    "randperm",
    "seed_all",
    "seed_worker",
    "state_dict_sha256",
]
