"""The scripts: learning curves, the claims and results tables, the README block rewriter, diagnosis, benchmark."""

from __future__ import annotations

import dataclasses
import importlib
import json
from pathlib import Path

import pytest

from tpc_core import checkpoint
from tpc_core.agent import Agent
from tpc_core.config import make_config

SCRIPTS = Path(__file__).resolve().parent.parent / "scripts"


#: Scripts whose logic lives in the package (the script is a thin command line of the module).
PACKAGED = {"learning_curves": "tpc_core.results.curves", "claims": "tpc_core.results.claims",
            "results_table": "tpc_core.results.table", "evaluate_checkpoints": "tpc_core.results.evaluation",
            "readme_blocks": "tpc_core.results.blocks"}


@pytest.fixture
def scripts(monkeypatch):
    monkeypatch.syspath_prepend(str(SCRIPTS))
    return lambda name: importlib.import_module(PACKAGED.get(name, name))


def test_learning_curves_table_counts_runs_reaching_the_target(scripts):
    lc = scripts("learning_curves")

    def card(seed, returns):
        return {"method": "tpc", "seed": seed, "wall_time_s": 600.0,
                "eval": [{"env_steps": 10_000 * (i + 1), "return_mean": r} for i, r in enumerate(returns)]}

    cards = {"a": card(0, [100.0, 300.0]), "b": card(1, [50.0, 200.0])}
    text = lc.table(cards)
    assert "| 20k | 300.0 | 200.0 | 250.0 +- 50.0 |" in text and "10 min" in text
    assert "1 of 2 runs reach a final eval return >= 250" in lc.summary(cards, 250.0)


def test_learning_curves_averages_only_seeds_of_one_setting(scripts):
    lc = scripts("learning_curves")
    from tpc_core.config import make_config, replace, to_dict

    base = make_config("debug")

    def card(cfg, returns):
        return {"method": "tpc", "seed": cfg.train.seed, "wall_time_s": 60.0, "config": to_dict(cfg),
                "eval": [{"env_steps": 10_000, "return_mean": r} for r in returns]}

    seeds = {"s0": card(base, [100.0]), "s1": card(replace(base, train={"seed": 1}), [200.0])}
    assert "| 10k | 100.0 | 200.0 | 150.0 +- 50.0 |" in lc.table(seeds)
    other = replace(base, objective={"negatives": "batch"})
    mixed = {"s0": card(base, [100.0]), "batch": card(other, [200.0])}
    text = lc.table(mixed)
    assert "mean" not in text and "| 10k | 100.0 | 200.0 |" in text


def test_rewrite_block_replaces_only_its_block(scripts, tmp_path):
    rb = scripts("readme_blocks")
    readme = tmp_path / "README.md"
    readme.write_text("top\n<!-- x:begin -->\nold\n<!-- x:end -->\nbottom\n")
    rb.rewrite_block(readme, "x", "new")
    assert readme.read_text() == "top\n<!-- x:begin -->\nnew\n<!-- x:end -->\nbottom\n"
    with pytest.raises(SystemExit, match="lacks the markers"):
        rb.rewrite_block(readme, "y", "new")


def _ship(folder: Path, name: str, method: str, background: str, final: float, reward: float = 1.0,
          provenance: dict | None = None, negatives: str = "step", clips: str | None = None,
          task: str = "cartpole_swingup", preset: str | None = None) -> None:
    cfg = make_config("debug", method)
    agent = checkpoint.build(cfg, 1)  # a world-model agent, or CURL's and DBC's SAC agent
    objective = {"name": cfg.objective.name, "scales": {"reward": reward}, "negatives": negatives}
    config = {"objective": objective, **({"env": {"clips": clips}} if clips else {})}
    card = {"method": method, "task": task, "background": background, "seed": 0,
            "eval": [{"env_steps": 100_000, "return_mean": final}],
            "config": config, "replay_provenance": provenance, **({"preset": preset} if preset else {})}
    checkpoint.save(folder / f"{name}.safetensors", agent, card, optimizer=False, half=True)


def _write_analysis(path: Path, errors: dict[str, tuple[float, float]]) -> None:
    """The part of ``python -m tpc_core.analyze``'s JSON that claim (c) reads: held-out probe fg/bg errors and
    the mean frame's on the same frames."""
    path.write_text(json.dumps({"checkpoints": [
        {"card": {"method": m}, "probe": {"held_out_errors": {"foreground": fg, "background": bg, "frames": 40},
                                          "mean_frame_errors": {"foreground": 0.06, "background": 0.07}}}
        for m, (fg, bg) in errors.items()]}))


