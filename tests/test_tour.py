"""The tour, the learning curves and the theory figure without a browser: the training history a card keeps,
grouping seeds, Dreamer's published curve, clear messages for mixed tasks and missing records, and every tour
step's figure, verdict and settings. Debug checkpoints are trained on the fly (seconds)."""

from __future__ import annotations

import dataclasses
import json
import math
import shutil
import warnings
from pathlib import Path

import pytest

from app import handlers as h
from app import tour
from app.catalog import AppError, Catalog
from app.handlers import AppContext
from app.jobs import TrainJobs
from app.session import Session
from tpc_core import checkpoint
from tpc_core.card import Evaluation, from_metrics, history_from_metrics

pytestmark = pytest.mark.filterwarnings("ignore::Warning:gradio.queueing")


def recard(src: Path, dst: Path, **fields) -> Path:
    """A copy of a checkpoint whose card has ``fields`` changed (the weights as they were)."""
    agent, card, counters, rng = checkpoint.load(src)
    dst.parent.mkdir(parents=True, exist_ok=True)
    return checkpoint.save(dst, agent, dataclasses.replace(card, **fields), counters, rng)


def quiet(fn, *args):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        return fn(*args)


@pytest.fixture(scope="module")
def folder(tmp_path_factory, debug_checkpoints, debug_random_checkpoints) -> Path:
    """tpc (2 seeds), spc, dreamer on the debug task's standard background; tpc/spc/dreamer under random."""
    root = tmp_path_factory.mktemp("tour") / "checkpoints"
    made = debug_checkpoints(root, ("tpc", "spc", "dreamer"))
    card = checkpoint.read_card(made["tpc"])
    shifted = [Evaluation(e.env_steps, e.return_mean + 10.0, 0.0, [e.return_mean + 10.0]) for e in card.eval]
    recard(made["tpc"], root / "seeds" / "debug_tpc_s1.safetensors", seed=1, eval=shifted)
    for m, path in debug_random_checkpoints.items():
        shutil.copy2(path, root / f"debug_{m}_random.safetensors")
    return root


@pytest.fixture(scope="module")
def ctx(folder, tmp_path_factory) -> AppContext:
    import torch

    torch.set_num_threads(1)
    catalog = Catalog(folder)
    return AppContext(catalog, Session(catalog), TrainJobs(tmp_path_factory.mktemp("runs"), catalog))


def path(ctx: AppContext, name: str) -> str:
    return next(i.path for i in ctx.catalog.checkpoints() if i.name == name)


# ---------------------------------------------------------------------------------------- history
def test_a_card_keeps_the_infonce_terms_and_their_bounds(debug_checkpoints, tmp_path):
    made = debug_checkpoints(tmp_path, ("tpc",))
    hist = checkpoint.read_card(made["tpc"]).history
    steps = hist["env_steps"]
    assert steps == sorted(steps) and len(steps) >= 2 and len(hist["term/tpc"]) == len(steps)
    k = {round(b, 6) for b in hist["bound/tpc"] if b is not None}
    assert len(k) == 1 and next(iter(k)) > 0  # log K: one candidate count through the run
    assert all(t is None or t <= next(iter(k)) + 1e-6 for t in hist["term/tpc"])  # InfoNCE never exceeds log K
    out, card = checkpoint.export(made["tpc"], tmp_path / "compact.safetensors")
    assert checkpoint.read_card(out).history == hist


