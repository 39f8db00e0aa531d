"""train.precision: ``auto`` chosen by the hardware, validated values, equal numbers on the fast path, and a
resumed run that keeps its precision."""

from __future__ import annotations

import json

import pytest
import torch

from tpc_core import checkpoint, precision
from tpc_core.agent import Agent
from tpc_core.config import make_config
from tpc_core.precision import CpuInfo
from tpc_core.train import CHECKPOINT, train

AVX2 = CpuInfo("AMD EPYC (test)", frozenset({"avx", "avx2", "fma"}))
AMX = CpuInfo("Intel Xeon Sapphire Rapids (test)", frozenset({"avx2", "avx512f", "avx512_bf16", "amx_bf16"}))


@pytest.fixture
def machine(monkeypatch, tmp_path):
    """A fake CPU (flags) with fake probe timings; returns a function that sets both and counts probes."""
    monkeypatch.setenv("TPC_CACHE_DIR", str(tmp_path / "cache"))
    probes: list[str] = []

    def set_machine(info: CpuInfo, seconds: dict[str, float]) -> list[str]:
        monkeypatch.setattr(precision, "cpu_info", lambda: info)

        def fake_timer(name: str, work: precision.Workload | None = None):
            def one_pass() -> float:
                probes.append(name)
                value = seconds[name]
                return value(work) if callable(value) else value
            return one_pass

        monkeypatch.setattr(precision, "probe_timer", fake_timer)
        return probes

    return set_machine


def test_cpu_flags_are_read_from_proc_cpuinfo(tmp_path):
    text = "processor\t: 0\nmodel name\t: Test CPU 9000\nflags\t\t: fpu avx2 amx_bf16 amx_tile\n\nprocessor\t: 1\n"
    (tmp_path / "cpuinfo").write_text(text)
    info = precision.cpu_info(str(tmp_path / "cpuinfo"))
    assert info.model == "Test CPU 9000" and info.native_bf16 and "avx2" in info.flags
    assert not precision.cpu_info(str(tmp_path / "missing")).native_bf16


def test_auto_is_fp32_where_bf16_is_not_native_even_if_bf16_measured_faster(machine):
    probes = machine(AVX2, {"fp32": 1.0, "fp32-cl": 0.99, "bf16-conv": 0.1})
    assert precision.resolve("auto") == "fp32"  # channels_last not faster by the 5% margin
    assert "bf16-conv" not in probes  # never a candidate without native bf16


def test_auto_takes_channels_last_where_it_is_faster(machine):
    machine(AVX2, {"fp32": 1.0, "fp32-cl": 0.6})
    assert precision.resolve("auto") == "fp32-cl"


def test_auto_is_bf16_conv_where_bf16_is_native(machine):
    machine(AMX, {"fp32": 1.0, "fp32-cl": 0.6, "bf16-conv": 0.3})
    assert precision.resolve("auto") == "bf16-conv"
    assert precision.resolve("auto", "cuda") == "fp32"  # on a GPU: the paper's fp32


def test_auto_is_cached_per_machine(machine, tmp_path):
    probes = machine(AVX2, {"fp32": 1.0, "fp32-cl": 0.6})
    n = 2 * precision.ROUNDS  # two candidates, interleaved rounds
    assert precision.resolve("auto") == "fp32-cl" and len(probes) == n
    assert precision.resolve("auto") == "fp32-cl" and len(probes) == n  # from the cache: no second probe
    record = next(iter(json.loads((tmp_path / "cache" / "precision.json").read_text()).values()))
    assert record["choice"] == "fp32-cl" and record["seconds"] == {"fp32": 1.0, "fp32-cl": 0.6}
    machine(AMX, {"fp32": 1.0, "fp32-cl": 0.6, "bf16-conv": 0.3})  # another machine: its own entry
    assert precision.resolve("auto") == "bf16-conv" and len(probes) == n + 3 * precision.ROUNDS