def test_claims_from_cards_and_analysis(scripts, tmp_path):
    cl = scripts("claims")
    ckpts = tmp_path / "checkpoints"
    _ship(ckpts, "tpc_none", "tpc", "none", 200.0)
    _ship(ckpts / "seeds", "tpc_none_s1", "tpc", "none", 100.0)  # TPC standard: 150 +- 50 (n=2)
    _ship(ckpts, "dreamer_none", "dreamer", "none", 160.0)
    _ship(ckpts, "spc_none", "spc", "none", 75.0)
    _ship(ckpts, "tpc_video", "tpc", "video", 130.0)
    _ship(ckpts, "dreamer_video", "dreamer", "video", 120.0)
    _ship(ckpts, "tpc_video_r1000", "tpc", "video", 900.0, reward=1000.0)  # not comparable: lambda4 = 1000
    _ship(ckpts, "tpc_random_wm", "tpc", "random", 900.0, provenance={"set": "x"})  # world model only
    _ship(ckpts / "ablations", "tpc_none_x", "tpc", "none", 900.0)  # ablations are not the method
    _ship(ckpts / "negbatch", "tpc_none_nb", "tpc", "none", 240.0, negatives="batch")  # rows of their own
    _ship(ckpts / "negbatch", "spc_none_nb", "spc", "none", 120.0, negatives="batch")
    analysis = tmp_path / "analysis.json"
    errors = {"tpc": (0.01, 0.05), "spc": (0.03, 0.04), "dreamer": (0.02, 0.01)}
    _write_analysis(analysis, errors)

    assert cl.final_returns(ckpts) == {("tpc", "none"): [(100.0, 1), (200.0, 1)], ("dreamer", "none"): [(160.0, 1)],
                                       ("spc", "none"): [(75.0, 1)], ("tpc", "video"): [(130.0, 1)],
                                       ("dreamer", "video"): [(120.0, 1)]}
    assert cl.final_returns(ckpts, negatives="batch") == {
        ("tpc", "none"): [(240.0, 1)], ("spc", "none"): [(120.0, 1)], ("dreamer", "none"): [(160.0, 1)],
        ("dreamer", "video"): [(120.0, 1)]}  # Dreamer has no InfoNCE candidates: it is in both
    every = cl.claims(ckpts, analysis)
    batch = [(text, verdict) for claim, text, verdict in every if cl.BATCH_ROW in claim]
    assert batch == [("tpc 240.0 (n=1, 1 episode each); dreamer 160.0 (n=1, 1 episode each); ratio 1.50",
                      "does not hold"),
                     ("spc 120.0 (n=1, 1 episode each); tpc 240.0 (n=1, 1 episode each); ratio 0.50", "holds")]
    rows = {claim[:3]: (text, verdict) for claim, text, verdict in every
            if not any(k in claim for k in ("lambda4", cl.BATCH_ROW, "corpus", "online", "cheetah"))}
    assert rows["(a)"] == ("tpc 150.0 +- 50.0 (n=2, 1 episode each); dreamer 160.0 (n=1, 1 episode each); "
                           "ratio 0.94", "holds")
    assert rows["(b)"][1] == "does not hold"  # 130 / 120 = 1.08 < 1.2
    paper = next((t, v) for c, t, v in cl.claims(ckpts, analysis) if "lambda4 = 1000" in c)
    assert paper == ("tpc 900.0 (n=1, 1 episode each); dreamer 120.0 (n=1, 1 episode each); ratio 7.50", "holds")
    assert rows["(c)"][1] == "holds" and "tpc fg 0.0100 / bg 0.0500" in rows["(c)"][0]
    assert "mean frame, no information: fg 0.0600 / bg 0.0700; probe MSE on 40 held-out frames" in rows["(c)"][0]
    d = [v for c, _, v in cl.claims(ckpts, analysis) if c.startswith("(d)") and cl.BATCH_ROW not in c]
    assert d == ["holds", "n/a", "n/a"]  # standard: 75 / 150 = 0.5; video, legacy and corpus: SPC not trained
    assert cl.probe_claim(tmp_path / "missing.json") == ("not measured yet", "n/a")
    errors["dreamer"] = (0.005, 0.01)
    _write_analysis(analysis, errors)
    assert cl.probe_claim(analysis)[1] == "does not hold"
    assert "| (a) standard" in cl.table(cl.claims(ckpts, analysis))
    # cheetah_run (checkpoints/cheetah/): its own rows of (a) and (b), never mixed into cartpole's
    cheetah = [r for r in every if "cheetah_run" in r[0]]
    assert [v for _, _, v in cheetah] == ["n/a"] * 3
    for name, method, bg, final, reward in (("tpc_c", "tpc", "none", 90.0, 1.0),
                                            ("dreamer_c", "dreamer", "none", 150.0, 1.0),
                                            ("tpc_cv", "tpc", "video", 88.0, 100.0),
                                            ("dreamer_cv", "dreamer", "video", 10.0, 100.0)):
        _ship(ckpts / "cheetah", name, method, bg, final, reward=reward, negatives="batch", clips="natural",
              task="cheetah_run")
    every = cl.claims(ckpts, analysis)
    cheetah = {c: (t, v) for c, t, v in every if "cheetah_run" in c}
    assert cheetah["(a) cheetah_run: TPC within 20% of Dreamer"] == (
        "tpc 90.0 (n=1, 1 episode each); dreamer 150.0 (n=1, 1 episode each); ratio 0.60", "does not hold")
    assert cheetah["(b) cheetah_run corpus: TPC above Dreamer by >= 20%, both at the paper's lambda4 = 100"] == (
        "tpc 88.0 (n=1, 1 episode each); dreamer 10.0 (n=1, 1 episode each); ratio 8.80", "holds")
    assert next(r for r in every if r[0].startswith("(a) standard"))[1:] == rows["(a)"]  # cartpole's: unchanged

    # a many-episode evaluation of the very file replaces the card's one episode; a stale one is ignored
    ev = scripts("evaluate_checkpoints")
    dreamer = ckpts / "dreamer_none.safetensors"
    results = {ev.key_of(dreamer): {"sha256": ev.checkpoint_hash(dreamer), "mean": 100.0, "episodes": 10}}
    a = next(r for r in cl.claims(ckpts, analysis, results=results) if r[0].startswith("(a)"))
    assert "dreamer 100.0 (n=1, 10 episodes each); ratio 1.50" in a[1] and a[2] == "does not hold"
    results[ev.key_of(dreamer)]["sha256"] = "0" * 64
    assert cl.final_returns(ckpts, results)[("dreamer", "none")] == [(160.0, 1)]


@pytest.mark.slow
def test_evaluate_checkpoints_end_to_end(tmp_path):
    """Real episodes of a debug agent; the second run keeps the result of the unchanged file."""
    import subprocess
    import sys

    path = tmp_path / "a.safetensors"
    checkpoint.save(path, Agent(make_config("debug", "tpc"), 1), {"method": "tpc", "eval_split": "train"},
                    optimizer=False, half=True)
    out = tmp_path / "eval.json"
    cmd = [sys.executable, str(SCRIPTS / "evaluate_checkpoints.py"), str(path), "--episodes", "2", "--out", str(out),
           "--no-progress"]
    first = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert first.returncode == 0, first.stderr
    entry = json.loads(out.read_text())[str(path.resolve())]
    assert entry["episodes"] == 2 and len(entry["returns"]) == 2 and entry["split"] == "train"
    assert abs(entry["mean"] - sum(entry["returns"]) / 2) < 0.01
    assert entry["precision"] == checkpoint.planned_precision(path)  # the run's own (here its preset's auto)
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert again.returncode == 0 and again.stdout.startswith("keep ")
    # another precision is another setting: evaluated again, and recorded
    other = "fp32" if entry["precision"] != "fp32" else "fp32-cl"
    redo = subprocess.run([*cmd, "--precision", other], capture_output=True, text=True, timeout=300)
    assert redo.returncode == 0 and not redo.stdout.startswith("keep ") and f"({other}, " in redo.stdout, redo.stderr
    assert json.loads(out.read_text())[str(path.resolve())]["precision"] == other
    assert subprocess.run([*cmd, "--precision", other], capture_output=True, text=True,
                          timeout=300).stdout.startswith("keep ")
    subprocess.run(cmd, capture_output=True, text=True, timeout=300, check=True)  # back to the run's own
    forced = subprocess.run([*cmd, "--again"], capture_output=True, text=True, timeout=300)
    assert forced.returncode == 0 and not forced.stdout.startswith("keep "), forced.stderr
    # the standard background has no clips: one split stands for both, and nothing is evaluated again
    both = subprocess.run([*cmd, "--splits", "train", "test"], capture_output=True, text=True, timeout=300)
    assert both.returncode == 0 and both.stdout.startswith("keep "), both.stderr
    video = tmp_path / "v.safetensors"
    checkpoint.save(video, Agent(make_config("debug", "tpc", env={"background": "video"}), 1),
                    {"method": "tpc"}, optimizer=False, half=True)
    both = subprocess.run([*cmd[:2], str(video), *cmd[3:], "--splits", "train", "test"], capture_output=True,
                          text=True, timeout=300)
    assert both.returncode == 0 and "(test split; train split " in both.stdout, both.stderr
    entry = json.loads(out.read_text())[str(video.resolve())]
    assert set(entry["splits"]) == {"train", "test"} and entry["splits"]["test"]["mean"] == entry["mean"]
    assert entry["split"] == "test" and str(path.resolve()) in json.loads(out.read_text())
    bad = subprocess.run([*cmd[:2], str(tmp_path / "missing.safetensors")], capture_output=True, text=True,
                         timeout=120)
    assert bad.returncode == 2 and "not found" in bad.stderr


