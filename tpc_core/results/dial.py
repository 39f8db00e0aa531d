"""What each latent keeps along the predictability dial (paper sec. 3.2; docs/ENVIRONMENTS.md, "dial").

The theory: an optimal TPC encoder may discard only what is unpredictable in time. A background that advances
smoothly (``dial@0``) is as predictable as the agent, so TPC may keep it; one that jumps to a random frame every
step (``dial@1``) it must drop. Measured on the world models of ``sweeps/dial.toml`` (trained model-only on one
shared set of episodes re-rendered at jump probability p = 0, 0.5, 1), per method and p:

- ``bg_ratio``: the probe decoder's background error over the mean frame's on the same held-out frames (the
  reports of ``scripts/fit_probes.py``, ``assets/probes/quality_cartpole_dial{0,50,100}.json``): well below 1,
  the latent holds the background; about 1, it holds nothing of it;
- ``fg_ratio``: the same for the agent's pixels; ``state_r2``: the report's MLP state probe (mean over dims);
- ``shift``: how far the latent moves when the same states are re-rendered under another draw of the same dial
  (:func:`~tpc_core.analysis.latents.background_sensitivity`; ``--measure`` stores it in
  ``assets/dial_shift.json``, each record stamped with its checkpoint's sha256).

    python -m tpc_core.results.dial              # the table and claim (g)
    python -m tpc_core.results.dial --measure    # first measure the shifts of checkpoints/dial/ without a record
"""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..analysis.cache import checkpoint_hash
from ..analysis.probe_quality import scored_errors
from ..files import write_text
from .evaluation import ROOT

#: The jump probabilities of the study, and the label of each in file names (``dial0``, ``dial50``, ``dial100``).
DIAL_PS = (0.0, 0.5, 1.0)
PROBES = ROOT / "assets" / "probes"
SHIFTS = ROOT / "assets" / "dial_shift.json"
FOLDER = ROOT / "checkpoints" / "dial"
KEEPS, DROPS = 0.5, 0.8  # claim (g): bg_ratio <= KEEPS at p = 0 (kept), >= DROPS at p = 1 (dropped)
#: The shared episodes' policy (sweeps/dial.toml): the competent preset's first TPC run.
POLICY = ROOT / "checkpoints" / "study" / "tpc_cartpole_none_s0.safetensors"


def label(p: float) -> str:
    """``dial0``, ``dial50``, ``dial100``: how file and run names spell a jump probability."""
    return f"dial{round(100 * p)}"


def report_path(p: float, folder: Path = PROBES) -> Path:
    return folder / f"quality_cartpole_{label(p)}.json"


@dataclass(frozen=True)
class DialPoint:
    """One method at one jump probability: means over its checkpoints (``n``), see the module docstring."""

    method: str
    p: float
    bg_ratio: float
    fg_ratio: float
    state_r2: float | None
    shift: float | None
    n: int


def dial_points(reports: dict[float, dict], shifts: dict[str, dict] | None = None) -> list[DialPoint]:
    """The points of the probe ``reports`` (one per p, as :func:`load_reports` gives) and the stored ``shifts``
    (keyed by checkpoint file name)."""
    points = []
    for p, doc in sorted(reports.items()):
        _, base, scored = scored_errors(doc)
        if not base:
            continue
        by_method: dict[str, list[str]] = {}
        for name, row in doc["checkpoints"].items():
            by_method.setdefault(row["method"], []).append(name)
        for method, names in by_method.items():
            bg = [scored[n]["background"] / base["background"] for n in names]
            fg = [scored[n]["foreground"] / base["foreground"] for n in names]
            r2 = [float(np.mean(list(r.values()))) for n in names
                  if (r := (doc["checkpoints"][n].get("state_r2") or {}).get("mlp"))]
            sh = [shifts[n]["shift"] for n in names if n in (shifts or {})]
            points.append(DialPoint(method, p, float(np.mean(bg)), float(np.mean(fg)),
                                    float(np.mean(r2)) if r2 else None, float(np.mean(sh)) if sh else None,
                                    len(names)))
    return points


def load_reports(folder: Path = PROBES) -> dict[float, dict]:
    """The probe reports of the dial that exist, by p."""
    return {p: json.loads(path.read_text()) for p in DIAL_PS if (path := report_path(p, folder)).exists()}


def load_shifts(path: Path = SHIFTS, folder: Path = FOLDER) -> dict[str, dict]:
    """The stored shifts of the checkpoints of ``folder`` that are still the files they were measured on."""
    stored = json.loads(path.read_text()) if path.exists() else {}
    return {name: r for name, r in stored.items() if _current(r, folder / name)}