def test_history_from_metrics_keeps_the_last_row_per_step_and_skips_junk(tmp_path):
    log = tmp_path / "metrics.jsonl"
    log.write_text("\n".join([
        json.dumps({"env_steps": 0, "event": "start", "precision": "fp32"}),
        json.dumps({"env_steps": 1000, "term/tpc": 1.0, "bound/tpc": 2.0, "loss/model": 5.0, "actor/mean_abs": 4.9}),
        json.dumps({"env_steps": 2000, "term/tpc": 1.5, "bound/tpc": 2.0}),
        json.dumps({"env_steps": 2000, "term/tpc": 1.7, "bound/tpc": 2.0, "eval/return": 50.0}),  # resumed
        json.dumps({"env_steps": 3000, "speed/env_fps": 100.0}),
        '{"env_steps": 4000, "term/t',  # a crash mid-line
    ]))
    hist = history_from_metrics(log)
    assert hist == {"env_steps": [1000.0, 2000.0], "bound/tpc": [2.0, 2.0], "eval/return": [None, 50.0],
                    "term/tpc": [1.0, 1.7], "actor/mean_abs": [4.9, None]}
    assert history_from_metrics(tmp_path / "missing.jsonl") is None
    assert from_metrics(log) == (hist, [{"env_steps": 0, "precision": "fp32"}])  # one read gives both
    assert from_metrics(tmp_path / "missing.jsonl") == (None, None)


def test_export_takes_a_missing_history_from_the_run_folder(debug_checkpoints, tmp_path):
    made = debug_checkpoints(tmp_path / "src", ("tpc",))
    run = tmp_path / "run"
    old = recard(made["tpc"], run / "checkpoint.safetensors", history=None)
    (run / "metrics.jsonl").write_text(json.dumps({"env_steps": 500, "term/tpc": 0.5, "bound/tpc": math.log(8)}))
    out, _ = checkpoint.export(old, tmp_path / "compact.safetensors")
    assert checkpoint.read_card(out).history["term/tpc"] == [0.5]


# ---------------------------------------------------------------------------------------- learning curves
def test_learning_curves_average_seeds_beside_the_published_curve(ctx):
    paths = [path(ctx, "debug_tpc"), path(ctx, "seeds/debug_tpc_s1"), path(ctx, "debug_dreamer")]
    fig, status = h.learning_curves(ctx, paths)
    names = [t.name for t in fig.data if t.name]
    tpc = next(t for t in fig.data if t.name and t.name.startswith("tpc"))
    assert "(n=2 seeds)" in tpc.name and any(n.startswith("dreamer") and "(n=1 seed)" in n for n in names)
    cards = [checkpoint.read_card(p) for p in paths[:2]]
    first = [c.eval[0].return_mean for c in cards]
    assert tpc.y[0] == pytest.approx(sum(first) / 2)  # the mean over the two seeds
    assert any(t.fill == "toself" for t in fig.data)  # the spread band
    published = next(t for t in fig.data if t.name and "published" in t.name)
    assert published.x[0] == 5 and len(published.x) >= 2 and "danijar/dreamer" in status  # cartpole_balance


def test_learning_curves_say_what_they_cannot_draw(ctx, folder):
    other = recard(folder / "debug_tpc.safetensors", folder / "other" / "debug_tpc_cheetah.safetensors",
                   task="cheetah_run")
    blank = recard(folder / "debug_spc.safetensors", folder / "other" / "debug_spc_noeval.safetensors", eval=[])
    try:
        _, status = quiet(h.learning_curves, ctx, [path(ctx, "debug_tpc"), path(ctx, "other/debug_tpc_cheetah")])
        assert status.startswith("⚠️") and "2 tasks (cartpole_balance, cheetah_run)" in status
        _, status = quiet(h.learning_curves, ctx, [path(ctx, "other/debug_spc_noeval")])
        assert status.startswith("⚠️ none of the selected checkpoints recorded an evaluation")
        fig, status = h.learning_curves(ctx, [path(ctx, "debug_tpc"), path(ctx, "other/debug_spc_noeval")])
        assert "No evaluation recorded (left out): other/debug_spc_noeval" in status
        _, status = quiet(h.learning_curves, ctx, ["/etc/passwd"])
        assert "unknown checkpoint" in status
        _, status = quiet(h.learning_curves, ctx, [])
        assert "choose between 1 and 8" in status
    finally:
        other.unlink()
        blank.unlink()


