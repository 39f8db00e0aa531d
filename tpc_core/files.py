"""Files written atomically, and the one reader of this project's safetensors files (checkpoints, probes).

A reader never executes code: safetensors holds tensors and string metadata only.
"""

from __future__ import annotations

import contextlib
import itertools
import os
import re
import struct
from collections.abc import Iterator
from pathlib import Path

import torch
from safetensors import SafetensorError, safe_open


class CheckpointError(ValueError):
    """The file is not a loadable file of this project (missing, truncated, corrupt, foreign or mismatched)."""


#: Bounds checked before any metadata is parsed: the safetensors header (tensor table and metadata), all metadata
#: strings together, and the nesting of brackets in each (a deeply nested JSON value exhausts Python's parser).
#: The project's largest metadata today is ~27 kB (a card with its training history) and nests 5 deep.
MAX_HEADER_BYTES = 16 * 2**20
MAX_METADATA_BYTES = 4 * 2**20
MAX_JSON_DEPTH = 32

_JSON_STRING = re.compile(r'"(?:[^"\\]|\\.)*"')
_NOT_BRACKET = re.compile(r"[^\[\]{}]")


def json_depth(text: str) -> int:
    """How deep brackets nest in ``text`` (outside JSON strings), found without parsing it."""
    brackets = _NOT_BRACKET.sub("", _JSON_STRING.sub("", text))
    steps = (1 if c in "[{" else -1 for c in brackets)
    return max(itertools.accumulate(steps, initial=0))


def check_metadata(path: str | os.PathLike, meta: dict[str, str]) -> None:
    """A :class:`CheckpointError` naming the field unless every metadata string is within the size and nesting
    bounds (:data:`MAX_METADATA_BYTES`, :data:`MAX_JSON_DEPTH`)."""
    total = sum(len(k) + len(v) for k, v in meta.items())
    if total > MAX_METADATA_BYTES:
        big = max(meta, key=lambda k: len(meta[k]))
        raise CheckpointError(f"{path}: metadata of {total} bytes exceeds the {MAX_METADATA_BYTES}-byte bound "
                              f"(the largest field: {big!r}, {len(meta[big])} bytes)")
    for key, value in meta.items():
        depth = json_depth(value)
        if depth > MAX_JSON_DEPTH:
            raise CheckpointError(f"{path}: metadata field {key!r} nests {depth} deep (at most {MAX_JSON_DEPTH})")


def _check_header_size(path: Path, kind: str) -> None:
    """A :class:`CheckpointError` unless the file's safetensors header is within :data:`MAX_HEADER_BYTES`."""
    try:
        with path.open("rb") as f:
            head = f.read(8)
    except OSError as e:
        raise CheckpointError(f"{path}: cannot read the {kind}: {e}") from e
    if len(head) < 8:
        raise CheckpointError(f"{path}: not a readable {kind} (truncated or corrupt?): {len(head)} bytes")
    (size,) = struct.unpack("<Q", head)
    if size > MAX_HEADER_BYTES:
        raise CheckpointError(f"{path}: not a readable {kind} (truncated or corrupt?): a header of {size} bytes "
                              f"exceeds the {MAX_HEADER_BYTES}-byte bound")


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
    ``fmt`` (and ``version``, when given), the header and metadata within their bounds (:func:`check_metadata`);
    anything else is a :class:`CheckpointError` naming the file."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such {kind} file")
    _check_header_size(path, kind)
    try:
        with safe_open(str(path), framework="pt") as f:
            meta = f.metadata() or {}
            out = {k: f.get_tensor(k) for k in f.keys()} if tensors else {}
    except (SafetensorError, OSError, RuntimeError, ValueError) as e:
        raise CheckpointError(f"{path}: not a readable {kind} (truncated or corrupt?): {e}") from e
    if meta.get("format") != fmt:
        raise CheckpointError(f"{path}: not a {fmt} file (format={meta.get('format')!r:.60})")
    check_metadata(path, meta)
    if version is not None and meta.get("version") != version:
        raise CheckpointError(f"{path}: {fmt} version {meta.get('version')} is not supported (this code reads "
                              f"version {version})")
    return meta, out
