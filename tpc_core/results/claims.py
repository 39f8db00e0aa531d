"""The paper's claims, measured on the shipped checkpoints (README "Results").

    python scripts/claims.py                      # print the table
    python scripts/claims.py --readme docs/RESULTS.md   # also rewrite the <!-- claims:begin/end --> block

(a) standard background: TPC's return within 20% of Dreamer's at the same budget;
(b) natural video: TPC's return above Dreamer's by a clear margin (at least 20% higher, evaluated on the
    test clips), both at the paper's reward weight for cartpole in that setting, lambda4 = 1000
    (``PAPER_VIDEO_REWARD``; appendix A.2: "we additionally tune the weight lambda4 of the reward loss ... for
    both Dreamer and TPC. In each control task they share the same reward coefficient"), and both at 1;
(c) random background: TPC's probe reconstructs the agent better than the background (foreground error below
    background error) and Dreamer's shows the opposite, from ``python -m tpc_core.analyze`` on the three
    random-background world models (its ``analysis.json``);
(d) SPC alone fails where TPC learns: SPC's return below 80% of TPC's on a background where TPC's is at
    least 20% above random actions' (``--random-return``: the prefill episodes' ``train/return`` in any
    cartpole run's ``metrics.jsonl``, ~73);
(e) random background, trained online (paper sec. 5.4): only TPC performs, i.e. TPC's return at least 20%
    above random actions' and SPC's and Dreamer's below that;
(f) separately learned reward (paper appendix): TPC with the reward head on detached codes
    (``tpc_separate_reward``) still learns on the random background (at least 20% above random actions').

Rows of (b) and (e) marked "corpus" use the runs trained on the source-disjoint natural-video corpus
(``env.clips = natural``: ``checkpoints/video_natural/``, ``checkpoints/random_online/``); the others the runs on
the 15 legacy clips (where only TPC was trained at 1000: that row compares it with Dreamer at 1, which is not
the paper's protocol). The corpus rows of (b) add the generalisation target: TPC's test-split return at least
75% of its train-split return (``evaluate_checkpoints.py --splits train test``); (d) on the corpus compares SPC
and TPC at lambda4 = 1000. Claim (c) on the online random-background models reads ``assets/probes/
quality_cartpole_random.json`` (``scripts/fit_probes.py --loss balanced``: the probes weigh the agent's pixels as
the background's, which covers ~99% of a frame; with whole-frame MSE no probe drew the cart, docs/EXPERIMENTS.md).

The cheetah_run rows (``checkpoints/cheetah/``, ``sweeps/cheetah.toml``; one seed per method) repeat (a) on the
standard background and (b) on the corpus with both methods at the paper's lambda4 for that task, 100.

Claims (h) compare TPC at lambda4 = 1000 on the corpus with the model-free baselines there (``checkpoints/
baselines/``, ``sweeps/baselines.toml``): DBC below the learning line where TPC is above it, TPC above CURL by
20%; a last (h) row states our CURL's gap to its paper's table on the standard background. Claim (g), the
predictability dial, reads the probe reports of the dial's world models (``checkpoints/dial/``,
:mod:`tpc_core.results.dial`): n/a until they exist.

Returns are each run's final policy evaluated over many episodes by ``scripts/evaluate_checkpoints.py``
(``assets/evaluation.json``; the card's one-episode final evaluation where that file has no current entry),
averaged over seeds (n = seeds); runs are the cards of
``checkpoints/*.safetensors``, ``checkpoints/seeds/`` and ``checkpoints/negbatch/`` with lambda4 = 1 (or 1000
for the second row of (b)) that interacted with the environment (not the world-model-only runs, not
``ablations/``). TPC and SPC runs count where their InfoNCE candidates are the paper's (``objective.negatives
= step``), and again, in a second row of (a) and of standard (d), where they are the whole batch's
(``batch``); Dreamer has no InfoNCE term and counts in both.
Every number comes from a card or the analysis JSON; the thresholds are the constants below.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from ..analysis.probe_quality import scored_errors
from ..checkpoint import CheckpointError, read_card
from ..config import CLIP_BACKGROUNDS
from . import dial
from .blocks import publish
from .evaluation import RESULTS, comparable, current, load_results, negatives_of

ROOT = Path(__file__).resolve().parents[2]
WITHIN = 0.2  # (a): |TPC / Dreamer - 1| <= WITHIN
MARGIN = 0.2  # (b): TPC / Dreamer - 1 >= MARGIN;  (d): SPC / TPC <= 1 - MARGIN and TPC learns
PAPER_VIDEO_REWARD = 1000.0  # the paper's lambda4 for cartpole swingup on natural backgrounds (appendix)
CHEETAH_VIDEO_REWARD = 100.0  # and for cheetah run (1000 only for cartpole swingup and cup catch)
ANALYSIS = ROOT / "assets" / "analysis" / "cartpole_random" / "analysis.json"
PROBE_QUALITY = ROOT / "assets" / "probes" / "quality_cartpole_random.json"
#: CURL's paper table, cartpole_swingup at 100k env steps (Laskin et al. 2020): mean, std over seeds.
CURL_PAPER = (582.0, 146.0)
GENERALISES = 0.75  # (b) corpus: TPC's test-split return >= GENERALISES x its train-split return
ANALYZE_CMD = ("python -m tpc_core.analyze " + " ".join(f"checkpoints/{m}_cartpole_random_wm_s0.safetensors"
                                                       for m in ("tpc", "spc", "dreamer"))
               + " --background random --policy random --eval-episodes 0 --out assets/analysis/cartpole_random")
#: The rows of (a) and (d) whose TPC and SPC runs drew their InfoNCE candidates from the whole batch
#: (``--objective.negatives batch``) instead of the paper's same-step sequences.
BATCH_ROW = "the same, TPC and SPC with InfoNCE negatives from the whole batch (`--objective.negatives batch`)"
# random actions: the world-model-only runs never trained an actor, and every model then sees the same episodes


def final_returns(folder: Path, results: dict[str, dict] | None = None, task: str = "cartpole_swingup",
                  reward_scale: float = 1.0, negatives: str = "step", clips: str = "legacy", split: str | None = None,
                  preset: str | None = None) -> dict[tuple[str, str], list[tuple[float, int]]]:
    """``{(method, background): [(return, episodes) per seed]}`` of the comparable runs in ``folder`` trained
    with reward weight ``reward_scale``, on the clip set ``clips`` (where the background shows clips), for
    TPC and SPC with InfoNCE candidates ``negatives``, and on ``preset`` where given: the many-episode evaluation of
    ``scripts/evaluate_checkpoints.py`` where ``results`` holds one for that very file (on ``split`` when given:
    runs without that split evaluated are left out), else the card's final (one-episode) evaluation."""
    out: dict[tuple[str, str], list[tuple[float, int]]] = {}
    for path in comparable(folder):
        try:
            card = read_card(path)
        except CheckpointError:
            continue
        scales = card.config.get("objective", {}).get("scales", {})
        env = card.config.get("env", {})
        if (card.task != task or card.world_model_only or not card.eval or preset not in (None, card.preset)
                or scales.get("reward", 1.0) != reward_scale or negatives_of(card) not in (None, negatives)
                or (card.background in CLIP_BACKGROUNDS and not env.get("video_dir")
                    and env.get("clips", "legacy") != clips)):
            continue
        entry = current(results or {}, path)
        if split is not None:
            stored = (entry or {}).get("splits", {}).get(split)
            if stored is None:
                continue
            value = (float(stored["mean"]), len(stored["returns"]))
        else:
            value = ((float(entry["mean"]), int(entry["episodes"])) if entry
                     else (float(card.eval[-1].return_mean), len(card.eval[-1].returns or [0])))
        out.setdefault((card.method, card.background), []).append(value)
    return out