def test_learning_curves_name_what_tells_two_presets_apart(ctx, folder):
    """The same method, background and preset name before and after a preset change: the legend says which
    fields differ, so the old and the new preset can stand side by side."""
    card = checkpoint.read_card(folder / "debug_tpc.safetensors")
    config = json.loads(json.dumps(card.config))
    config["behavior"]["return_norm"] = "percentile"
    config["behavior"]["actor_entropy"] = 3e-4
    config["train"]["eval_episodes"] = 5
    new = recard(folder / "debug_tpc.safetensors", folder / "other" / "debug_tpc_new.safetensors", config=config)
    try:
        fig, status = h.learning_curves(ctx, [path(ctx, "debug_tpc"), path(ctx, "other/debug_tpc_new")])
        episodes = {row.split(" | ")[-2] for row in status.splitlines() if row.startswith("| tpc")}
        assert episodes == {"1", "5"}, status  # the episodes per evaluation of each preset's runs
        assert "| episodes per evaluation | checkpoints |\n|---|---|---|---|---|\n" in status, status
        names = sorted(t.name for t in fig.data if t.name and t.name.startswith("tpc"))
        old_entropy = card.config["behavior"]["actor_entropy"]
        assert names == sorted([
            f"tpc · bg none · λ4=1 · debug (behavior.actor_entropy={old_entropy}, behavior.return_norm=none) "
            "(n=1 seed)",
            "tpc · bg none · λ4=1 · debug (behavior.actor_entropy=0.0003, behavior.return_norm=percentile) "
            "(n=1 seed)"]), names
    finally:
        new.unlink()


def test_theory_draws_each_term_against_log_k(ctx, folder):
    fig, status = h.theory(ctx, [path(ctx, "debug_tpc"), path(ctx, "debug_dreamer")])
    names = [t.name for t in fig.data]
    assert "debug_tpc tpc" in names and "log K (debug_tpc)" in names
    history = ctx.catalog.card(path(ctx, "debug_tpc")).history
    traces = {t.name: t for t in fig.data if t.xaxis in (None, "x")}  # the left panel: the temporal term
    for trace, key in (("debug_tpc tpc", "term/tpc"), ("log K (debug_tpc)", "bound/tpc")):
        kept = [(s, v) for s, v in zip(history["env_steps"], history[key], strict=True) if v is not None]
        assert kept, key
        assert list(traces[trace].x) == pytest.approx([s / 1000 for s, _ in kept]), trace
        assert list(traces[trace].y) == pytest.approx([v for _, v in kept]), trace
    assert "Left out (no InfoNCE history): debug_dreamer" in status and "of its bound log K" in status
    fig, status = quiet(h.theory, ctx, [path(ctx, "debug_dreamer")])
    assert status.startswith("Nothing to draw") and "no InfoNCE term" in status
    # never an empty view while the listing can draw it: the TPC-family checkpoints that recorded the terms
    assert "Shown instead, the listed checkpoints that recorded them (" in status and "debug_tpc" in status
    assert any(t.name == "debug_tpc tpc" for t in fig.data)
    old = recard(folder / "debug_tpc.safetensors", folder / "other" / "debug_tpc_old.safetensors", history=None)
    try:
        _, status = quiet(h.theory, ctx, [path(ctx, "other/debug_tpc_old")])
        assert "no training history in the card" in status
    finally:
        old.unlink()


# ---------------------------------------------------------------------------------------- tour
def test_every_tour_step_has_a_figure_a_verdict_and_settings(ctx):
    listed = {i.path for i in ctx.catalog.checkpoints()}
    for step in tour.STEPS:
        plot, image, caption, verdict, status = h.tour_step(ctx, step.key)
        assert status == "", f"{step.key}: {status}"
        assert plot["visible"] != image["visible"], f"{step.key}: shows exactly one of plot and image"
        shown = plot if plot["visible"] else image
        assert shown["value"] is not None, f"{step.key}: empty figure"
        assert verdict.startswith("**Measured"), f"{step.key}: {verdict}"
        if step.claims:
            assert all(f"· {p}" in verdict for p in step.claims)
        values = h.tour_settings(ctx, step.key)
        assert values.pop("tab") == step.tab and "note" not in values  # online random-background runs listed
        for key, value in values.items():
            assert key.split("-")[0] == step.tab or (step.tab == "curves" and key.startswith("curves"))
            for p in (value if isinstance(value, list) else [value]):
                if isinstance(p, str) and p.endswith(".safetensors"):
                    assert p in listed


