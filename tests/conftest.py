"""Shared test set-up: a private cache for the per-machine precision choice (``train.precision = auto``)."""

from __future__ import annotations

import pytest


@pytest.fixture(autouse=True, scope="session")
def _private_precision_cache(tmp_path_factory):
    """``auto`` is measured once per test session into a temporary cache, never into the user's ~/.cache."""
    mp = pytest.MonkeyPatch()
    mp.setenv("TPC_CACHE_DIR", str(tmp_path_factory.mktemp("tpc-cache")))
    yield
    mp.undo()