@pytest.mark.slow
def test_mode_action_compares_both_modes_on_the_same_episodes(tmp_path):
    """A wide-std untrained actor: tanh(mean) stays near 0, the likeliest sample sits near +-1, so their
    returns on the same episodes differ (a real difference, not one column printed twice)."""
    import subprocess
    import sys

    import torch

    path = tmp_path / "a.safetensors"
    torch.manual_seed(0)
    checkpoint.save(path, Agent(make_config("debug", "tpc"), 1), {"method": "tpc", "eval_split": "train"},
                    optimizer=False, half=True)
    cmd = [sys.executable, str(SCRIPTS / "mode_action.py"), str(path), "--episodes", "2"]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    head, _, row = res.stdout.strip().splitlines()
    assert head == "| checkpoint | tanh | samples |" and row.startswith("| a |")
    tanh, samples = (float(c.split("+-")[0]) for c in row.strip("|").split("|")[1:])
    assert tanh != samples
    bad = subprocess.run([*cmd[:2], str(tmp_path / "missing.safetensors")], capture_output=True, text=True,
                         timeout=120)
    assert bad.returncode == 2 and "not found" in bad.stderr


def test_claims_on_the_corpus_and_the_online_random_background(scripts, tmp_path):
    """(b) on the source-disjoint corpus (TPC against Dreamer at one reward weight, 1000 and 1, and TPC's
    generalisation), (c) on the online models' probes, (d) SPC against TPC at 1000, (e) only TPC performs on the
    random background, (f) the separately learned reward."""
    cl, ev = scripts("claims"), scripts("evaluate_checkpoints")
    ckpts = tmp_path / "checkpoints"
    corpus = {"negatives": "batch", "clips": "natural"}
    _ship(ckpts / "video_natural", "tpc_v", "tpc", "video", 200.0, reward=1000.0, **corpus)
    _ship(ckpts / "video_natural", "dreamer_v_r1000", "dreamer", "video", 100.0, reward=1000.0, **corpus)
    _ship(ckpts / "video_natural", "spc_v_r1000", "spc", "video", 150.0, reward=1000.0, **corpus)
    _ship(ckpts / "video_natural", "tpc_v1", "tpc", "video", 110.0, **corpus)
    _ship(ckpts / "video_natural", "dreamer_v", "dreamer", "video", 100.0, **corpus)
    _ship(ckpts, "tpc_video_legacy", "tpc", "video", 50.0, reward=1000.0)  # legacy clips: not a corpus run
    _ship(ckpts / "random_online", "tpc_r", "tpc", "random", 150.0, **corpus)
    _ship(ckpts / "random_online", "spc_r", "spc", "random", 80.0, **corpus)
    _ship(ckpts / "random_online", "dreamer_r", "dreamer", "random", 70.0, **corpus)
    _ship(ckpts / "random_online", "sep_r", "tpc_separate_reward", "random", 60.0, **corpus)
    _ship(ckpts / "baselines", "dbc_v", "dbc", "video", 60.0, **corpus)  # model-free: no lambda4
    _ship(ckpts / "baselines", "curl_v", "curl", "video", 150.0, **corpus)
    tpc_v = ckpts / "video_natural" / "tpc_v.safetensors"
    results = {ev.key_of(tpc_v): {"sha256": ev.checkpoint_hash(tpc_v), "mean": 200.0, "episodes": 10,
                                  "split": "test", "splits": {"test": {"mean": 200.0, "returns": [200.0] * 10},
                                                              "train": {"mean": 250.0, "returns": [250.0] * 10}}}}
    quality = tmp_path / "quality.json"
    quality.write_text(json.dumps({"test_frames_in_view": 0.9, "checkpoints": {
        "tpc_r": {"method": "tpc", "errors": {"foreground": 0.01, "background": 0.05},
                  "baseline": {"foreground": 0.06, "background": 0.05}},
        "dreamer_r": {"method": "dreamer", "errors": {"foreground": 0.04, "background": 0.02},
                      "baseline": {"foreground": 0.06, "background": 0.05}}}}))
    rows = {c: (t, v) for c, t, v in cl.claims(ckpts, tmp_path / "none.json", results=results, quality=quality)}
    corpus_rows = [(t, v) for c, (t, v) in rows.items() if c.startswith("(b) corpus")]
    # both at 1000 (the paper's protocol): 200 / 100; both at 1: 110 / 100, short of 1.2
    assert corpus_rows[0] == ("tpc 200.0 (n=1, 10 episodes each); dreamer 100.0 (n=1, 1 episode each); ratio 2.00",
                              "holds")
    assert corpus_rows[1][1] == "does not hold" and "tpc 110.0" in corpus_rows[1][0]
    assert "ratio 1.10" in corpus_rows[1][0]
    # TPC at 1000 against Dreamer at 1: 200 / 100
    assert corpus_rows[2] == ("tpc 200.0 (n=1, 10 episodes each); dreamer 100.0 (n=1, 1 episode each); ratio 2.00",
                              "holds")
    assert corpus_rows[3][1] == "holds" and "ratio 0.80" in corpus_rows[3][0]  # 200 / 250 >= 0.75
    d = next(v for c, v in rows.items() if c.startswith("(d) corpus"))
    assert d == ("spc 150.0 (n=1, 1 episode each); tpc 200.0 (n=1, 10 episodes each); ratio 0.75", "holds")
    online_c = next(v for c, v in rows.items() if c.startswith("(c) random, trained online"))
    assert online_c[1] == "holds" and "tpc fg 0.0100 / bg 0.0500 (n=1)" in online_c[0] and "90%" in online_c[0]
    e = next(v for c, v in rows.items() if c.startswith("(e)"))
    assert e[1] == "holds" and "spc 80.0" in e[0]  # 150 >= 87.6 > 80, 70
    f = next(v for c, v in rows.items() if c.startswith("(f)"))
    assert f == ("tpc_separate_reward 60.0 (n=1, 1 episode each); tpc 150.0 (n=1, 1 episode each)", "does not hold")
    assert cl.online_probe_claim(tmp_path / "missing.json")[1] == "n/a"
    # (h) the model-free baselines under natural video, against TPC at the paper's weight: DBC below the learning
    # line (60 < 87.6) where TPC learns (200); TPC / CURL = 200 / 150 >= 1.2
    h = [v for c, v in rows.items() if c.startswith("(h)")]
    assert h[0] == ("tpc 200.0 (n=1, 10 episodes each); dbc 60.0 (n=1, 1 episode each); ratio 3.33", "holds")
    assert h[1] == ("tpc 200.0 (n=1, 10 episodes each); curl 150.0 (n=1, 1 episode each); ratio 1.33", "holds")
    assert h[2] == ("not trained yet", "n/a")  # the CURL anchor reads the standard background: none here
    assert cl.curl_anchor([(300.0, 10), (400.0, 10)])[1:] == (
        "curl 350.0 +- 50.0 (n=2, 10 episodes each); gap -232.0 (0.60x)", "below the published spread")
    assert cl.curl_anchor([(500.0, 10)])[2] == "within the published spread"
    assert cl.curl_anchor([(800.0, 10)])[2] == "above the published spread"
    # reports that keep the errors over the frames that show the cart are read there
    doc = json.loads(quality.read_text())
    doc["baseline_in_view"] = {"foreground": 0.07, "background": 0.06}
    doc["checkpoints"]["tpc_r"]["errors_in_view"] = {"foreground": 0.03, "background": 0.02}
    doc["checkpoints"]["dreamer_r"]["errors_in_view"] = {"foreground": 0.04, "background": 0.02}
    quality.write_text(json.dumps(doc))
    text, verdict = cl.online_probe_claim(quality)
    assert verdict == "does not hold" and "tpc fg 0.0300 / bg 0.0200" in text and "fg 0.0700 / bg 0.0600" in text
    assert "over the 90% of the test frames that show the cart" in text


