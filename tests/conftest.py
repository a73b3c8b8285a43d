"""Test fixtures: the Mitsuba variant (only tests and the CLI choose one)."""

from __future__ import annotations

import os

import numpy as np
import pytest

import localillum  # noqa: F401  (sets DRJIT_LIBLLVM_PATH before drjit loads)
from localillum.variant import set_variant

VARIANT = os.environ.get("LOCALILLUM_TEST_VARIANT", "llvm_ad_rgb")


def pytest_configure(config):
    config.addinivalue_line("markers", "slow: slow validation test (still run in CI)")


@pytest.fixture(scope="session", autouse=True)
def variant():
    """Every test runs under one JIT variant (llvm_ad_rgb unless overridden)."""
    return set_variant(VARIANT)


@pytest.fixture
def rng():
    """A seeded generator: every random test is reproducible."""
    return np.random.default_rng(20261212)
