"""Speed of one agent update (world model, behaviour) per preset and precision, measured side by side.

    python scripts/bench_agent.py                       # cpu preset: auto vs fp32 vs bf16-conv, tpc and dreamer
    python scripts/bench_agent.py --methods tpc --precisions fp32 fp32-cl bf16-conv auto --repeats 5
    python scripts/bench_agent.py --methods tpc dreamer --precisions auto fp32 fp32-cl bf16-conv auto fp32 \\
        fp32-cl bf16-conv --repeats 3          # auto against the fastest, interleaved (target: within 5%)
    python scripts/bench_agent.py --methods tpc --precisions auto --profile 15      # top ops of one update
    python scripts/bench_agent.py --methods tpc --precisions auto --compile none observe imagine   # torch.compile
    python scripts/bench_agent.py --methods tpc --precisions auto --shapes 32x32 64x16   # batch shapes
    python scripts/bench_agent.py --methods tpc spc --precisions auto --negatives step batch  # InfoNCE sets
    python scripts/bench_agent.py --methods curl dbc --precisions fp32 --shapes 64x4 128x4  # the SAC baselines
    python scripts/bench_agent.py --screen sweeps/competent_screen.toml --repeats 5   # each candidate's update
    python scripts/bench_agent.py --screen sweeps/competent_screen_v2.toml --base twohot   # the second stage
    python scripts/bench_agent.py --presets cpu_v1 cpu --precisions auto --repeats 5   # the old cpu preset and the new

Prints the CPU (model, SIMD flags, whether bf16 is native), this machine's measured matmul rate per dtype,
then per row: seconds per update (world model alone, full update), updates/s, the FLOPs of one update (torch's
flop counter), the achieved GFLOP/s and its share of the fp32 matmul peak, and the ratio to the first row of
the same method. Ratios hold on these noisy machines; absolute times do not.
"""

from __future__ import annotations

import argparse
import itertools
import time

import torch
from torch.utils.flop_counter import FlopCounterMode

from tpc_core import checkpoint
from tpc_core.agent import Agent, frozen
from tpc_core.config import MODEL_FREE, NEGATIVES, make_config
from tpc_core.precision import PRECISIONS, cpu_info, matmul_gflops, resolve, workload

COMPILE = ("none", "observe", "imagine", "both")


def fake_batch(cfg, action_dim: int) -> dict[str, torch.Tensor]:
    """A random batch of the config's shape: uint8 frames, or state vectors where ``env.obs = state``."""
    b, t = cfg.train.batch, cfg.train.seq_len
    if cfg.env.obs == "state":
        from tpc_core.envs.dmc import state_dim

        obs = torch.randn(b, t, state_dim(cfg.env.task))
    else:
        obs = torch.randint(0, 256, (b, t, cfg.env.image_size, cfg.env.image_size, 3), dtype=torch.uint8)
    return {"obs": obs, "action": torch.rand(b, t, action_dim) * 2 - 1, "reward": torch.rand(b, t)}


def parse_shape(text: str) -> tuple[int, int]:
    """``"64x16"`` -> (64, 16): sequences per batch x steps per sequence."""
    try:
        b, t = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"a batch shape is BxT, e.g. 32x32; got {text!r}") from None
    if b < 2 or t < 2:
        raise argparse.ArgumentTypeError(f"batch and sequence length must be >= 2, got {text!r}")
    return b, t


def build(preset: str, method: str, precision: str, device: str, shape: tuple[int, int] | None = None,
          negatives: str | None = None, compile: str = "none") -> tuple[Agent, dict[str, torch.Tensor], float]:
    """An agent, a fake batch on its device, and the seconds of its first two (warm-up, compiling) updates."""
    train = {"precision": precision, "device": device}
    if shape is not None:
        train.update(batch=shape[0], seq_len=shape[1])
    objective = {} if negatives is None else {"negatives": negatives}
    cfg = make_config(preset, method, train=train, objective=objective)
    torch.manual_seed(0)
    agent = checkpoint.build(cfg, 1)  # a world model, or SAC for the model-free baselines (curl, dbc)
    if compile != "none" and cfg.objective.name in MODEL_FREE:
        raise SystemExit(f"--compile {compile} needs a world model; {method} has none")
    if compile in ("observe", "both"):  # the RSSM's filtering loop as one inductor graph (forward and backward)
        agent.wm.rssm.observe = torch.compile(agent.wm.rssm.observe, dynamic=False)
    if compile in ("imagine", "both"):  # the H imagined steps, the actor, reward and value heads and the returns
        agent.imagine_returns = torch.compile(agent.imagine_returns, dynamic=False)
    batch = {k: v.to(agent.device) for k, v in fake_batch(cfg, 1).items()}
    tick = time.perf_counter()
    for _ in range(2):
        agent.train_step(batch)
    return agent, batch, time.perf_counter() - tick