def test_results_table_shows_cards_and_current_many_episode_evaluations(scripts, tmp_path):
    rt, ev = scripts("results_table"), scripts("evaluate_checkpoints")
    ckpts = tmp_path / "checkpoints"
    _ship(ckpts, "tpc_none", "tpc", "none", 200.0)
    _ship(ckpts, "tpc_random_wm", "tpc", "random", 900.0, provenance={"set": "x"})
    _ship(ckpts / "ablations", "tpc_none_x", "tpc", "none", 50.0)
    _ship(ckpts / "negbatch", "tpc_none_nb", "tpc", "none", 240.0, negatives="batch")
    _ship(ckpts, "dreamer_none", "dreamer", "none", 160.0)
    (ckpts / "tpc_none.probe-random.safetensors").write_bytes(b"a probe, not a checkpoint")
    path = ckpts / "tpc_none.safetensors"
    results = {ev.key_of(path): {"sha256": ev.checkpoint_hash(path), "mean": 180.0, "std": 5.0, "episodes": 10},
               ev.key_of(ckpts / "ablations" / "tpc_none_x.safetensors"): {"sha256": "stale", "mean": 1.0,
                                                                          "std": 0.0, "episodes": 10}}
    rows = {line.split("|")[1].strip(" `"): line for line in rt.table(ckpts, results).splitlines()[2:]}
    assert set(rows) == {"tpc_none.safetensors", "tpc_random_wm.safetensors", "ablations/tpc_none_x.safetensors",
                         "negbatch/tpc_none_nb.safetensors", "dreamer_none.safetensors"}
    # the InfoNCE candidates: TPC's from its config, none for Dreamer's objective
    assert "| none | 1.0 | step | 0 |" in rows["tpc_none.safetensors"]
    assert "| none | 1.0 | batch | 0 |" in rows["negbatch/tpc_none_nb.safetensors"]
    assert "| none | 1.0 | - | 0 |" in rows["dreamer_none.safetensors"]
    assert "| 200.0 | 200.0 @ 100k | 180.0 ± 5.0 (10 ep.) |" in rows["tpc_none.safetensors"]
    assert "| 0 min | - | train |" in rows["tpc_none.safetensors"]  # a card naming no machine: the CPU column says so
    assert "world model only" in rows["tpc_random_wm.safetensors"] and "900" not in rows["tpc_random_wm.safetensors"]
    assert rows["ablations/tpc_none_x.safetensors"].endswith("| 50.0 | 50.0 @ 100k | - |")  # stale: not shown


def test_diagnose_state_counts_live_code_directions(scripts):
    import numpy as np

    ds = scripts("diagnose_state")
    rng = np.random.default_rng(0)
    live = rng.normal(size=(4, 50, 3)) @ rng.normal(size=(3, 10))  # 3 directions embedded in 10 dims
    assert ds.live_directions(live + 1e-4 * rng.normal(size=live.shape)) == 3
    assert ds.live_directions(rng.normal(size=(4, 50, 10))) >= 9


def test_diagnose_reward_splits_the_head_errors_by_whether_the_agent_is_in_frame(scripts):
    """A step is out of frame when its foreground holds under the share of the first frame's; errors per group
    against a direct computation."""
    import numpy as np

    dr = scripts("diagnose_reward")
    masks = np.zeros((1, 4, 8, 8), bool)
    masks[0, 0, :4] = True  # 32 foreground pixels at the first frame
    masks[0, 1, :2] = True  # 16: half of it
    masks[0, 2, 0, :4] = True  # 4: an eighth (the cart gone, the rails left)
    masks[0, 3] = True  # 64
    assert dr.in_frame(masks, 0.25).tolist() == [[True, True, False, True]]
    assert dr.in_frame(masks, 0.6).tolist() == [[True, False, False, True]]
    for bad in (0.0, 1.0):
        with pytest.raises(ValueError, match="share"):
            dr.in_frame(masks, bad)
    with pytest.raises(ValueError, match="episodes, steps"):
        dr.in_frame(masks[0], 0.25)
    reward = np.array([[1.0, 2.0, 3.0, 5.0]])
    pred = np.array([[1.0, 2.5, 4.0, 4.0]])
    seen = np.array([[True, True, False, True]])
    out = dr.split_errors(pred, reward, {"in": seen, "out": ~seen})
    y, p = np.array([1.0, 2.0, 5.0]), np.array([1.0, 2.5, 4.0])
    assert out["in"]["r2"] == pytest.approx(1 - ((p - y) ** 2).mean() / y.var())
    assert out["in"]["bias"] == pytest.approx((p - y).mean()) and out["in"]["share"] == 0.75
    assert out["out"]["r2"] is None and out["out"]["bias"] == 1.0 and out["out"]["steps"] == 1  # one step: no R^2