def _stat(runs: list[tuple[float, int]] | None) -> str:
    if not runs:
        return "not trained yet"
    values, episodes = [r for r, _ in runs], sorted({e for _, e in runs})
    spread = f" +- {np.std(values):.1f}" if len(values) > 1 else ""  # a std over one seed says nothing
    return (f"{_mean(runs):.1f}{spread} (n={len(values)}, "
            f"{'/'.join(map(str, episodes))} episode{'s' if episodes != [1] else ''} each)")


def _mean(runs: list[tuple[float, int]]) -> float:
    return float(np.mean([r for r, _ in runs]))


def _ratio_claim(runs: dict, background: str, num: str, den: str) -> tuple[str, float | None]:
    a, b = runs.get((num, background)), runs.get((den, background))
    text = f"{num} {_stat(a)}; {den} {_stat(b)}"
    if not a or not b:
        return text, None
    ratio = _mean(a) / max(_mean(b), 1e-8)
    return f"{text}; ratio {ratio:.2f}", ratio


def _level(r: float | None) -> str:
    """Verdict of (a): TPC / Dreamer within WITHIN of 1 ("n/a" without the runs)."""
    return "n/a" if r is None else "holds" if abs(r - 1) <= WITHIN else "does not hold"


def _above(r: float | None) -> str:
    """Verdict of (b): TPC / Dreamer at least 1 + MARGIN ("n/a" without the runs)."""
    return "n/a" if r is None else "holds" if r - 1 >= MARGIN else "does not hold"