def test_the_probe_picks_the_faster_layout_of_noisy_update_like_timings(machine):
    """Timings as the real update's on a 2-core AVX2 EPYC (fp32 1.39-1.49 s, fp32-cl 0.94-1.26 s, with bursts of
    load from elsewhere): interleaved rounds and the best of each pick fp32-cl, whatever round a burst hits."""
    import random

    base = {"fp32": 1.39, "fp32-cl": 0.94}

    def noisy(name, rng):
        return lambda work: base[name] * rng.uniform(1.0, 1.08) * (1.6 if rng.random() < 0.3 else 1.0)

    for seed in range(20):
        rng = random.Random(seed)
        probes = machine(AVX2, {n: noisy(n, rng) for n in base})
        probes.clear()
        assert precision.measure(AVX2)["choice"] == "fp32-cl", seed
        assert probes[:4] == ["fp32", "fp32-cl", "fp32", "fp32-cl"]  # interleaved


def test_the_probe_times_the_workload_of_the_update_it_is_chosen_for(machine):
    """The first probe (an encoder on 128 frames) chose fp32 where the update (1,024 frames) ran faster in fp32-cl:
    the agent now probes its own update's frames, and a Dreamer update adds its decoder."""
    seen: list[precision.Workload] = []

    def layout(name):  # channels_last pays off only at the update's batch
        def seconds(work):
            seen.append(work)
            return (0.08 if name == "fp32" else 0.082) if work.frames <= 128 else (1.4 if name == "fp32" else 0.95)
        return seconds

    machine(AVX2, {"fp32": layout("fp32"), "fp32-cl": layout("fp32-cl")})
    assert precision.resolve("auto", work=precision.Workload(frames=128)) == "fp32"
    cfg = make_config("cpu", "tpc")
    assert Agent(cfg, 1, device="cpu").precision.name == "fp32-cl"
    assert seen[-1] == precision.Workload(16, 1024, 0, 64) == precision.workload(cfg)
    dreamer = precision.workload(make_config("cpu", "dreamer"))
    assert dreamer.decoder_feat == 230 and dreamer.frames == 16 * 32
    assert precision.workload(make_config("paper", "tpc")).frames == precision.MAX_PROBE_FRAMES


def test_a_cache_entry_of_the_previous_probe_is_measured_again(machine, tmp_path):
    probes = machine(AVX2, {"fp32": 1.0, "fp32-cl": 0.6})
    work = precision.Workload()
    key = precision._machine_key(AVX2, work)
    cache = tmp_path / "cache" / "precision.json"
    cache.parent.mkdir(parents=True)
    cache.write_text(json.dumps({key: {"choice": "fp32", "seconds": {"fp32": 0.075, "fp32-cl": 0.082}}}))
    assert precision.resolve("auto") == "fp32-cl" and len(probes) == 2 * precision.ROUNDS  # re-measured
    record = json.loads(cache.read_text())[key]
    assert record["probe"] == precision.PROBE_VERSION and record["workload"] == work.describe()
    assert precision.resolve("auto") == "fp32-cl" and len(probes) == 2 * precision.ROUNDS  # now a hit


def test_the_real_probe_is_short_and_picks_a_candidate(tmp_path, monkeypatch):
    monkeypatch.setenv("TPC_CACHE_DIR", str(tmp_path))
    record = precision.measure(work=precision.Workload(depth=4, frames=64, decoder_feat=8))
    assert record["choice"] in precision.candidates(precision.cpu_info())
    assert sum(record["seconds"].values()) < 5
    with pytest.raises(ValueError, match="positive sizes"):
        precision.Workload(frames=0)


def test_an_unknown_precision_is_a_clear_error_naming_the_valid_ones():
    with pytest.raises(ValueError, match=r"train.precision must be one of auto, fp32, fp32-cl, bf16-conv; "
                                         r"got 'bf16conv'"):
        make_config("debug", "tpc", train={"precision": "bf16conv"})
    with pytest.raises(ValueError, match="train.precision"):
        Agent(make_config("debug", "tpc"), 1, device="cpu", precision="fp16")


def test_presets_default_to_auto():
    assert make_config("cpu", "tpc").train.precision == "auto"
    assert make_config("paper", "tpc").train.precision == "auto"