def test_tour_verdicts_are_the_claims_rows(ctx):
    from tpc_core.results.claims import claims

    rows = claims(ctx.catalog.checkpoint_dir, Path("/nonexistent"), tour.RANDOM_RETURN, {}, Path("/nonexistent"))
    _, _, _, verdict, _ = h.tour_step(ctx, "a")
    for claim, numbers, outcome in rows:
        if claim.startswith("(a)"):
            assert f"**{outcome}** · {claim}: {numbers}" in verdict


def test_tour_probe_step_reconstructs_the_random_background_models(ctx):
    _, image, caption, _, _ = h.tour_step(ctx, "c")
    assert image["visible"] and image["value"].ndim == 3
    assert "| tpc |" in caption and "| dreamer |" in caption and "foreground MSE" in caption
    values = h.tour_settings(ctx, "c")
    assert values["probes-background"] == "random" and len(values["probes-checkpoints"]) == 3


def test_tour_refuses_unknown_steps_and_explains_missing_runs(ctx, tmp_path):
    *_, status = quiet(h.tour_step, ctx, "z")
    assert status.startswith("⚠️ tour step must be one of: a, b, c, d, e, theory")
    with pytest.raises(AppError, match="tour step must be one of"):
        h.tour_settings(ctx, ["a"])
    empty = Catalog(tmp_path / "none")
    bare = AppContext(empty, Session(empty), TrainJobs(tmp_path / "runs", empty))
    *_, status = quiet(h.tour_step, bare, "a")
    assert "does not exist" in status
    plot, image, caption, verdict, _ = h.tour_step(ctx, "e")  # no online random-background run of the corpus
    assert "not trained" in str(plot["value"].layout.xaxis) or "not trained" in json.dumps(plot["value"].to_dict())
    assert "n/a" in verdict


def test_returns_figure_marks_runs_not_trained_and_draws_seeds():
    fig = tour.returns_figure([("TPC", "s", [(100.0, 10), (120.0, 10)]), ("SPC", "s", None)], "t", (73, "random"))
    bars = fig.data[0]
    assert list(bars.x) == ["TPC", "SPC (not trained)"] and bars.y[0] == pytest.approx(110.0)
    assert bars.error_y.array[0] == pytest.approx(10.0) and list(fig.data[1].y) == [100.0, 120.0]


# ---------------------------------------------------------------------------------------- through the API
@pytest.fixture(scope="module")
def server(tmp_path_factory, debug_checkpoints, free_port):
    """A live app on debug TPC and Dreamer, a TPC relabelled as another task, and one with no evaluation."""
    from app.__main__ import create, launch, shutdown

    root = tmp_path_factory.mktemp("tour-api")
    folder = root / "checkpoints"
    made = debug_checkpoints(folder, ("tpc", "dreamer"))
    recard(made["tpc"], folder / "debug_tpc_cheetah.safetensors", task="cheetah_run")
    recard(made["tpc"], folder / "debug_tpc_noeval.safetensors", eval=[])
    demo, app_ctx = create(folder, root / "runs", viser_port=free_port())
    port = free_port()
    launch(demo, app_ctx, "127.0.0.1", port)
    yield f"http://127.0.0.1:{port}/", folder
    shutdown(demo, app_ctx)