def probe_claim(analysis: Path) -> tuple[str, str]:
    """Claim (c) from an analysis JSON: each method's held-out probe foreground vs background error."""
    if not analysis.exists():
        return "not measured yet", "n/a"
    doc = json.loads(analysis.read_text())
    errs = {c["card"]["method"]: c["probe"]["held_out_errors"] for c in doc["checkpoints"]}
    text = "; ".join(f"{m} fg {e['foreground']:.4f} / bg {e['background']:.4f}" for m, e in errs.items())
    if doc["checkpoints"]:  # what a probe that ignores its input gets on the same held-out frames
        first = doc["checkpoints"][0]["probe"]
        base = first["mean_frame_errors"]
        text += (f" (mean frame, no information: fg {base['foreground']:.4f} / bg {base['background']:.4f}; "
                 f"probe MSE on {first['held_out_errors'].get('frames', '?')} held-out frames, n=1 world model "
                 "per method)")
    if "tpc" not in errs or "dreamer" not in errs:
        return text, "n/a"
    holds = (errs["tpc"]["foreground"] < errs["tpc"]["background"]
             and errs["dreamer"]["foreground"] > errs["dreamer"]["background"])
    return text, "holds" if holds else "does not hold"


def online_probe_claim(quality: Path) -> tuple[str, str]:
    """Claim (c) on the online random-background models: the probes of ``scripts/fit_probes.py``, their errors
    over the scored frames that show the cart (over all scored frames in reports from before that was kept)."""
    if not quality.exists():
        return "not measured yet (needs the online random-background runs)", "n/a"
    doc = json.loads(quality.read_text())
    in_view, base, scored = scored_errors(doc)
    errs: dict[str, list[dict]] = {}
    for name, row in doc["checkpoints"].items():
        errs.setdefault(row["method"], []).append(scored[name])
    text = "; ".join(f"{m} fg {np.mean([e['foreground'] for e in es]):.4f} / bg "
                     f"{np.mean([e['background'] for e in es]):.4f} (n={len(es)})" for m, es in errs.items())
    if base:
        shown = (f"over the {doc['test_frames_in_view']:.0%} of the test frames that show the cart" if in_view
                 else f"{doc['test_frames_in_view']:.0%} of the test frames show the cart")
        text += (f" (mean frame: fg {base['foreground']:.4f} / bg {base['background']:.4f}; {shown}; probes "
                 f"fitted on the {doc.get('settings', {}).get('loss', 'mse')} loss)")
    if "tpc" not in errs or "dreamer" not in errs:
        return text, "n/a"

    def fg_below_bg(method: str) -> bool:
        return bool(np.mean([e["foreground"] for e in errs[method]]) < np.mean([e["background"] for e in errs[method]]))

    return text, "holds" if fg_below_bg("tpc") and not fg_below_bg("dreamer") else "does not hold"


