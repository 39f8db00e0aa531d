"""On-disk caches of analysis results, keyed by the checkpoint file's hash and the settings.

Cache entries live in ``$TPC_CACHE_DIR/analysis/`` when that variable is set, else in ``.analysis-cache/``
beside the checkpoint: one folder ``<checkpoint stem>.<kind>-<key>/`` per entry holding one ``.npy`` per
array and ``meta.json``. Arrays load memory-mapped, so opening a 20-episode rollout (~200 MB of frames)
takes milliseconds and only the parts used are read. ``key`` = the first 16 hex digits of
``sha256(checkpoint sha256 + JSON of the settings)``. Entries are written to a temporary folder and renamed;
``meta.json`` is written last, so an entry without it is incomplete and is recomputed.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from pathlib import Path
from typing import Any

import numpy as np

from ..checkpoint import CheckpointError

_HASHES: dict[tuple[str, int, int], str] = {}


def checkpoint_hash(path: str | os.PathLike) -> str:
    """sha256 of the checkpoint file (memoised by path, size and mtime); CheckpointError when missing."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint file")
    st = path.stat()
    memo = (str(path.resolve()), st.st_size, st.st_mtime_ns)
    if memo not in _HASHES:
        h = hashlib.sha256()
        with open(path, "rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                h.update(block)
        _HASHES[memo] = h.hexdigest()
    return _HASHES[memo]


def settings_key(checkpoint_sha: str, settings: dict[str, Any]) -> str:
    """16 hex digits identifying (checkpoint, settings)."""
    text = checkpoint_sha + json.dumps(settings, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def cache_dir(checkpoint: str | os.PathLike) -> Path:
    """``$TPC_CACHE_DIR/analysis`` or ``<checkpoint dir>/.analysis-cache``."""
    root = os.environ.get("TPC_CACHE_DIR")
    return Path(root) / "analysis" if root else Path(checkpoint).resolve().parent / ".analysis-cache"


def cache_path(checkpoint: str | os.PathLike, kind: str, key: str) -> Path:
    return cache_dir(checkpoint) / f"{Path(checkpoint).stem}.{kind}-{key}"


def save_arrays(path: Path, arrays: dict[str, np.ndarray], meta: dict[str, Any] | None = None) -> Path:
    """Write an entry: ``<name>.npy`` per array (no pickle) and ``meta.json`` (JSON-able ``meta``)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f"{path.name}.tmp{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    for name, value in arrays.items():
        np.save(tmp / f"{name}.npy", np.asarray(value), allow_pickle=False)
    (tmp / "meta.json").write_text(json.dumps(meta or {}))
    shutil.rmtree(path, ignore_errors=True)
    os.replace(tmp, path)
    return path


def load_arrays(path: Path) -> tuple[dict[str, np.ndarray], dict[str, Any]] | None:
    """``(arrays memory-mapped read-only, meta)``, or None when the entry is missing or incomplete."""
    try:
        meta = json.loads((path / "meta.json").read_text())
        arrays = {f.stem: np.load(f, mmap_mode="r", allow_pickle=False) for f in sorted(path.glob("*.npy"))}
    except (OSError, ValueError):
        return None
    return arrays, meta
