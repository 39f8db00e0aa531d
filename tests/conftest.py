"""Shared test set-up: a private cache for the per-machine precision choice, free loopback ports, fake batches,
and debug-preset checkpoints trained once per session."""

from __future__ import annotations

import shutil
import socket
from collections.abc import Callable
from pathlib import Path

import pytest
import torch

DEBUG_METHODS = ("tpc", "spc", "dreamer")


@pytest.fixture(autouse=True, scope="session")
def _private_precision_cache(tmp_path_factory):
    """``auto`` is measured, and the clip corpus built, once per test session into a temporary cache, never into
    the user's ~/.cache."""
    mp = pytest.MonkeyPatch()
    mp.setenv("TPC_CACHE_DIR", str(tmp_path_factory.mktemp("tpc-cache")))
    yield
    mp.undo()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="session")
def free_port() -> Callable[[], int]:
    """A function that returns a currently free TCP port on the loopback."""
    return _free_port


def _fake_batch(cfg, action_dim: int = 1, seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    b, t, size = cfg.train.batch, cfg.train.seq_len, cfg.env.image_size
    return {"obs": torch.randint(0, 256, (b, t, size, size, 3), dtype=torch.uint8, generator=g),
            "action": torch.rand(b, t, action_dim, generator=g) * 2 - 1, "reward": torch.rand(b, t, generator=g)}


@pytest.fixture(scope="session")
def fake_batch() -> Callable[..., dict[str, torch.Tensor]]:
    """``fake_batch(cfg, action_dim=1, seed=0)``: a seeded batch of the config's shape (uint8 frames)."""
    return _fake_batch


def _train_debug_runs(root: Path, **env) -> dict[str, Path]:
    """Debug-preset runs of every DEBUG_METHODS method in ``root`` (``env`` set on the preset's), one thread each."""
    from tpc_core.config import make_config
    from tpc_core.train import CHECKPOINT, train

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        for method in DEBUG_METHODS:
            cfg = make_config("debug", method, **({"env": env} if env else {}))
            train(cfg, root / method, progress=False, tensorboard=False)
    finally:
        torch.set_num_threads(threads)
    return {m: root / m / CHECKPOINT for m in DEBUG_METHODS}


@pytest.fixture(scope="session")
def _debug_runs(tmp_path_factory) -> dict[str, Path]:
    return _train_debug_runs(tmp_path_factory.mktemp("debug-runs"))


@pytest.fixture(scope="session")
def debug_random_checkpoints(tmp_path_factory) -> dict[str, Path]:
    """Debug-preset runs of TPC, SPC and Dreamer trained online under the random background (seconds each), for
    the views that look for random-background models (the probes, the tour)."""
    return _train_debug_runs(tmp_path_factory.mktemp("debug-random-runs"), background="random")


@pytest.fixture(scope="session")
def debug_checkpoints(_debug_runs) -> Callable[[Path, tuple[str, ...]], dict[str, Path]]:
    """``debug_checkpoints(folder, methods)``: copies of debug-preset checkpoints (trained once per session, a few
    seconds each) as ``folder/debug_<method>.safetensors``, so that each test module has files of its own."""

    def copy(folder: Path, methods: tuple[str, ...] = DEBUG_METHODS) -> dict[str, Path]:
        folder.mkdir(parents=True, exist_ok=True)
        out = {}
        for m in methods:
            out[m] = folder / f"debug_{m}.safetensors"
            shutil.copy2(_debug_runs[m], out[m])
        return out

    return copy