def test_curves_theory_and_tour_through_gradio_client(server):
    from gradio_client import Client

    url, folder = server
    client = Client(url, verbose=False)
    names = set(client.view_api(return_format="dict", print_info=False)["named_endpoints"])
    assert {"/curves", "/theory", "/tour_step", "/tour_open"} <= names
    tpc, dreamer = str(folder / "debug_tpc.safetensors"), str(folder / "debug_dreamer.safetensors")
    plot, status = client.predict([tpc, dreamer], api_name="/curves")
    assert plot["type"] == "plotly" and "Dreamer as published" in status and "| tpc · bg none" in status
    _, status = client.predict([tpc, str(folder / "debug_tpc_cheetah.safetensors")], api_name="/curves")
    assert status.startswith("⚠️ the selected checkpoints are of 2 tasks")
    _, status = client.predict([str(folder / "debug_tpc_noeval.safetensors")], api_name="/curves")
    assert status.startswith("⚠️ none of the selected checkpoints recorded an evaluation")
    plot, status = client.predict([tpc, str(folder / "debug_tpc_noeval.safetensors")], api_name="/curves")
    assert plot["type"] == "plotly" and "No evaluation recorded (left out): debug_tpc_noeval" in status
    plot, status = client.predict([tpc], api_name="/theory")
    assert plot["type"] == "plotly" and "of its bound log K" in status
    _, status = client.predict([dreamer], api_name="/theory")
    assert status.startswith("Nothing to draw") and "no InfoNCE term" in status and "Shown instead" in status
    _, status = client.predict(["/etc/passwd"], api_name="/theory")
    assert "unknown checkpoint" in status
    plot, image, caption, verdict, status = client.predict("a", api_name="/tour_step")
    assert status == "" and verdict.startswith("**Measured verdict**")
    assert plot["visible"] and plot["value"]["type"] == "plotly" and not image["visible"]  # updates: shown, hidden
    with pytest.raises(Exception, match="not in the list of choices"):  # gradio's own check of the radio
        client.predict("nope", api_name="/tour_step")


def test_the_rollout_of_step_e_says_when_it_is_a_stand_in(folder, tmp_path):
    """Without an online random-background TPC, step (e) opens a stand-in and says what it is."""
    only = tmp_path / "checkpoints"
    only.mkdir()
    shutil.copy2(folder / "debug_tpc.safetensors", only / "debug_tpc.safetensors")
    values = tour.settings(Catalog(only), "e")
    assert values["rollout-checkpoint"].endswith("debug_tpc.safetensors")
    assert "No TPC agent trained online under the random background" in values["note"]


def test_the_random_background_comparison_keeps_one_training_regime(ctx):
    """Step (c) compares agents trained online while they cover as many of TPC, SPC and Dreamer as the world
    models trained on fixed episodes; one online TPC alone does not displace the three world models."""
    base = list({i.method: i for i in ctx.catalog.checkpoints() if i.method in ("tpc", "spc", "dreamer")}.values())
    assert len(base) == 3
    fixed = [dataclasses.replace(i, name=f"{i.method}_wm", path=f"{i.method}_wm.safetensors", background="random",
                                 world_model_only=True) for i in base]
    online = [dataclasses.replace(i, name=f"random_online/{i.method}", path=f"random_online/{i.method}.safetensors",
                                  background="random", world_model_only=False) for i in base]
    tpc_online = [o for o in online if o.method == "tpc"]
    assert sorted(tour._random_trio([*fixed, *tpc_online])) == sorted(f.path for f in fixed)
    assert sorted(tour._random_trio([*fixed, *online])) == sorted(o.path for o in online)
    assert tour._random_trio(tpc_online) == [tpc_online[0].path]
    with pytest.raises(AppError, match="no checkpoint trained under the random background"):
        tour._random_trio([dataclasses.replace(i, background="none") for i in base])