def test_diagnose_reward_runs_end_to_end_on_debug_checkpoints(scripts, tmp_path, monkeypatch, capsys,
                                                              debug_checkpoints):
    """Real rollouts of a debug checkpoint's own policy (cartpole_balance): a row per group, the shares in and out
    of frame adding up, the cart's share at the edge, and the JSON written."""
    dr = scripts("diagnose_reward")
    ck = debug_checkpoints(tmp_path / "ck", ("tpc",))["tpc"]
    out = tmp_path / "reward.json"
    monkeypatch.setattr("sys.argv", ["diagnose_reward.py", str(ck), "--episodes", "1", "--burn-in", "2",
                                     "--out", str(out)])
    dr.main()
    printed = capsys.readouterr().out
    assert "in frame" in printed and "cart beyond 90% of the rail" in printed
    (row,) = json.loads(out.read_text())["results"]
    groups = row["groups"]
    assert groups["all"]["share"] == 1.0 and groups["all"]["steps"] == 21 - 2  # the reset frame + 40 env steps / 2
    assert groups["in frame"]["steps"] + groups["out"]["steps"] == groups["all"]["steps"]
    assert 0.0 <= row["cart_at_edge"] <= 1.0 and len(row["returns"]) == 1


def test_bench_agent_times_each_infonce_candidate_set_side_by_side(scripts, capsys, monkeypatch):
    """One row per (method, negatives) for methods with InfoNCE terms, one for Dreamer; ratios to the first."""
    bench = scripts("bench_agent")
    monkeypatch.setattr("sys.argv", ["bench_agent.py", "--preset", "debug", "--methods", "tpc", "dreamer",
                                     "--precisions", "fp32", "--negatives", "step", "batch", "--repeats", "1",
                                     "--threads", "1", "--device", "cpu"])
    bench.main()
    rows = [line.split() for line in capsys.readouterr().out.splitlines() if line.startswith(("tpc ", "dreamer "))]
    assert [(r[0], r[1], r[4]) for r in rows] == [("tpc", "debug", "step"), ("tpc", "debug", "batch"),
                                                  ("dreamer", "debug", "-")]
    assert rows[0][-1] == "1.00x" and rows[2][-1] == "1.00x" and all(float(r[8]) > 0 for r in rows)
    # FLOPs counted and the achieved rate reported against the measured peak
    assert all(float(r[10]) > 0 and float(r[11]) > 0 and r[12].endswith("%") for r in rows)


def test_bench_agent_times_each_screen_candidate_against_its_base(scripts, capsys, monkeypatch, tmp_path):
    """``--screen``: one row per candidate of the sweep's seed-0 runs of each method, the base at 1.00x, each
    candidate's cost per update and per run (times its updates per episode); ``--base`` names the baseline."""
    bench = scripts("bench_agent")
    sweep = tmp_path / "screen.toml"
    sweep.write_text('[sweep]\nruns_dir = "runs/x"\n[defaults]\npreset = "debug"\nsteps = 100\n'
                     '"train.device" = "cpu"\n'
                     '[[run]]\nname = "base_tpc_s0"\nmethod = "tpc"\nseed = 0\n'
                     '[[run]]\nname = "trunc_tpc_s0"\nmethod = "tpc"\nseed = 0\n"model.actor_dist" = "trunc_normal"\n'
                     '[[run]]\nname = "trunc_tpc_s1"\nmethod = "tpc"\nseed = 1\n"model.actor_dist" = "trunc_normal"\n'
                     '[[run]]\nname = "state_tpc_s0"\nmethod = "tpc"\nseed = 0\n"env.obs" = "state"\n')
    monkeypatch.setattr("sys.argv", ["bench_agent.py", "--screen", str(sweep), "--methods", "tpc", "--repeats", "3",
                                     "--threads", "1"])
    bench.main()
    rows = [line.split() for line in capsys.readouterr().out.splitlines() if line.startswith("tpc ")]
    assert [r[1] for r in rows] == ["base", "trunc", "state"] and rows[0][-2:] == ["1.00x", "1.00x"]
    assert rows[2][2] == "fp32"  # a batch of state vectors for the true-state diagnosis, its MLPs in fp32
    assert float(rows[1][3]) > 0 and rows[1][-1] == rows[1][-2]  # the same updates per episode as the base

    sweep.write_text('[sweep]\nruns_dir = "runs/x"\n[defaults]\npreset = "debug"\nsteps = 100\n'
                     '"train.device" = "cpu"\n'
                     '[[run]]\nname = "twohot_tpc_s0"\nmethod = "tpc"\nseed = 0\n'
                     '[[run]]\nname = "replay_tpc_s0"\nmethod = "tpc"\nseed = 0\n"train.updates_per_episode" = 6\n')
    monkeypatch.setattr("sys.argv", ["bench_agent.py", "--screen", str(sweep), "--methods", "tpc", "--repeats", "3",
                                     "--threads", "1", "--base", "twohot"])
    bench.main()
    rows = [line.split() for line in capsys.readouterr().out.splitlines() if line.startswith("tpc ")]
    assert [r[1] for r in rows] == ["twohot", "replay"] and rows[0][-2:] == ["1.00x", "1.00x"]
    from tpc_core.config import make_config

    per_update, per_run = float(rows[1][-2][:-1]), float(rows[1][-1][:-1])
    upe = make_config("debug").train.updates_per_episode
    assert per_run == pytest.approx(per_update * 6 / upe, abs=0.03)  # per run: times its updates per episode
    monkeypatch.setattr("sys.argv", ["bench_agent.py", "--screen", str(sweep), "--methods", "tpc"])
    with pytest.raises(SystemExit, match="no seed-0 tpc run named base_tpc_"):
        bench.main()  # the default base is not in this sweep: a clear error, not a table without ratios


@pytest.mark.slow
def test_bench_revisions_times_another_commit_beside_this_checkout_and_removes_its_worktree(scripts, capsys,
                                                                                              monkeypatch):
    """Both trees time their own code (each child imports its own package), and the worktree is gone after."""
    import subprocess

    root = SCRIPTS.parent
    if subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True).returncode:
        pytest.skip("not a git checkout")

    def worktrees() -> str:
        return subprocess.run(["git", "-C", str(root), "worktree", "list"], capture_output=True, text=True).stdout

    before = worktrees()
    bench = scripts("bench_revisions")
    monkeypatch.setattr("sys.argv", ["bench_revisions.py", "HEAD", "--preset", "debug", "--rounds", "1",
                                     "--updates", "1", "--threads", "1", "--precision", "fp32"])
    bench.main()
    rows = [line.split() for line in capsys.readouterr().out.splitlines() if line.strip().startswith("1 tpc")]
    assert len(rows) == 2 and rows[1][2] == "this"
    assert rows[0][6] == "1.00x" and all(float(r[4]) > 0 for r in rows) and float(rows[1][6][:-1]) > 0
    assert rows[0][-1] == "1.00x" and rows[0][7] == rows[1][7] and int(rows[0][7]) > 0  # the same preset per run
    assert worktrees() == before
    monkeypatch.setattr("sys.argv", ["bench_revisions.py", "no-such-revision"])
    with pytest.raises(SystemExit, match="not a commit"):
        bench.main()


