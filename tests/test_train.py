"""The debug preset trains end to end through the CLI (as a subprocess), reloads, acts, and resumes."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
import torch

from tpc_core import checkpoint, load_agent
from tpc_core.config import make_config
from tpc_core.replay import Replay
from tpc_core.train import CHECKPOINT, build_parser, config_from_args, train

pytestmark = pytest.mark.slow


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "tpc_core.train", *args], capture_output=True, text=True,
                          timeout=300)


def test_debug_preset_trains_through_cli_and_reloads(tmp_path):
    out = tmp_path / "run"
    res = _cli("--preset", "debug", "--out", str(out), "--seed", "3", "--no-tensorboard", "--no-progress")
    assert res.returncode == 0, res.stderr
    assert "done: 120 env steps" in res.stdout
    agent = load_agent(out / CHECKPOINT)
    card = agent.card
    assert (card.preset, card.method, card.task, card.background) == ("debug", "tpc", "cartpole_balance", "none")
    assert card.env_steps == 120 and card.seed == 3 and card.wall_time_s > 0
    assert card.library_versions["torch"] == torch.__version__
    assert "tpc_core.train" in card.command and "--seed 3" in card.command
    assert card.eval and np.isfinite(card.eval[-1].return_mean)
    assert card.updates == agent.updates > 0
    assert 0.1 < card.peak_rss_gib < 24  # a real process's peak memory, in GiB
    lines = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
    assert any("term/tpc" in x for x in lines) and any("eval/return" in x for x in lines)
    assert lines[-1]["sys/peak_rss_gib"] == pytest.approx(card.peak_rss_gib, abs=0.01)
    action, _, _ = agent.act(torch.zeros(1, 64, 64, 3, dtype=torch.uint8))
    assert action.shape == (1, agent.action_dim)


def test_resume_continues_step_count_and_replay(tmp_path):
    out = tmp_path / "run"
    cfg = make_config("debug", "tpc", train={"steps": 120, "device": "cpu"})
    train(cfg, out, progress=False, tensorboard=False)
    first = checkpoint.load(out / CHECKPOINT)[2]
    episodes = len(Replay(out / "replay"))
    assert first["env_steps"] == 120 and episodes == 3
    longer = make_config("debug", "tpc", train={"steps": 200, "device": "cpu"})
    card = train(longer, out, progress=False, tensorboard=False)
    assert card.env_steps == 200 and len(Replay(out / "replay")) == 5
    assert card.updates > first["updates"]
    # each (re)start's machine, from the run's start events: where every figure of the card was measured
    assert [m["env_steps"] for m in card.machines] == [0, 120]
    for m in card.machines:
        assert m["device"] == "cpu" and m["threads"] == 1 and m["precision"] == "fp32" and m["cpu"]
    # a card written before version 4 takes its machines from the run folder when exported
    import dataclasses

    from tpc_core.card import machine_summary

    agent, old_card, counters, _ = checkpoint.load(out / CHECKPOINT)
    checkpoint.save(out / CHECKPOINT, agent, dataclasses.replace(old_card, machines=None), counters)
    _, exported = checkpoint.export(out / CHECKPOINT, tmp_path / "small.safetensors")
    assert exported.machines == card.machines
    summary = machine_summary(exported)  # each distinct machine once, without its flags or trademarks
    assert summary.endswith(", 1 thr.") and ";" not in summary and "(" not in summary
    assert summary.split(",")[0].split()[0] in card.machines[0]["cpu"]
    cpu = card.machines[0]["cpu"].replace("(R)", "").replace("(TM)", "")
    assert machine_summary(exported, flags=True) == f"{cpu}, 1 thr."  # with its cores and vector extensions
    # another config in the same folder is refused instead of silently mixing runs
    with pytest.raises(SystemExit, match=r"another config: --model.units 8 \(the run's: 16\)\. Use a new"):
        train(make_config("debug", "tpc", model={"units": 8}), out, progress=False, tensorboard=False)


def test_flags_override_every_field_and_help_explains_them():
    parser = build_parser()
    args, extra = parser.parse_known_args(["--preset", "debug", "--out", "x", "--model.depth", "8",
                                           "--objective.scales.reward", "1000", "--train.precision", "fp32",
                                           "--objective.smoothing", "false", "--task", "cheetah_run"])
    cfg = config_from_args(args, extra)
    assert cfg.model.depth == 8 and cfg.objective.scales["reward"] == 1000.0
    assert cfg.objective.scales["tpc"] == 1.0 and cfg.objective.smoothing is False
    assert cfg.env.task == "cheetah_run" and cfg.train.precision == "fp32"
    text = parser.format_help()
    assert "--behavior.horizon" in text and "Imagination horizon" in text
    res = _cli("--preset", "debug", "--out", "x", "--objective.scales.bogus", "1")
    assert res.returncode != 0 and "unknown keys" in res.stderr
    res = _cli("--preset", "debug", "--out", "x", "--train.seq_len", "5")  # <= the 5 warm-up steps
    assert res.returncode == 2 and "train.seq_len (5) must exceed objective.warmup (5)" in res.stderr
    res = _cli("--preset", "debug", "--out", "x", "--train.batch", "1")
    assert res.returncode == 2 and "train.batch must be >= 2" in res.stderr


def test_a_run_started_before_a_new_config_field_still_resumes():
    """A stored config without a field added later counts as that field's default; another value does not."""
    from tpc_core.config import to_dict
    from tpc_core.train import _same_run

    wanted = to_dict(make_config("debug", "tpc"))
    old = json.loads(json.dumps(wanted))
    del old["objective"]["negatives"]  # a run from before the option existed
    assert _same_run(old, wanted)
    other = to_dict(make_config("debug", "tpc", objective={"negatives": "batch"}))
    assert not _same_run(old, other)
    assert _same_run({**old, "train": {**old["train"], "steps": 999}}, wanted)  # only steps changed