def _loss_and_grads(name: str, method: str) -> tuple[torch.Tensor, list[torch.Tensor]]:
    torch.manual_seed(0)
    cfg = make_config("debug", method)
    agent = Agent(cfg, 1, device="cpu", precision=name)
    g = torch.Generator().manual_seed(1)
    batch = {"obs": torch.randint(0, 256, (4, 8, 64, 64, 3), dtype=torch.uint8, generator=g),
             "action": torch.rand(4, 8, 1, generator=g) * 2 - 1, "reward": torch.rand(4, 8, generator=g)}
    torch.manual_seed(2)  # the same smoothing and target noise on both paths
    loss, _, _ = agent.model_loss(batch)
    loss.backward()
    return loss.detach(), [p.grad for p in agent.wm.parameters()]


@pytest.mark.parametrize("method", ["tpc", "dreamer"])
def test_the_channels_last_path_gives_the_plain_paths_loss_and_gradients(method):
    plain_loss, plain = _loss_and_grads("fp32", method)
    fast_loss, fast = _loss_and_grads("fp32-cl", method)
    torch.testing.assert_close(fast_loss, plain_loss, rtol=1e-5, atol=1e-5)
    assert len(fast) == len(plain)
    for a, b in zip(fast, plain, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5)


def test_a_resumed_run_keeps_its_precision_unless_told_otherwise(tmp_path):
    out = tmp_path / "run"
    train(make_config("debug", "tpc", train={"steps": 80, "precision": "fp32-cl"}), out, progress=False,
          tensorboard=False)
    assert checkpoint.read_card(out / CHECKPOINT).precision == "fp32-cl"
    # resumed with the preset's value ("auto"): the precision it started with
    card = train(make_config("debug", "tpc", train={"steps": 120, "precision": "auto"}), out, progress=False,
                 tensorboard=False)
    assert card.precision == "fp32-cl" and card.env_steps == 120
    starts = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines() if '"event"' in x]
    assert [s["precision"] for s in starts] == ["fp32-cl", "fp32-cl"]
    assert starts[1]["precision_config"] == "auto" and starts[0]["cpu"]
    # told otherwise: the named precision
    card = train(make_config("debug", "tpc", train={"steps": 160, "precision": "fp32"}), out, progress=False,
                 tensorboard=False)
    assert card.precision == "fp32"
    assert checkpoint.load(out / CHECKPOINT, resume=True)[0].precision.name == "fp32"


def test_a_checkpoint_from_before_auto_resumes_in_its_stored_precision():
    from tpc_core.card import TrainingCard

    cfg = make_config("debug", "tpc", train={"precision": "bf16-conv"})
    assert checkpoint.run_precision(TrainingCard.for_config(cfg), cfg) == "bf16-conv"  # an old card: no precision
    plain = make_config("debug", "tpc")
    assert checkpoint.run_precision(TrainingCard.for_config(plain, precision="fp32-cl"), plain) == "fp32-cl"
    auto = make_config("debug", "tpc", train={"precision": "auto"})
    assert checkpoint.run_precision(TrainingCard.for_config(auto), auto) == "auto"


def test_an_agent_loads_in_the_precision_its_run_trained_in_when_asked(tmp_path):
    path = tmp_path / "a.safetensors"
    agent = Agent(make_config("debug", "tpc", train={"precision": "fp32-cl"}), 1)
    checkpoint.save(path, agent, {"method": "tpc", "precision": "fp32-cl"}, optimizer=False, half=True)
    assert checkpoint.planned_precision(path) == "fp32-cl"  # from the metadata alone
    assert checkpoint.planned_precision(path, "fp32") == "fp32"
    assert checkpoint.load_agent(path, precision=checkpoint.RUN).precision.name == "fp32-cl"
    assert checkpoint.load_agent(path, precision="fp32").precision.name == "fp32"
    with pytest.raises(ValueError, match="train.precision must be one of"):
        checkpoint.planned_precision(path, "bf16")