def test_a_step_opens_the_best_evaluated_checkpoint_of_its_setting(folder, tmp_path):
    """The choice lives in one place (tour._pick) and reads the final-policy evaluations: a many-episode
    evaluation of this very file outranks the cards' last evaluations; a world model trained without behaviour
    has no policy to watch."""
    from tpc_core.results.evaluation import checkpoint_hash, key_of

    paths = []
    for name in ("a", "b", "wm"):
        paths.append(tmp_path / f"{name}.safetensors")
        shutil.copy2(folder / "debug_tpc.safetensors", paths[-1])
    base = next(i for i in Catalog(folder).checkpoints() if i.method == "tpc")
    a, b, wm = (dataclasses.replace(base, path=str(p), name=p.stem, eval_returns=((100, r),))
                for p, r in zip(paths, (50.0, 100.0, 900.0), strict=True))
    wm = dataclasses.replace(wm, world_model_only=True)
    assert tour._pick([a, b, wm], "tpc", results={}).name == "b"  # the cards' last evaluations
    results = {key_of(paths[0]): {"sha256": checkpoint_hash(paths[0]), "mean": 300.0}}
    assert tour._pick([a, b, wm], "tpc", results=results).name == "a"  # a's many-episode evaluation
    stale = {key_of(paths[0]): {"sha256": "0" * 64, "mean": 300.0}}  # an evaluation of another file
    assert tour._pick([a, b, wm], "tpc", results=stale).name == "b"


def test_the_theory_step_shows_the_dial_once_it_is_measured(folder, tmp_path):
    """With the dial's world models listed and their probe reports written, the theory step draws what each latent
    keeps along the dial with the probe reconstructions of the models at each p under their own dial, gives claim
    (g) as its verdict, and its button opens those models in the Probes tab under the smooth video (dial@0)."""
    from tpc_core.results import dial

    root = tmp_path / "checkpoints"
    (root / "dial").mkdir(parents=True)
    shutil.copy2(folder / "debug_tpc.safetensors", root / "debug_tpc.safetensors")
    model = root / "dial" / "tpc_cartpole_dial0_wm_s0.safetensors"
    shutil.copy2(folder / "debug_tpc.safetensors", model)
    reports = tmp_path / "probes"
    reports.mkdir()
    base = {"foreground": 0.05, "background": 0.04, "mse": 0.04, "foreground_fraction": 0.01, "frames": 10}
    for p, bg in ((0.0, 0.01), (0.5, 0.03), (1.0, 0.039)):
        row = {"method": "tpc", "errors_in_view": {**base, "foreground": 0.01, "background": bg}, "baseline": base}
        dial.report_path(p, reports).write_text(json.dumps({"baseline_in_view": base, "checkpoints": {
            f"tpc_{dial.label(p)}.safetensors": row}}))
    catalog = Catalog(root)
    ctx = AppContext(catalog, Session(catalog), TrainJobs(tmp_path / "runs", catalog))
    ctx.tour_data.dial = reports
    plot, image, caption, verdict, status = h.tour_step(ctx, "theory")
    assert status == "" and plot["visible"] and image["visible"]  # the figure, and the reconstructions below it
    assert image["value"].ndim == 3 and "from the top: p = 0, each a row of truth" in caption
    fig = plot["value"]
    assert [list(t.y) for t in fig.data if t.name == "tpc"][0] == pytest.approx([0.25, 0.75, 0.975])
    assert "**holds** · (g) dial" in verdict and "sweeps/dial.toml" in caption
    values = h.tour_settings(ctx, "theory")
    assert values["tab"] == "probes" and values["probes-background"] == "dial@0"
    assert values["probes-checkpoints"] == [str(model)]