def _current(record: dict | None, path: Path) -> bool:
    return bool(record) and path.exists() and record.get("sha256") == checkpoint_hash(path)


def claim(points: list[DialPoint]) -> tuple[str, str]:
    """Claim (g): ``(numbers, verdict)``; n/a until TPC has been measured at both ends of the dial."""
    if not points:
        return "not measured yet (needs the world models of sweeps/dial.toml and their probes)", "n/a"
    text = "; ".join(f"{m}: " + ", ".join(
        f"p={pt.p:g} bg {pt.bg_ratio:.2f}" + (f", shift {pt.shift:.2f}" if pt.shift is not None else "")
        + f" (n={pt.n})" for pt in points if pt.method == m)
        for m in dict.fromkeys(pt.method for pt in points))
    text += " (probe background error / the mean frame's)"
    tpc = {pt.p: pt for pt in points if pt.method == "tpc"}
    if 0.0 not in tpc or 1.0 not in tpc:
        return text, "n/a"
    holds = tpc[0.0].bg_ratio <= KEEPS and tpc[1.0].bg_ratio >= DROPS
    return text, "holds" if holds else "does not hold"


def markdown(points: list[DialPoint]) -> str:
    if not points:
        return claim(points)[0]
    lines = ["| method | jump p | bg / mean frame | fg / mean frame | state R^2 (MLP) | shift | n |",
             "|---|---|---|---|---|---|---|"]
    for pt in sorted(points, key=lambda x: (x.method, x.p)):
        r2 = "-" if pt.state_r2 is None else f"{pt.state_r2:.2f}"
        shift = "-" if pt.shift is None else f"{pt.shift:.2f}"
        lines.append(f"| {pt.method} | {pt.p:g} | {pt.bg_ratio:.2f} | {pt.fg_ratio:.2f} | {r2} | {shift} | {pt.n} |")
    numbers, verdict = claim(points)
    return "\n".join(lines) + f"\n\n(g) {verdict}: {numbers}"


def measure_shifts(folder: Path = FOLDER, policy: Path = POLICY, out: Path = SHIFTS, episodes: int = 4,
                   seed: int = 10_000, progress: bool = True) -> dict[str, dict]:
    """The shift of every world model of ``folder`` trained under the dial without a current record in ``out``:
    ``policy``'s episodes on the standard background, re-rendered under two draws of the model's own dial."""
    import dataclasses

    from ..analysis.rollouts import collect_rollouts, shift_under_redraw
    from ..checkpoint import RUN, load_agent, read_card

    stored = load_shifts(out, folder)
    actor = load_agent(policy, precision=RUN)
    rollouts: dict[str, object] = {}
    for path in sorted(folder.glob("*.safetensors")):
        if ".probe-" in path.name or _current(stored.get(path.name), path):
            continue
        card = read_card(path)
        env = card.config.get("env", {})
        if env.get("background") != "dial":
            continue
        setting = f"dial@{float(env.get('jump_p', 0.0)):g}"
        if progress:
            print(f"{path.name}: {setting}", flush=True)
        agent = load_agent(path, precision=RUN)
        env_cfg = dataclasses.replace(agent.cfg.env, background="none")
        key = agent.cfg.env.task
        if key not in rollouts:
            rollouts[key] = collect_rollouts(actor, env_cfg, episodes, background="none", seed=seed)
        ref = rollouts[key]
        shift = shift_under_redraw(agent, env_cfg, ref.physics, ref.actions, setting, "test", seed)
        stored[path.name] = {"shift": shift, "setting": setting,
                             "episodes": episodes, "policy": policy.name, "sha256": checkpoint_hash(path)}
        write_text(out, json.dumps(stored, indent=1, sort_keys=True) + "\n")
    return stored


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoints", type=Path, default=FOLDER)
    p.add_argument("--probes", type=Path, default=PROBES, help="Where the dial's probe reports are.")
    p.add_argument("--shifts", type=Path, default=SHIFTS)
    p.add_argument("--policy", type=Path, default=POLICY, help="The policy whose episodes are re-rendered.")
    p.add_argument("--measure", action="store_true", help="Measure the shifts without a current record first.")
    args = p.parse_args()
    shifts = (measure_shifts(args.checkpoints, args.policy, args.shifts) if args.measure
              else load_shifts(args.shifts, args.checkpoints))
    print(markdown(dial_points(load_reports(args.probes), shifts)))


if __name__ == "__main__":
    main()
