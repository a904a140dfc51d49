"""Shared fixtures: toy batches in the batch contract, sized by the scale configs."""

from __future__ import annotations

import pytest
import torch
from toy_batch import toy_batch_for_scale


@pytest.fixture(scope="session")
def smoke_batch():
    return toy_batch_for_scale("smoke", 0)


@pytest.fixture(scope="session")
def smoke_batches():
    return [toy_batch_for_scale("smoke", 0), toy_batch_for_scale("smoke", 1)]


@pytest.fixture(scope="session")
def cpu_batch():
    return toy_batch_for_scale("cpu", 0)


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)
