"""Files written atomically, and the one reader of this project's safetensors files (checkpoints, probes).

A reader never executes code: safetensors holds tensors and string metadata only.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from pathlib import Path

import torch
from safetensors import SafetensorError, safe_open


class CheckpointError(ValueError):
    """The file is not a loadable file of this project (missing, truncated, corrupt, foreign or mismatched)."""


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """A temporary path beside ``path`` to write to; it replaces ``path`` when the block ends without error (a
    reader never sees half a file) and is removed otherwise. The suffix is kept, for writers that add one."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp{path.suffix}")
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()


def write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def write_text(path: str | os.PathLike, text: str) -> Path:
    with atomic_path(path) as tmp:
        tmp.write_text(text)
    return Path(path)


def read_safetensors(path: str | os.PathLike, fmt: str, version: str | None = None, tensors: bool = True,
                     kind: str = "checkpoint") -> tuple[dict[str, str], dict[str, torch.Tensor]]:
    """String metadata and (unless ``tensors=False``) the tensors of a safetensors file whose ``format`` is
    ``fmt`` (and ``version``, when given); anything else is a :class:`CheckpointError` naming the file."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such {kind} file")
    try:
        with safe_open(str(path), framework="pt") as f:
            meta = f.metadata() or {}
            out = {k: f.get_tensor(k) for k in f.keys()} if tensors else {}
    except (SafetensorError, OSError, RuntimeError, ValueError) as e:
        raise CheckpointError(f"{path}: not a readable {kind} (truncated or corrupt?): {e}") from e
    if meta.get("format") != fmt:
        raise CheckpointError(f"{path}: not a {fmt} file (format={meta.get('format')!r})")
    if version is not None and meta.get("version") != version:
        raise CheckpointError(f"{path}: {fmt} version {meta.get('version')} is not supported (this code reads "
                              f"version {version})")
    return meta, out