def time_update(agent: Agent, batch: dict[str, torch.Tensor], repeats: int) -> tuple[float, float]:
    """Mean seconds of (world-model update, full update) over ``repeats`` (the first NaN without a world model)."""
    sync = torch.cuda.synchronize if agent.device.type == "cuda" else (lambda: None)
    if not hasattr(agent, "wm"):  # SAC (curl, dbc): the whole update only
        sync()
        tick = time.perf_counter()
        for _ in range(repeats):
            agent.train_step(batch)
        sync()
        return float("nan"), (time.perf_counter() - tick) / repeats
    wm = full = 0.0
    for _ in range(repeats):
        sync()
        tick = time.perf_counter()
        loss, _, _ = agent.model_loss(batch)
        agent._optimize("model", loss, list(agent.wm.parameters()))
        sync()
        wm += time.perf_counter() - tick
        tick = time.perf_counter()
        agent.train_step(batch)
        sync()
        full += time.perf_counter() - tick
    return wm / repeats, full / repeats


def update_flops(agent: Agent, batch: dict[str, torch.Tensor]) -> int:
    """FLOPs of one full update, counted by torch's flop counter (matmuls and convolutions)."""
    counter = FlopCounterMode(display=False)
    with counter:
        agent.train_step(batch)
    return counter.get_total_flops()


def top_ops(agent: Agent, batch: dict[str, torch.Tensor], rows: int) -> str:
    """torch.profiler's table of the ops with the most self CPU time over 2 updates."""
    from torch.profiler import ProfilerActivity, profile

    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for _ in range(2):
            agent.train_step(batch)
    return prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=rows)


def auto_verdict(by_precision: dict[str, list[float]], chosen: str) -> str:
    """How ``auto``'s update compares with the fastest precision measured in the same run (the issue's target:
    within 5%), each precision's rows averaged (a precision named twice gives interleaved rows)."""
    mean = {k: sum(v) / len(v) for k, v in by_precision.items()}
    fastest = min((k for k in mean if k != "auto"), key=mean.get)
    ratio = mean["auto"] / mean[fastest]
    verdict = "within 5%: met" if ratio <= 1.05 else "more than 5% slower: NOT met"
    return (f"{'':10s} -> auto (= {chosen}) {mean['auto']:.3f} s against the fastest, {fastest}, "
            f"{mean[fastest]:.3f} s: {ratio:.3f}x ({verdict})")


def time_acting(preset: str, method: str, steps: int) -> float:
    """Agent steps/s of the mode policy alone (encoder + RSSM step + actor), batch 1."""
    agent = checkpoint.build(make_config(preset, method, train={"device": "cpu"}), 1)
    obs = torch.randint(0, 256, (1, 64, 64, 3), dtype=torch.uint8)
    state = None
    with frozen(agent):
        tick = time.perf_counter()
        for _ in range(steps):
            _, state, _ = agent.act(obs, state, explore=True)
    return steps / (time.perf_counter() - tick)