#: The clip set and InfoNCE candidates of the runs on the source-disjoint corpus (``sweeps/video_natural.toml``,
#: ``sweeps/random_online.toml``).
CORPUS = {"clips": "natural", "negatives": "batch"}
#: Each setting the claims compare, as the keyword arguments of :func:`final_returns`.
SETTINGS: dict[str, dict] = {
    "main": {},
    "batch": {"negatives": "batch"},
    "paper_video": {"reward_scale": PAPER_VIDEO_REWARD},
    "corpus": CORPUS,
    "corpus_r1000": {"reward_scale": PAPER_VIDEO_REWARD, **CORPUS},
    "corpus_r1000_test": {"reward_scale": PAPER_VIDEO_REWARD, "split": "test", **CORPUS},
    "corpus_r1000_train": {"reward_scale": PAPER_VIDEO_REWARD, "split": "train", **CORPUS},
    # cheetah_run (``sweeps/cheetah.toml``, ``checkpoints/cheetah/``): standard background at lambda4 = 1, the corpus
    # at the paper's 100
    "cheetah": {"task": "cheetah_run", **CORPUS},
    "cheetah_r100": {"task": "cheetah_run", "reward_scale": CHEETAH_VIDEO_REWARD, **CORPUS},
    "cheetah_r100_test": {"task": "cheetah_run", "reward_scale": CHEETAH_VIDEO_REWARD, "split": "test", **CORPUS},
    "cheetah_r100_train": {"task": "cheetah_run", "reward_scale": CHEETAH_VIDEO_REWARD, "split": "train", **CORPUS},
}


def curl_anchor(curl: list[tuple[float, int]] | None) -> tuple[str, str, str]:
    """Our CURL on cartpole_swingup's standard background against its paper's table at the same budget
    (:data:`CURL_PAPER`): a gap to state, not a claim of the TPC paper; the verdict says where our mean lies
    against the published mean +- std."""
    mean, std = CURL_PAPER
    label = (f"(h) anchor: CURL, standard background, against its paper's {mean:g} +- {std:g} at 100k env steps "
             "(84 x 84 crops of 100 x 100 renders, batch 128; here 64 x 64, pad-and-crop, the cpu batch)")
    if not curl:
        return label, "not trained yet", "n/a"
    ours = _mean(curl)
    verdict = ("below the published spread" if ours < mean - std else "above the published spread" if ours > mean + std
               else "within the published spread")
    return label, f"curl {_stat(curl)}; gap {ours - mean:+.1f} ({ours / mean:.2f}x)", verdict


def returns_by_setting(folder: Path, results: dict[str, dict] | None = None
                       ) -> dict[str, dict[tuple[str, str], list[tuple[float, int]]]]:
    """:func:`final_returns` of ``folder`` for each of :data:`SETTINGS`: what :func:`claims` reads (and the
    app's tour draws), collected once."""
    return {name: final_returns(folder, results, **kw) for name, kw in SETTINGS.items()}


def dial_points_of(folder: Path, dial_probes: Path = dial.PROBES) -> list[dial.DialPoint]:
    """The dial's points (claim (g)) from its probe reports and the shifts of ``folder / "dial"``'s models."""
    return dial.dial_points(dial.load_reports(dial_probes), dial.load_shifts(dial.SHIFTS, folder / "dial"))