def test_bench_agent_accepts_auto_and_prints_the_machine(scripts, capsys, monkeypatch):
    bench = scripts("bench_agent")
    monkeypatch.setattr("sys.argv", ["bench_agent.py", "--preset", "debug", "--methods", "tpc", "--precisions",
                                     "auto", "fp32", "--repeats", "1", "--threads", "1", "--device", "cpu"])
    bench.main()
    out = capsys.readouterr().out
    assert "native bf16:" in out and "matmul 1024x1024: fp32" in out and "auto resolves to" in out
    rows = [line.split() for line in out.splitlines() if line.startswith("tpc ")]
    assert rows[0][1] == "debug" and rows[0][2].startswith("auto=") and rows[1][2] == "fp32"


def test_fit_probes_add_keeps_the_stored_rows(scripts, tmp_path, monkeypatch, capsys):
    """``--add`` fits only the checkpoints missing from the ``--out`` report; it needs that report."""
    fp = scripts("fit_probes")
    report = tmp_path / "quality.json"
    report.write_text(json.dumps({"checkpoints": {"a.safetensors": {}}}))
    monkeypatch.setattr(fp, "fit_shipped_probes", lambda *a, **k: pytest.fail("nothing should be fitted"))
    monkeypatch.setattr("sys.argv", ["fit_probes.py", str(tmp_path / "a.safetensors"), "--policy", "p.safetensors",
                                     "--add", "--out", str(report)])
    fp.main()
    out = capsys.readouterr().out
    assert "kept from" in out and "a.safetensors" in out and "nothing to fit" in out
    monkeypatch.setattr("sys.argv", ["fit_probes.py", str(tmp_path / "a.safetensors"), "--policy", "p.safetensors",
                                     "--add", "--out", str(tmp_path / "missing.json")])
    with pytest.raises(SystemExit):
        fp.main()
    assert "--add needs --out naming an existing report" in capsys.readouterr().err


def test_screen_table_scores_the_late_evaluations_and_compares_seeds_with_the_baseline(scripts, tmp_path,
                                                                                       monkeypatch):
    """Runs of a screening sweep read from their cards: the score is the episode-weighted mean of the evaluations
    from 40k env steps on; a candidate helps only where its lowest seed beats the baseline's highest."""
    from tpc_core.card import Evaluation

    screen = scripts("screen_table")
    monkeypatch.setattr(screen, "ROOT", tmp_path)
    body = "[sweep]\nruns_dir = \"runs/s\"\nexport_dir = \"runs/s/exports\"\n[defaults]\npreset = \"debug\"\n"
    curves = {"base_tpc_s0": (100, 120), "base_tpc_s1": (150, 130), "trunc_tpc_s0": (300, 400),
              "trunc_tpc_s1": (200, 250)}
    for name in [*curves, "base_tpc_s2"]:  # s2: no folder here, its record stored from another machine
        body += f"\n[[run]]\nname = \"{name}\"\nmethod = \"tpc\"\nseed = {name[-1]}\n"
    (tmp_path / "s.toml").write_text(body)
    agent = Agent(make_config("debug", "tpc"), 1)
    for name, (at40, at50) in curves.items():
        evals = [Evaluation(30_000, 999.0, 0.0, [999.0] * 5), Evaluation(40_000, at40, 0.0, [at40] * 5),
                 Evaluation(50_000, at50, 0.0, [at50] * 5)]
        where = tmp_path / "runs/s" / (f"exports/{name}.safetensors" if name != "trunc_tpc_s1" else
                                       f"{name}/checkpoint.safetensors")
        checkpoint.save(where, agent, {"method": "tpc", "eval": evals, "env_steps": 50_000, "precision": "fp32"},
                        optimizer=False)
    records = screen.run_records(tmp_path / "s.toml", 40_000)
    by = {r["run"]: r for r in records}
    assert by["base_tpc_s0"]["score"] == 110.0 and by["trunc_tpc_s0"]["score"] == 350.0  # 30k left out
    assert by["trunc_tpc_s1"]["state"] == "running" and by["base_tpc_s0"]["state"] == "exported"
    text = screen.table(records)
    assert "| tpc | trunc | s0: 350.0, s1: 225.0 (running) | 287.5 | 2.30x | helps (beyond the spread) |" in text
    assert screen.verdict([100, 300], [150, 200]) == "within the seed spread"
    assert screen.verdict([100, 120], [150, 200]) == "hurts (beyond the spread)"
    assert screen.verdict([500], [150, 200]) == "n=1: may help (a second seed decides)"
    assert screen.verdict([100], [150, 200]) == "n=1: may hurt (a second seed decides)"
    assert screen.verdict([170], [150, 200]) == "within the seed spread (n=1: no second seed can change it)"
    assert screen.verdict([500], [150]) == "n=1: no verdict"
    assert by["base_tpc_s0"]["precision"] == "fp32" and "base_tpc_s2" not in by
    # a stored record stands only for a run with no card here: base_tpc_s0's card wins over its stored record
    stored = {"base_tpc_s2": {**by["base_tpc_s0"], "run": "base_tpc_s2", "seed": 2, "score": 90.0,
                              "state": "running"},  # stopped part-way on its machine
              "base_tpc_s0": {**by["base_tpc_s0"], "score": -1.0}}
    again = {r["run"]: r for r in screen.run_records(tmp_path / "s.toml", 40_000, stored)}
    assert again["base_tpc_s2"]["score"] == 90.0 and again["base_tpc_s0"]["score"] == 110.0
    assert again["base_tpc_s2"]["state"] == "stopped elsewhere" and again["base_tpc_s2"]["elsewhere"]
    assert "elsewhere" not in again["base_tpc_s0"]
    assert "| tpc | base | s0: 110.0, s1: 140.0, s2: 90.0 (stopped elsewhere) | 113.3 | - | baseline |" in \
        screen.table(list(again.values()))
    assert "| tpc | trunc | s0: 350.0, s1: 225.0 (running) | 287.5 | 2.54x | helps (beyond the spread) |" in \
        screen.table(list(again.values()))  # the baseline's mean now (110 + 140 + 90) / 3
    # a run trained outside the sweep (a longer one) joins under a screen name, cut at the screen's steps
    longer = [Evaluation(40_000, 200.0, 0.0, [200.0] * 5), Evaluation(50_000, 100.0, 0.0, [100.0] * 5),
              Evaluation(60_000, 999.0, 0.0, [999.0] * 5)]
    checkpoint.save(tmp_path / "long.safetensors", agent, {"method": "tpc", "seed": 3, "eval": longer,
                                                           "env_steps": 60_000}, optimizer=False)
    (added,) = screen.added_records(["base_tpc_s3=long.safetensors"], 40_000, 50_000)
    assert added["score"] == 150.0 and added["env_steps"] == 50_000 and [e["env_steps"] for e in added["curve"]] \
        == [40_000, 50_000] and added["candidate"] == "base" and added["seed"] == 3
    assert "| tpc | base | s0: 110.0, s1: 140.0, s3: 150.0 | 133.3 | - | baseline |" in screen.table([*records, added])
    for spec, error in (("base_tpc_s1=long.safetensors", "tpc seed 3, not tpc seed 1"),
                        ("base_dreamer_s3=long.safetensors", "tpc seed 3, not dreamer seed 3"),
                        ("base_tpc=long.safetensors", "expected <candidate>_<method>_s<seed>=CHECKPOINT")):
        with pytest.raises(ValueError, match=error):
            screen.added_records([spec], 40_000, 50_000)
    with pytest.raises(ValueError, match="fewer than the screen's 70000"):
        screen.added_records(["base_tpc_s3=long.safetensors"], 40_000, 70_000)