def screen(path: str, methods: list[str], rounds: int, base_name: str = "base") -> None:
    """Seconds per full update of each candidate of a screen sweep (its seed-0 run of each method, the config
    it trains with), built once and timed in interleaved rounds (the median), against its ``base_name`` run:
    what a candidate costs in wall time, per update and per run (times its updates per episode)."""
    from tpc_core.sweep_file import load_sweep

    print(f"{'method':10s} {'candidate':12s} {'precision':10s} {'full s':>7s} {'vs base':>7s} {'per run':>7s}")
    for method in methods:
        runs = [r for r in load_sweep(path).runs if r.config.method == method and r.config.train.seed == 0]
        if not runs:  # the sweep screens other methods only
            continue
        names = [r.name.rsplit(f"_{method}_", 1)[0] for r in runs]
        if base_name not in names:
            raise SystemExit(f"{path}: no seed-0 {method} run named {base_name}_{method}_* (--base); "
                             f"its candidates: {', '.join(names)}")
        built = {}
        for name, run in zip(names, runs, strict=True):
            torch.manual_seed(0)
            agent = checkpoint.build(run.config, 1)
            batch = fake_batch(run.config, 1)
            for _ in range(2):  # warm-up
                agent.train_step(batch)
            built[name] = (agent, batch, run.config.train.updates_per_episode)
        times: dict[str, list[float]] = {k: [] for k in built}
        for _ in range(rounds):
            for name, (agent, batch, _) in built.items():
                times[name].append(time_update(agent, batch, 1)[1])
        median = {k: sorted(v)[len(v) // 2] for k, v in times.items()}
        base, base_updates = median[base_name], built[base_name][2]
        for name, t in median.items():
            agent, _, updates = built[name]
            print(f"{method:10s} {name:12s} {agent.precision.name:10s} {t:7.3f} {t / base:6.2f}x "
                  f"{t * updates / (base * base_updates):6.2f}x", flush=True)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--presets", "--preset", nargs="+", default=["cpu"],
                   help="Presets to time side by side (each row's speed-up is against the first row of its method).")
    p.add_argument("--methods", nargs="+", default=["tpc", "dreamer"])
    p.add_argument("--precisions", nargs="+", choices=PRECISIONS, default=["auto", "fp32", "bf16-conv"])
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--device", default="auto")
    p.add_argument("--shapes", nargs="+", type=parse_shape, default=[None],
                   help="Batch shapes BxT to time side by side (default: the preset's, per method).")
    p.add_argument("--negatives", nargs="+", choices=NEGATIVES, default=[None],
                   help="InfoNCE candidate sets (objective.negatives) to time side by side, for the methods "
                        "with InfoNCE terms (default: the preset's).")
    p.add_argument("--compile", nargs="+", choices=COMPILE, default=["none"],
                   help="torch.compile variants to time side by side (observe: the RSSM filtering loop; imagine: "
                        "imagination and its returns; both); the "
                        "warm-up column then includes the compile time.")
    p.add_argument("--profile", type=int, default=0, metavar="N",
                   help="Print the N ops with the most self CPU time (torch.profiler) for each row.")
    p.add_argument("--screen", default=None, metavar="SWEEP",
                   help="Instead: each candidate of a screen sweep (its seed-0 run per method) against its base run.")
    p.add_argument("--base", default="base", metavar="NAME",
                   help="With --screen: the baseline's name in the sweep (its runs' names before _<method>_).")
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    if args.screen:
        print(f"cpu: {cpu_info().describe()}; threads {torch.get_num_threads()}")
        return screen(args.screen, args.methods, args.repeats, args.base)
    info = cpu_info()
    peaks = {"fp32": matmul_gflops(torch.float32), "bf16": matmul_gflops(torch.bfloat16)}
    print(f"cpu: {info.describe()}; native bf16: {'yes' if info.native_bf16 else 'no'}")
    print(f"presets {' '.join(args.presets)}, torch {torch.__version__}, threads {torch.get_num_threads()}, "
          f"cuda {torch.cuda.is_available()}")
    print(f"matmul 1024x1024: fp32 {peaks['fp32']:.0f} GFLOP/s, bf16 {peaks['bf16']:.1f} GFLOP/s")
    print(f"{'method':10s} {'preset':7s} {'precision':15s} {'batch':>7s} {'negatives':>9s} {'compile':>7s} "
          f"{'warm s':>7s} {'wm s':>7s} {'full s':>7s} {'upd/s':>6s}"
          f" {'GFLOP':>6s} {'GFLOP/s':>7s} {'%peak':>5s} {'speed-up':>8s}")
    for method, preset in itertools.product(args.methods, args.presets):
        if preset == args.presets[0]:
            base = None
        best = float("inf")
        by_precision: dict[str, list[float]] = {}
        cfg = make_config(preset, method)
        # the preset's set where none is named; Dreamer and CVRL have no InfoNCE set
        sets = [n or cfg.objective.negatives for n in args.negatives] if cfg.objective.name == "tpc" else [None]
        for precision, shape, negatives, comp in itertools.product(args.precisions, args.shapes, sets,
                                                                   args.compile):
            agent, batch, warm = build(preset, method, precision, args.device, shape, negatives, comp)
            wm, full = time_update(agent, batch, args.repeats)
            flops = update_flops(agent, batch)
            base = base or full
            best = min(best, full)
            by_precision.setdefault(precision, []).append(full)
            b, t = shape or (cfg.train.batch, cfg.train.seq_len)
            name = precision if precision != "auto" else f"auto={agent.precision.name}"
            peak = peaks["fp32"] if not agent.precision.bf16 else max(peaks.values())
            rate = flops / full / 1e9
            print(f"{method:10s} {preset:7s} {name:15s} {f'{b}x{t}':>7s} {negatives or '-':>9s} {comp:>7s} {warm:7.1f} "
                  f"{wm:7.3f} {full:7.3f} {1 / full:6.2f} {flops / 1e9:6.1f} {rate:7.1f} "
                  f"{100 * rate / peak:4.0f}% {base / full:7.2f}x", flush=True)
            if args.profile:
                print(top_ops(agent, batch, args.profile), flush=True)
        if "auto" in by_precision and len(by_precision) > 1:
            print(auto_verdict(by_precision, resolve("auto", "cpu", workload(cfg))))
        per_episode = cfg.train.updates_per_episode
        episodes = cfg.train.steps / cfg.env.episode_steps - cfg.train.prefill_episodes
        hours = episodes * per_episode * best / 3600
        print(f"{'':10s} {preset:7s} -> {per_episode} updates per episode, {cfg.train.steps} env steps: "
              f"~{hours:.2f} h of updates at the fastest row's speed")
    print(f"auto resolves to {resolve('auto', 'cpu', workload(make_config(args.presets[0], 'tpc')))} on this CPU "
          "(a tpc update's workload)")
    for method, preset in itertools.product(args.methods, args.presets):
        print(f"acting ({method}, {preset}): {time_acting(preset, method, 200):.0f} agent steps/s (policy only)")


if __name__ == "__main__":
    main()