def test_training_does_not_import_the_analysis_package():
    code = ("import sys, tpc_core.train, tpc_core.evaluation; "
            "bad = sorted(m for m in sys.modules if m.startswith(('tpc_core.analysis', 'app'))); "
            "assert not bad, bad")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr


def test_the_behaviour_learner_resets_every_n_env_steps_once_even_across_a_resume(tmp_path):
    """``behavior.reset_every = 80`` (40-step episodes): a reset at 80 env steps, after that step's evaluation;
    a resumed run does not reset again for the same multiple, resets at the next (160), and never at its last
    step (200: the final checkpoint keeps the trained learner)."""
    for steps in (120, 200):
        cfg = make_config("debug", "tpc", behavior={"reset_every": 80}, train={"steps": steps, "device": "cpu"})
        train(cfg, tmp_path / "run", progress=False, tensorboard=False)
    lines = [json.loads(x) for x in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    resets = [(x["env_steps"], x["resets"]) for x in lines if x.get("event") == "reset_behavior"]
    assert resets == [(80, 1), (160, 2)]
    cfg = make_config("debug", "tpc", behavior={"reset_every": 80}, train={"steps": 80, "device": "cpu"})
    train(cfg, tmp_path / "end", progress=False, tensorboard=False)
    assert not any('"reset_behavior"' in x for x in (tmp_path / "end" / "metrics.jsonl").read_text().splitlines())
    evals = [x["env_steps"] for x in lines if "eval/return" in x]
    assert 80 in evals  # the policy evaluated at 80 env steps is the one trained up to the reset


def test_a_frozen_world_model_stays_fixed_while_the_behaviour_learns(tmp_path):
    """``train.frozen_model``: the run loads another checkpoint's world model and only its actor and value
    change; a checkpoint of another method, another task or another world-model shape is a clear error."""
    source_cfg = make_config("debug", "tpc", train={"steps": 80, "device": "cpu"})
    train(source_cfg, tmp_path / "source", progress=False, tensorboard=False)
    source = tmp_path / "source" / CHECKPOINT
    before = load_agent(source)
    cfg = make_config("debug", "tpc", train={"steps": 120, "device": "cpu", "frozen_model": str(source), "seed": 1})
    card = train(cfg, tmp_path / "frozen", progress=False, tensorboard=False)
    after = load_agent(tmp_path / "frozen" / CHECKPOINT)
    assert card.updates > 0 and card.config["train"]["frozen_model"] == str(source)
    for name, value in before.wm.state_dict().items():
        assert torch.equal(value, after.wm.state_dict()[name]), name
    fresh = checkpoint.build(cfg, after.action_dim)  # the behaviour started fresh and has learned
    assert any(not torch.equal(a, b) for a, b in zip(after.actor.parameters(), fresh.actor.parameters(), strict=True))
    lines = [json.loads(x) for x in (tmp_path / "frozen" / "metrics.jsonl").read_text().splitlines()]
    assert any("loss/actor" in x for x in lines) and not any("grad_norm/model" in x for x in lines)
    longer = make_config("debug", "tpc", train={"steps": 160, "device": "cpu", "frozen_model": str(source), "seed": 1})
    assert train(longer, tmp_path / "frozen", progress=False, tensorboard=False).env_steps == 160  # it resumes
    resumed = load_agent(tmp_path / "frozen" / CHECKPOINT)
    assert all(torch.equal(v, resumed.wm.state_dict()[k]) for k, v in before.wm.state_dict().items())
    for changes, message in [({"method": "dreamer"}, "a tpc model of"), ({"model": {"units": 8}}, "differs from"),
                             ({"env": {"task": "cartpole_swingup"}}, "a tpc model of cartpole_balance")]:
        method = changes.pop("method", "tpc")
        other = make_config("debug", method, train={"steps": 80, "device": "cpu", "frozen_model": str(source)},
                            **changes)
        with pytest.raises(checkpoint.CheckpointError, match=message):
            train(other, tmp_path / f"bad_{method}_{len(changes)}_{message[:5]}", progress=False, tensorboard=False)
    with pytest.raises(ValueError, match="needs a world model"):
        make_config("debug", "curl", train={"frozen_model": str(source)})


def test_print_config_needs_no_run_folder_and_a_run_needs_one(capsys):
    """``--print-config`` prints the resolved preset (README: "--print-config shows them") without ``--out``;
    training without ``--out`` is a usage error."""
    from tpc_core.train import main

    main(["--preset", "cpu", "--method", "tpc", "--print-config"])
    cfg = json.loads(capsys.readouterr().out)
    assert cfg["preset"] == "cpu" and cfg["model"]["actor_dist"] == "trunc_normal"
    assert cfg["behavior"]["collect"] == "sample" and cfg["behavior"]["expl_noise"] == 0.0
    with pytest.raises(SystemExit) as e:
        main(["--preset", "debug"])
    assert e.value.code == 2 and "--out" in capsys.readouterr().err
