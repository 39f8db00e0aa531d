"""Numeric precision of the conv nets, chosen by the hardware (``train.precision``).

Values of ``train.precision``:

- ``fp32``: float32, the conv nets in PyTorch's default NCHW layout (the plain path).
- ``fp32-cl``: float32 with the conv nets' weights and inputs in ``channels_last`` (NHWC). Same math as
  ``fp32``, another summation order inside oneDNN; 1.6-1.7x faster convolutions on the AVX512 Xeon
  measured here (docs/RESULTS.md, Speed).
- ``bf16-conv``: bf16 autocast + ``channels_last`` on the conv nets only (the RSSM and heads stay float32).
  About 2x faster on CPUs with native bf16 (AMX or AVX512-BF16); on the others bf16 is emulated and a
  matmul runs 3-100x slower than in fp32.
- ``auto``: the fastest of the above on this machine (:func:`resolve`). On CUDA it is ``fp32`` (the paper's).

``auto`` is resolved once per machine: the CPU flags say whether bf16 is native (if not, ``bf16-conv`` is
never a candidate); a short measured probe (a depth-16 encoder forward + backward on 128 frames per
candidate, best of 3 interleaved rounds, ~1 s) picks the fastest candidate, with a 5% margin in favour of the
simpler layout. The result is cached under ``$TPC_CACHE_DIR`` (default ``~/.cache/tpc``), keyed by CPU model,
flags, torch version and thread count.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

#: Every accepted value of ``train.precision`` (``auto`` resolves to one of :data:`RESOLVED`).
PRECISIONS = ("auto", "fp32", "fp32-cl", "bf16-conv")
RESOLVED = ("fp32", "fp32-cl", "bf16-conv")
#: CPU flags (``/proc/cpuinfo``) that mean bf16 matmuls and convolutions run natively.
NATIVE_BF16_FLAGS = ("amx_bf16", "avx512_bf16")
#: A candidate must beat the simpler one (earlier in :data:`RESOLVED`) by this factor to be chosen.
MARGIN = 1.05
#: Interleaved measuring rounds of the probe (the best time of each candidate counts).
ROUNDS = 3


@dataclass(frozen=True)
class Precision:
    """A resolved precision: what the conv nets do."""

    name: str

    def __post_init__(self) -> None:
        if self.name not in RESOLVED:
            raise ValueError(f"a resolved precision is one of {RESOLVED}, got {self.name!r}")

    @property
    def channels_last(self) -> bool:
        return self.name != "fp32"

    @property
    def bf16(self) -> bool:
        return self.name == "bf16-conv"

    def autocast(self, device_type: str) -> contextlib.AbstractContextManager:
        """bf16 autocast for the conv nets where the precision says so, else nothing."""
        return torch.autocast(device_type, dtype=torch.bfloat16) if self.bf16 else contextlib.nullcontext()


def validate(name: str, field: str = "train.precision") -> str:
    """``name`` if it is a precision, else a ``ValueError`` naming the valid ones."""
    if name not in PRECISIONS:
        raise ValueError(f"{field} must be one of {', '.join(PRECISIONS)}; got {name!r}")
    return name


@dataclass(frozen=True)
class CpuInfo:
    """What ``/proc/cpuinfo`` says about this CPU (empty on systems without it)."""

    model: str
    flags: frozenset[str]

    @property
    def native_bf16(self) -> bool:
        return any(f in self.flags for f in NATIVE_BF16_FLAGS)

    def describe(self) -> str:
        simd = [f for f in ("avx2", "avx512f", *NATIVE_BF16_FLAGS, "amx_tile") if f in self.flags]
        return f"{self.model or 'unknown CPU'} ({os.cpu_count()} cores; {' '.join(simd) or 'no AVX2'})"


def cpu_info(path: str = "/proc/cpuinfo") -> CpuInfo:
    """Model name and flags of the first processor listed in ``path``."""
    model, flags = "", frozenset()
    try:
        text = Path(path).read_text()
    except OSError:
        return CpuInfo(model, flags)
    for line in text.splitlines():
        key, _, value = line.partition(":")
        key = key.strip()
        if key == "model name" and not model:
            model = value.strip()
        elif key == "flags" and not flags:
            flags = frozenset(value.split())
    return CpuInfo(model, flags)


def candidates(info: CpuInfo) -> tuple[str, ...]:
    """The precisions worth measuring on this CPU: bf16 only where it is native."""
    return RESOLVED if info.native_bf16 else ("fp32", "fp32-cl")


def probe_seconds(name: str, frames: int = 128, repeats: int = 1) -> float:
    """Best-of-``repeats`` seconds of a depth-16 encoder's forward + backward on ``frames`` 64x64 frames in
    precision ``name`` (the measured probe of :func:`resolve`; one warm-up pass first)."""
    from .nets import ConvEncoder, preprocess

    p = Precision(name)
    with torch.random.fork_rng():
        torch.manual_seed(0)
        enc = ConvEncoder(16, 64)
        obs = torch.randint(0, 256, (frames, 64, 64, 3), dtype=torch.uint8)
    enc.channels_last = p.channels_last
    if p.channels_last:
        enc.to(memory_format=torch.channels_last)
    best = float("inf")
    for i in range(repeats + 1):
        tick = time.perf_counter()
        with p.autocast("cpu"):
            out = enc(preprocess(obs, torch.bfloat16 if p.bf16 else torch.float32))
        out.float().square().mean().backward()
        if i:
            best = min(best, time.perf_counter() - tick)
    return best


def _cache_file() -> Path:
    return Path(os.environ.get("TPC_CACHE_DIR", Path.home() / ".cache" / "tpc")) / "precision.json"


def _machine_key(info: CpuInfo) -> str:
    text = json.dumps([info.model, sorted(info.flags), torch.__version__, torch.get_num_threads()])
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def measure(info: CpuInfo | None = None) -> dict[str, Any]:
    """Probe every candidate of this CPU; the record :func:`resolve` caches (choice, seconds, CPU)."""
    info = info or cpu_info()
    names = candidates(info)
    seconds = {n: float("inf") for n in names}
    for _ in range(ROUNDS):  # interleaved rounds, best of each: a burst of load elsewhere hits every candidate
        for n in names:
            seconds[n] = min(seconds[n], probe_seconds(n))
    choice = names[0]
    for n in names[1:]:  # each later candidate must beat the current choice by the margin
        if seconds[n] * MARGIN < seconds[choice]:
            choice = n
    return {"choice": choice, "seconds": seconds, "cpu": info.describe(), "torch": torch.__version__,
            "threads": torch.get_num_threads()}


def resolve_cpu(info: CpuInfo | None = None, use_cache: bool = True) -> str:
    """``auto`` on the CPU: the cached choice for this machine, else :func:`measure` it and cache it."""
    info = info or cpu_info()
    key, path = _machine_key(info), _cache_file()
    cache: dict[str, Any] = {}
    if use_cache:
        with contextlib.suppress(OSError, ValueError):
            cache = json.loads(path.read_text())
        hit = cache.get(key, {}).get("choice") if isinstance(cache, dict) else None
        if hit in candidates(info):
            return hit
    record = measure(info)
    if use_cache:
        with contextlib.suppress(OSError):
            from .files import write_text

            write_text(path, json.dumps({**(cache if isinstance(cache, dict) else {}), key: record}, indent=1))
    return record["choice"]


def resolve(name: str, device: torch.device | str = "cpu") -> str:
    """The precision the conv nets run in for ``train.precision = name`` on ``device`` (one of
    :data:`RESOLVED`): ``auto`` is ``fp32`` on CUDA and :func:`resolve_cpu` on the CPU."""
    validate(name)
    if name != "auto":
        return name
    if torch.device(device).type != "cpu":
        return "fp32"
    return resolve_cpu()


def matmul_gflops(dtype: torch.dtype, size: int = 1024, budget_s: float = 0.3) -> float:
    """This machine's measured matmul rate in GFLOP/s for ``size x size`` operands of ``dtype`` (one warm-up,
    then as many products as fit in ``budget_s``; emulated bf16 can be 100x slower than fp32)."""
    a, b = torch.randn(size, size).to(dtype), torch.randn(size, size).to(dtype)
    a @ b
    n, tick = 0, time.perf_counter()
    while n < 2 or time.perf_counter() - tick < budget_s:
        a @ b
        n += 1
    return 2 * size**3 * n / (time.perf_counter() - tick) / 1e9
