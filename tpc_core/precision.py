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

``auto`` is resolved once per machine and workload: the CPU flags say whether bf16 is native (if not,
``bf16-conv`` is never a candidate); a measured probe times the conv nets of the update it is chosen for
(:class:`Workload`: the encoder, and the decoder where the method has one, forward and backward on the update's
``batch x seq_len`` frames) in :data:`ROUNDS` interleaved rounds, the best time of each candidate counting, and
picks the fastest, with a 5% margin in favour of the simpler layout (a few seconds, once). The result is cached
under ``$TPC_CACHE_DIR`` (default ``~/.cache/tpc``), keyed by CPU model, flags, torch version, thread count and
workload; a record of an older probe (:data:`PROBE_VERSION`) is measured again.

Why the whole update's frames: the first probe timed a depth-16 encoder on 128 frames, and on a 2-core AVX2 EPYC
it chose fp32 where the update (1,024 frames through the encoder, forward and backward) runs 1.2-1.6x faster in
fp32-cl; the layout's gain grows with the batch.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import os
import time
from collections.abc import Callable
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
#: Interleaved measuring rounds of the probe (the best time of each candidate counts): a burst of load from
#: elsewhere on a shared 2-core machine slows one round of one candidate, not the best of five.
ROUNDS = 5
#: Version of the probe: a cached record of another version (or none) is measured again.
PROBE_VERSION = 2
#: At most this many frames per probe pass (the paper preset's 12,500 would take a minute on a CPU; the
#: layout's relative speed has settled well before this).
MAX_PROBE_FRAMES = 1024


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


@dataclass(frozen=True)
class Workload:
    """What the conv nets do in one update: the encoder (depth ``depth``) and, where ``decoder_feat`` > 0, a
    decoder from features of that size, forward and backward on ``frames`` frames (the probe's unit of work)."""

    depth: int = 16
    frames: int = 1024
    decoder_feat: int = 0
    image_size: int = 64

    def __post_init__(self) -> None:
        if self.depth < 1 or self.frames < 1 or self.decoder_feat < 0 or self.image_size < 1:
            raise ValueError(f"a workload needs positive sizes, got {self}")

    def describe(self) -> str:
        dec = f" + decoder({self.decoder_feat})" if self.decoder_feat else ""
        return f"encoder(depth {self.depth}){dec} fwd+bwd on {self.frames} frames of {self.image_size}px"


def workload(cfg: Any) -> Workload:
    """The :class:`Workload` of one update of ``cfg`` (a :class:`tpc_core.config.Config`), frames capped at
    :data:`MAX_PROBE_FRAMES`."""
    m = cfg.model
    feat = m.code_dim + m.deter_dim if cfg.objective.name == "dreamer" else 0
    return Workload(m.depth, min(cfg.train.batch * cfg.train.seq_len, MAX_PROBE_FRAMES), feat, cfg.env.image_size)


def probe_timer(name: str, work: Workload = Workload()) -> Callable[[], float]:
    """A function that times one pass of ``work`` (the conv nets of an update, forward + backward) in precision
    ``name``, in seconds: the nets and frames are built, and one warm-up pass run, once (the probe of
    :func:`measure` calls it once per round)."""
    from .nets import ConvDecoder, ConvEncoder, preprocess

    p = Precision(name)
    with torch.random.fork_rng():
        torch.manual_seed(0)
        enc = ConvEncoder(work.depth, work.image_size)
        dec = ConvDecoder(work.decoder_feat, work.depth) if work.decoder_feat else None
        obs = torch.randint(0, 256, (work.frames, work.image_size, work.image_size, 3), dtype=torch.uint8)
        feat = torch.randn(work.frames, work.decoder_feat) if dec is not None else None
    for net in (enc, dec):
        if net is not None:
            net.channels_last = p.channels_last
            if p.channels_last:
                net.to(memory_format=torch.channels_last)

    def one_pass() -> float:
        tick = time.perf_counter()
        with p.autocast("cpu"):
            loss = enc(preprocess(obs, torch.bfloat16 if p.bf16 else torch.float32)).float().square().mean()
            if dec is not None:
                loss = loss + dec(feat).float().square().mean()
        loss.backward()
        return time.perf_counter() - tick

    one_pass()  # warm-up: oneDNN picks and caches its kernels
    return one_pass


def _cache_file() -> Path:
    return Path(os.environ.get("TPC_CACHE_DIR", Path.home() / ".cache" / "tpc")) / "precision.json"


def _machine_key(info: CpuInfo, work: Workload) -> str:
    text = json.dumps([info.model, sorted(info.flags), torch.__version__, torch.get_num_threads(),
                       dataclasses.astuple(work)])
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def choose(seconds: dict[str, float], names: tuple[str, ...]) -> str:
    """The fastest of ``names`` by ``seconds``, each later (less simple) one having to beat the current choice
    by :data:`MARGIN`."""
    choice = names[0]
    for n in names[1:]:
        if seconds[n] * MARGIN < seconds[choice]:
            choice = n
    return choice


def measure(info: CpuInfo | None = None, work: Workload = Workload()) -> dict[str, Any]:
    """Probe every candidate of this CPU on ``work``; the record :func:`resolve` caches (choice, seconds, CPU)."""
    info = info or cpu_info()
    names = candidates(info)
    timers = {n: probe_timer(n, work) for n in names}
    seconds = {n: float("inf") for n in names}
    for _ in range(ROUNDS):  # interleaved rounds, best of each: a burst of load elsewhere hits every candidate
        for n in names:
            seconds[n] = min(seconds[n], timers[n]())
    return {"choice": choose(seconds, names), "seconds": seconds, "cpu": info.describe(),
            "torch": torch.__version__, "threads": torch.get_num_threads(), "probe": PROBE_VERSION,
            "workload": work.describe()}


def resolve_cpu(info: CpuInfo | None = None, use_cache: bool = True, work: Workload = Workload()) -> str:
    """``auto`` on the CPU for ``work``: the cached choice for this machine, else :func:`measure` it and cache
    it. A cached record of another probe version is measured again."""
    info = info or cpu_info()
    key, path = _machine_key(info, work), _cache_file()
    cache: dict[str, Any] = {}
    if use_cache:
        with contextlib.suppress(OSError, ValueError):
            cache = json.loads(path.read_text())
        cache = cache if isinstance(cache, dict) else {}
        record = cache.get(key)
        if isinstance(record, dict) and record.get("probe") == PROBE_VERSION and \
                record.get("choice") in candidates(info):
            return record["choice"]
    record = measure(info, work)
    if use_cache:
        with contextlib.suppress(OSError):
            from .files import write_text

            write_text(path, json.dumps({**cache, key: record}, indent=1))
    return record["choice"]


def resolve(name: str, device: torch.device | str = "cpu", work: Workload | None = None) -> str:
    """The precision the conv nets run in for ``train.precision = name`` on ``device`` (one of
    :data:`RESOLVED`): ``auto`` is ``fp32`` on CUDA and :func:`resolve_cpu` of ``work`` (default: a ``cpu``
    preset TPC update) on the CPU."""
    validate(name)
    if name != "auto":
        return name
    if torch.device(device).type != "cpu":
        return "fp32"
    return resolve_cpu(work=work or Workload())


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