def claims(folder: Path, analysis: Path, random_return: float = 73.0, results: dict[str, dict] | None = None,
           quality: Path = PROBE_QUALITY, returns: dict[str, dict] | None = None,
           dial_probes: Path = dial.PROBES, points: list[dial.DialPoint] | None = None
           ) -> list[tuple[str, str, str]]:
    """``[(claim, numbers, verdict)]``; the verdict is "holds", "does not hold" or "n/a" (runs missing).
    ``returns``: :func:`returns_by_setting` of ``folder`` where the caller has it already; ``dial_probes``: the
    folder of the dial's probe reports (claim (g), :mod:`tpc_core.results.dial`); ``points``: the dial's points
    (:func:`dial_points_of` of ``folder``) where the caller has them already."""
    returns = returns_by_setting(folder, results) if returns is None else returns
    runs, batch = returns["main"], returns["batch"]
    learned = (1 + MARGIN) * random_return
    rows = []
    for label, source in (("(a) standard: TPC within 20% of Dreamer", runs), (f"(a) {BATCH_ROW}", batch)):
        text, r = _ratio_claim(source, "none", "tpc", "dreamer")
        rows.append((label, text, _level(r)))
    paper_tpc = returns["paper_video"].get(("tpc", "video"))
    for label, tpc in (("(b) natural video (test clips): TPC above Dreamer by >= 20%", runs.get(("tpc", "video"))),
                       (f"(b) the same, TPC at lambda4 = {PAPER_VIDEO_REWARD:g} against Dreamer at 1 (the paper "
                        "gives both 1000)", paper_tpc)):
        text, r = _ratio_claim({**runs, ("tpc", "video"): tpc}, "video", "tpc", "dreamer")
        rows.append((label, text, _above(r)))
    # (b) on the source-disjoint corpus: TPC and Dreamer at one reward weight, the paper's and the default; then
    # TPC at the paper's weight against Dreamer at its default, as the legacy rows above compare them
    corpus, corpus_r = returns["corpus"], returns["corpus_r1000"]
    for label, source in ((f"(b) corpus (source-disjoint test clips): TPC above Dreamer by >= 20%, both at the "
                           f"paper's lambda4 = {PAPER_VIDEO_REWARD:g}", corpus_r),
                          ("(b) corpus: the same, both at lambda4 = 1", corpus),
                          (f"(b) corpus: the same, TPC at lambda4 = {PAPER_VIDEO_REWARD:g} against Dreamer at 1",
                           {**corpus, ("tpc", "video"): corpus_r.get(("tpc", "video"))})):
        text, r = _ratio_claim(source, "video", "tpc", "dreamer")
        rows.append((label, text, _above(r)))
    rows.append(_generalises("(b) corpus", returns, "corpus_r1000", PAPER_VIDEO_REWARD))
    rows.append(("(c) random (world models trained model-only): TPC probe fg error < bg error, Dreamer's the "
                 "opposite", *probe_claim(analysis)))
    rows.append(("(c) random, trained online: the same", *online_probe_claim(quality)))
    for label, bg, source in (("(d) standard: SPC below 80% of TPC", "none", runs), (f"(d) {BATCH_ROW}", "none", batch),
                              ("(d) natural video: SPC below 80% of TPC", "video", runs),
                              (f"(d) corpus: the same, both at lambda4 = {PAPER_VIDEO_REWARD:g}", "video",
                               returns["corpus_r1000"])):
        text, r = _ratio_claim(source, bg, "spc", "tpc")
        tpc = source.get(("tpc", bg))
        learns = bool(tpc) and _mean(tpc) >= learned
        verdict = ("n/a" if r is None else "n/a (TPC does not learn here)" if not learns
                   else "holds" if r <= 1 - MARGIN else "does not hold")
        rows.append((label, text, verdict))
    online = returns["corpus"]
    methods = ("tpc", "spc", "dreamer")
    text = "; ".join(f"{m} {_stat(online.get((m, 'random')))}" for m in methods)
    missing = [m for m in methods if not online.get((m, "random"))]
    verdict = ("n/a" if missing else "holds" if _mean(online[("tpc", "random")]) >= learned
               and all(_mean(online[(m, "random")]) < learned for m in ("spc", "dreamer")) else "does not hold")
    rows.append((f"(e) random, trained online: only TPC above {learned:.0f} (random actions x {1 + MARGIN:g})",
                 text, verdict))
    separate = online.get(("tpc_separate_reward", "random"))
    rows.append((f"(f) random: TPC with the reward learned on detached codes above {learned:.0f}",
                 f"tpc_separate_reward {_stat(separate)}; tpc {_stat(online.get(('tpc', 'random')))}",
                 "n/a" if not separate else "holds" if _mean(separate) >= learned else "does not hold"))
    # (h) the paper's other baselines under natural video (sec. 5, appendix): DBC "fails to work on all six tasks",
    # TPC beats CURL on 3 of 6; both model-free, trained without lambda4, against TPC at the paper's weight
    tpc_r = returns["corpus_r1000"].get(("tpc", "video"))
    for other in ("dbc", "curl"):
        text, r = _ratio_claim({**corpus, ("tpc", "video"): tpc_r or []}, "video", "tpc", other)
        if other == "dbc":
            dbc = corpus.get(("dbc", "video"))
            verdict = ("n/a" if not dbc or not tpc_r else "holds" if _mean(dbc) < learned <= _mean(tpc_r)
                       else "does not hold")
            rows.append((f"(h) corpus: DBC fails under natural video (below {learned:.0f}) where TPC at lambda4 = "
                         f"{PAPER_VIDEO_REWARD:g} learns", text, verdict))
        else:
            rows.append((f"(h) corpus: TPC at lambda4 = {PAPER_VIDEO_REWARD:g} above CURL by >= 20%", text, _above(r)))
    rows.append(curl_anchor(runs.get(("curl", "none"))))
    # cheetah_run: the same claims (a) and (b) on a second task, one seed per method
    text, r = _ratio_claim(returns["cheetah"], "none", "tpc", "dreamer")
    rows.append(("(a) cheetah_run: TPC within 20% of Dreamer", text, _level(r)))
    text, r = _ratio_claim(returns["cheetah_r100"], "video", "tpc", "dreamer")
    rows.append((f"(b) cheetah_run corpus: TPC above Dreamer by >= 20%, both at the paper's lambda4 = "
                 f"{CHEETAH_VIDEO_REWARD:g}", text, _above(r)))
    rows.append(_generalises("(b) cheetah_run corpus", returns, "cheetah_r100", CHEETAH_VIDEO_REWARD))
    points = dial_points_of(folder, dial_probes) if points is None else points
    rows.append((f"(g) dial: TPC's latent keeps a predictable background (p = 0: probe background error <= "
                 f"{dial.KEEPS:g} x the mean frame's) and drops an unpredictable one (p = 1: >= {dial.DROPS:g} x)",
                 *dial.claim(points)))
    return rows