def test_the_old_presets_curves_are_stored_and_drawn_beside_the_same_run_on_the_new_preset(tmp_path):
    """``preset_curves`` stores the cpu_v1 runs' curves (seeds averaged per setting); the Learning curves tab
    draws the stored curve, dotted, beside a cpu run of the same setting, and nothing beside one without."""
    from app import curves as app_curves
    from tpc_core.agent import Agent
    from tpc_core.cli_config import put
    from tpc_core.config import from_dict, make_config, replace, to_dict
    from tpc_core.results import preset_curves as pc

    new = replace(make_config("debug", "tpc", model={"reward_head": "twohot", "value_head": "twohot"},
                              train={"eval_episodes": 5}), preset="cpu")
    values = to_dict(new)
    for field, value in pc.preset_changes("tpc").items():  # the same run on the old preset
        put(values, field, value)
    old = from_dict({**values, "preset": "cpu_v1"})
    assert old.model.reward_head == "gaussian" and old.train.eval_episodes == 1

    def save(where: Path, cfg, returns: list[float], seed: int = 0) -> Path:
        evals = [Evaluation(10_000 * (i + 1), r, 0.0, [r]) for i, r in enumerate(returns)]
        cfg = replace(cfg, train={"seed": seed})
        return checkpoint.save(where, Agent(cfg, 1), {"method": "tpc", "eval": evals, "env_steps": 20_000},
                               optimizer=False)

    save(tmp_path / "old" / "a.safetensors", old, [100.0, 200.0])
    save(tmp_path / "old" / "seeds" / "b.safetensors", old, [120.0, 260.0], seed=1)
    doc = pc.store(tmp_path / "old", tmp_path / "stored.json")
    assert len(doc["curves"]) == 1 and doc["curves"][0]["checkpoints"] == ["a.safetensors", "seeds/b.safetensors"]
    stored = pc.load(tmp_path / "stored.json")
    record = next(iter(stored.values()))
    assert record["mean"] == [110.0, 230.0] and record["std"] == [10.0, 30.0] and record["seeds"] == [2, 2]
    assert pc.old_key(to_dict(new)) in stored and pc.old_key(to_dict(old)) is None
    other = to_dict(replace(new, behavior={"horizon": 3}))
    assert pc.reference(other, stored) is None  # a setting the old preset never ran
    (tmp_path / "bad.json").write_text("{}")
    with pytest.raises(ValueError, match="not a stored preset-curves file"):
        pc.load(tmp_path / "bad.json")
    assert pc.load(tmp_path / "missing.json") == {}

    runs = tmp_path / "new"
    save(runs / "new_run.safetensors", new, [300.0, 400.0])
    save(runs / "other_run.safetensors", replace(new, behavior={"horizon": 3}), [50.0, 60.0])
    catalog = Catalog(runs)
    paths = [i.path for i in catalog.checkpoints()]
    fig, status = app_curves.learning_curves(catalog, paths, stored=stored)
    dotted = [t for t in fig.data if t.name and "cpu_v1 (stored curve, n=2)" in t.name]
    assert len(dotted) == 1 and dotted[0].line.dash == "dot" and list(dotted[0].y) == [110.0, 230.0]
    assert "a.safetensors, seeds/b.safetensors (stored in assets/curves)" in status
    assert sum("stored curve" in row for row in status.splitlines()) == 1


def test_the_stored_old_preset_curves_are_the_shipped_checkpoints():
    """assets/curves/cpu_v1.json holds one curve per setting of the cpu_v1 checkpoints in checkpoints/, each
    with the checkpoints it averages (what ``python scripts/preset_curves.py`` writes)."""
    from tpc_core.results import preset_curves as pc

    stored = pc.load()
    fresh = {json.dumps(r["setting"], sort_keys=True): r for r in pc.collect(pc.ROOT / "checkpoints")}
    assert stored and set(stored) == set(fresh)
    for k, record in stored.items():
        assert record == json.loads(json.dumps(fresh[k])), record["checkpoints"]


def test_stored_old_preset_curves_still_match_after_a_config_field_is_added(tmp_path):
    """A file written before a field existed (here: without behavior.reset_every, as assets/curves/cpu_v1.json
    was) keys its settings as the cards of today read: the field at its default."""
    from tpc_core.results import preset_curves as pc

    doc = json.loads(pc.STORED.read_text())
    for record in doc["curves"]:
        record["setting"]["behavior"].pop("reset_every", None)
    old = tmp_path / "old.json"
    old.write_text(json.dumps(doc))
    assert set(pc.load(old)) == set(pc.load())
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"curves": [{"method": "tpc"}]}))  # no setting
    with pytest.raises(ValueError, match="bad.json is not a stored preset-curves file"):
        pc.load(bad)