def test_reward_weight_pairs_come_from_the_evaluation_records(tmp_path):
    """A small fake set: one setting at lambda4 = 1 (two seeds) and 1000 (one seed), evaluated on both clip
    splits; another method at one weight only (no pair); a seed at 1000 with another InfoNCE set (another
    setting, left out of the pair)."""
    from tpc_core.card import Evaluation
    from tpc_core.results.evaluation import checkpoint_hash, key_of
    from tpc_core.results.reward_weight import markdown, weight_groups

    folder = tmp_path / "ck"
    results = {}

    def run(name, method, scale, test, train, **objective):
        cfg = make_config("debug", method, env={"background": "video"},
                          objective={"scales": {**make_config("debug", method).objective.scales, "reward": scale},
                                     **objective})
        agent = Agent(cfg, 1)
        path = checkpoint.save(folder / f"{name}.safetensors", agent,
                               {"method": method, "background": "video", "eval_split": "test",
                                "eval": [Evaluation(100, 999.0, 0.0, [999.0])]}, optimizer=False, half=True)
        results[key_of(path)] = {"sha256": checkpoint_hash(path), "split": "test", "mean": test, "episodes": 10,
                                 "splits": {"test": {"mean": test, "returns": [test] * 10},
                                            "train": {"mean": train, "returns": [train] * 10}}}

    run("tpc_r1_s0", "tpc", 1.0, 80.0, 100.0)
    run("tpc_r1_s1", "tpc", 1.0, 100.0, 120.0)
    run("tpc_r1000_s0", "tpc", 1000.0, 180.0, 170.0)
    run("tpc_r1000_step", "tpc", 1000.0, 500.0, 500.0, negatives="batch")  # another setting
    run("dreamer_r1_s0", "dreamer", 1.0, 120.0, 110.0)
    groups = weight_groups(folder, results)
    assert len(groups) == 1
    g = groups[0]
    assert (g.method, g.background, [r.reward_scale for r in g.rows]) == ("tpc", "video", [1.0, 1000.0])
    assert g.rows[0].names == ("tpc_r1_s0", "tpc_r1_s1") and g.rows[0].summary("test") == (90.0, 10.0, 2)
    assert g.rows[1].summary("train") == (170.0, 0.0, 1)
    assert g.verdict().startswith("tpc on cartpole_balance, background video (natural clips): lambda4 = 1000 "
                                  "returns 180.0 (n=1) on the test split, 2.00x the return at lambda4 = 1 (90.0, n=2")
    text = markdown(groups)
    assert "| tpc | cartpole_balance | video (natural clips) | 1 | 110.0 +- 10.0 (n=2) | 90.0 +- 10.0 (n=2) |" in text
    # without a current evaluation record, the card's last evaluation stands in (on its own split only)
    fallback = weight_groups(folder, {})
    assert fallback[0].rows[0].summary("test") == (999.0, 0.0, 2) and fallback[0].rows[0].summary("train") is None

    # the latent and reward-head measures of the same checkpoints, where their record is of this very file
    def effect(name, shift, reward_r2, state_r2, sha=None):
        path = folder / f"{name}.safetensors"
        return key_of(path), {"shift": shift, "reward_r2": reward_r2, "state_r2": state_r2,
                              "sha256": sha or checkpoint_hash(path)}

    effects = dict([effect("tpc_r1_s0", 0.8, -1.0, 0.1), effect("tpc_r1_s1", 0.6, -0.5, 0.3),
                    effect("tpc_r1000_s0", 0.5, 0.5, 0.2), effect("dreamer_r1_s0", 9.0, 9.0, 9.0),
                    effect("tpc_r1000_step", 9.0, 9.0, 9.0, sha="stale")])
    g = weight_groups(folder, results, effects)[0]
    assert g.rows[0].effect("shift") == pytest.approx((0.7, 0.1, 2)) and g.rows[1].effect("reward_r2") == (0.5, 0.0, 1)
    assert g.verdict().endswith("From lambda4 = 1 to 1000: shift (background switch) 0.70 (n=2) -> 0.50 (n=1), "
                                "reward head R² -0.75 (n=2) -> 0.50 (n=1), state R² 0.20 (n=2) -> 0.20 (n=1)")
    assert "| 90.0 +- 10.0 (n=2) | 0.70 +- 0.10 (n=2) | -0.75 +- 0.25 (n=2) | 0.20 +- 0.10 (n=2) |" in markdown([g])
    assert weight_groups(folder, results, {})[0].rows[0].effect("shift") is None  # none measured: no sentence
    assert "From lambda4" not in weight_groups(folder, results, {})[0].verdict()


def _dial_report(rows: dict[str, tuple[str, float, float]], base_bg: float = 0.04, base_fg: float = 0.05) -> dict:
    """A probe report as scripts/fit_probes.py writes it: ``rows`` = {checkpoint: (method, fg, bg)}."""
    base = {"foreground": base_fg, "background": base_bg, "mse": base_bg, "foreground_fraction": 0.01, "frames": 10}
    return {"baseline_in_view": base, "test_frames_in_view": 1.0, "checkpoints": {
        name: {"method": m, "errors_in_view": {**base, "foreground": fg, "background": bg}, "baseline": base,
               "state_r2": {"mlp": {"position[0]": 0.9, "position[1]": 0.7}}} for name, (m, fg, bg) in rows.items()}}