def _generalises(label: str, returns: dict[str, dict], setting: str, reward: float) -> tuple[str, str, str]:
    """The generalisation row of (b): TPC's test-split return over its train-split return in ``setting``."""
    split_runs = {s: returns[f"{setting}_{s}"].get(("tpc", "video")) for s in ("test", "train")}
    text, r = _ratio_claim({("test", "video"): split_runs["test"] or [], ("train", "video"): split_runs["train"] or []},
                           "video", "test", "train")
    return (f"{label}: TPC's test-split return >= {GENERALISES:.0%} of its train-split return",
            f"TPC lambda4 = {reward:g}, {text}",
            "n/a" if r is None else "holds" if r >= GENERALISES else "does not hold")


def table(rows: list[tuple[str, str, str]]) -> str:
    head = "| claim | measured (final policy's return, mean +- std over seeds) | verdict |\n|---|---|---|"
    return "\n".join([head, *(f"| {c} | {t} | {v} |" for c, t, v in rows)])


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoints", type=Path, default=ROOT / "checkpoints")
    p.add_argument("--analysis", type=Path, default=ANALYSIS,
                   help=f"analysis.json of the random-background world models (made by: {ANALYZE_CMD}).")
    p.add_argument("--evaluation", type=Path, default=RESULTS,
                   help="Many-episode returns from scripts/evaluate_checkpoints.py (used where current).")
    p.add_argument("--random-return", type=float, default=73.0,
                   help="Return of random actions on the task, the level TPC must clear to count as learning (d).")
    p.add_argument("--readme", type=Path, default=None, help="Also rewrite the claims block of this file.")
    args = p.parse_args()
    text = table(claims(args.checkpoints, args.analysis, args.random_return, load_results(args.evaluation)))
    publish(text, args.readme, "claims")


if __name__ == "__main__":
    main()