def test_the_dial_claim_reads_the_probe_reports_along_the_dial(tmp_path):
    """Claim (g) from three fake probe reports: TPC keeps the smooth background (bg error 0.3x the mean frame's at
    p = 0) and drops the jumping one (0.95x at p = 1); a TPC that keeps it at p = 1 too does not hold; n/a without
    both ends."""
    from tpc_core.results import claims as cl
    from tpc_core.results import dial

    probes = tmp_path / "probes"
    probes.mkdir()
    for p, (tpc_bg, dreamer_bg) in {0.0: (0.012, 0.008), 0.5: (0.026, 0.01), 1.0: (0.038, 0.02)}.items():
        doc = _dial_report({f"tpc_{dial.label(p)}.safetensors": ("tpc", 0.01, tpc_bg),
                            f"dreamer_{dial.label(p)}.safetensors": ("dreamer", 0.02, dreamer_bg)})
        dial.report_path(p, probes).write_text(json.dumps(doc))
    points = dial.dial_points(dial.load_reports(probes), {"tpc_dial0.safetensors": {"shift": 0.9}})
    by = {(pt.method, pt.p): pt for pt in points}
    assert by[("tpc", 0.0)].bg_ratio == pytest.approx(0.3) and by[("tpc", 1.0)].bg_ratio == pytest.approx(0.95)
    assert by[("tpc", 0.0)].fg_ratio == pytest.approx(0.2) and by[("tpc", 0.0)].state_r2 == pytest.approx(0.8)
    assert by[("tpc", 0.0)].shift == 0.9 and by[("tpc", 0.5)].shift is None and by[("dreamer", 1.0)].n == 1
    numbers, verdict = dial.claim(points)
    assert verdict == "holds" and "tpc: p=0 bg 0.30, shift 0.90 (n=1)" in numbers and "dreamer: p=0 bg 0.20" in numbers
    assert "| tpc | 0.5 | 0.65 | 0.20 | 0.80 | - | 1 |" in dial.markdown(points)
    kept = [dataclasses.replace(pt, bg_ratio=0.4) if pt.method == "tpc" else pt for pt in points]
    assert dial.claim(kept)[1] == "does not hold"
    assert dial.claim([pt for pt in points if pt.p != 1.0])[1] == "n/a" and dial.claim([])[1] == "n/a"
    def g(reports):
        return next(r for r in cl.claims(tmp_path / "ck", tmp_path / "none.json", dial_probes=reports)
                    if r[0].startswith("(g)"))

    assert g(probes)[2] == "holds" and g(tmp_path / "no")[2] == "n/a"


def test_the_dial_shift_is_measured_once_per_file(tmp_path):
    """``measure_shifts``: a world model trained under the dial gets a shift between two draws of its own dial
    (stamped with its sha256); it is not measured again while the file is the same; other backgrounds are
    skipped."""
    from tpc_core.results import dial

    folder = tmp_path / "dial"
    for name, env in (("tpc_dial100", {"background": "dial", "jump_p": 1.0}), ("tpc_none", {"background": "none"})):
        cfg = make_config("debug", "tpc", env=env)
        checkpoint.save(folder / f"{name}.safetensors", Agent(cfg, 1),
                        {"method": "tpc", "background": env["background"]}, optimizer=False, half=True)
    policy = checkpoint.save(tmp_path / "policy.safetensors", Agent(make_config("debug", "tpc"), 1),
                             {"method": "tpc", "background": "none"}, optimizer=False, half=True)
    out = tmp_path / "shifts.json"
    first = dial.measure_shifts(folder, policy, out, episodes=2, progress=False)
    assert set(first) == {"tpc_dial100.safetensors"} and first["tpc_dial100.safetensors"]["setting"] == "dial@1"
    assert first["tpc_dial100.safetensors"]["shift"] > 0
    stamp = out.stat().st_mtime_ns
    assert dial.measure_shifts(folder, policy, out, episodes=2, progress=False) == first
    assert out.stat().st_mtime_ns == stamp
    assert dial.load_shifts(out, tmp_path / "elsewhere") == {}  # records only count for the files they measured


def test_the_competent_targets_read_ten_episode_evaluations_per_seed(tmp_path):
    """Issue 41's targets: 3 seeds per method with a >= 10-episode evaluation each, mean >= 450, none below 300;
    the card's short evaluations do not count; a run of an earlier version of the preset does not count; the checks
    stand beside the old preset's runs."""
    from tpc_core.analysis.cache import checkpoint_hash
    from tpc_core.results import targets as tg
    from tpc_core.results.evaluation import key_of

    new, old = tmp_path / "study", tmp_path / "old"
    results = {}

    def ship(folder, name, method, final, episodes=10, **kw):
        kw.setdefault("preset", "cpu" if folder == new else "cpu_v1")
        _ship(folder, name, method, kw.pop("background", "none"), final, negatives="batch", **kw)
        path = folder / f"{name}.safetensors"
        if episodes:
            split = {"mean": final, "std": 0.0, "returns": [final] * episodes}
            results[key_of(path)] = {"sha256": checkpoint_hash(path), "mean": final, "episodes": episodes,
                                     "splits": {"train": split, "test": split}}

    for seed, value in enumerate((500.0, 560.0, 320.0)):
        ship(new, f"tpc_s{seed}", "tpc", value)
    ship(new, "dreamer_s0", "dreamer", 460.0)
    ship(new, "dreamer_s1", "dreamer", 290.0)
    ship(new, "dreamer_s2", "dreamer", 900.0, episodes=0)  # only the card's one-episode evaluation
    ship(new, "tpc_v2_s0", "tpc", 100.0, preset="cpu_v2")  # the preset's previous version: left out
    ship(new, "tpc_cheetah", "tpc", 200.0, task="cheetah_run", clips="natural")
    ship(old, "tpc_cheetah", "tpc", 85.0, task="cheetah_run", clips="natural")
    ship(old, "tpc_video", "tpc", 140.0, background="video", reward=1000.0, clips="natural")

    tpc, dreamer = tg.targets(new, results)
    assert sorted(tpc.returns) == [320.0, 500.0, 560.0]
    assert tpc.verdict == "met; stretch (>= 600) not met"
    assert sorted(dreamer.returns) == [290.0, 460.0] and dreamer.short == 1
    assert dreamer.verdict == "n/a (2 of 3 seeds evaluated over >= 10 episodes; 1 with fewer: evaluate them)"
    assert tg.Target("x", [610.0, 620.0, 700.0], 0).verdict == "met; stretch met"
    assert tg.Target("x", [700.0, 700.0, 250.0], 0).verdict == "not met (a seed at 250.0 < 300)"
    assert tg.Target("x", [400.0, 400.0, 250.0], 0).verdict == "not met (mean 350.0 < 450, a seed at 250.0 < 300)"
    cheetah, video = tg.checks(new, old, results)
    assert cheetah[1:] == ("200.0 (n=1, 10 episodes each)", "85.0 (n=1, 10 episodes each)")
    assert video[1:] == ("not trained yet", "140.0 (n=1, 10 episodes each)")
    text = tg.markdown(new, old, results)
    assert "| tpc: mean >= 450 over 3 seeds, none below 300 | 460.0 +- " in text and "| tpc_s0 | 0.00 h |" in text
    assert "tpc_v2_s0" not in text
