"""The old preset's learning curves, stored so that they can be drawn beside the new preset's once the old
checkpoints leave ``checkpoints/`` (issues 41 and 42).

    python scripts/preset_curves.py                    # checkpoints/ -> assets/curves/cpu_v1.json
    python scripts/preset_curves.py --print            # the stored curves, one line per setting

Each stored curve is the evaluation return per env step (mean, std and seeds) of the runs of one setting
(:func:`~tpc_core.config.setting`, seeds together) trained with the old preset, read from their training cards.
A run of the new preset finds the curve it is compared with through :func:`old_key`: its own setting with the
fields in which the two presets differ set to the old preset's values, i.e. the same run on the old preset.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from ..checkpoint import CheckpointError, read_card
from ..cli_config import flatten, put
from ..config import MODEL_FREE, make_config, setting, to_dict
from .curves import NOT_SETTING, seed_curve, setting_key, values_key

ROOT = Path(__file__).resolve().parents[2]
OLD, NEW = "cpu_v1", "cpu"
STORED = ROOT / "assets" / "curves" / f"{OLD}.json"


def preset_changes(method: str, old: str = OLD, new: str = NEW) -> dict[str, Any]:
    """``{dotted field: old value}`` of the fields in which preset ``new`` differs from ``old`` for ``method``."""
    a, b = flatten(to_dict(make_config(old, method))), flatten(to_dict(make_config(new, method)))
    return {k: a[k] for k in a if k != "preset" and a[k] != b[k]}


def old_key(config: dict[str, Any], old: str = OLD, new: str = NEW) -> str | None:
    """The :func:`~tpc_core.results.curves.setting_key` of the same run on preset ``old`` for a config of preset
    ``new``; None for any other preset, and for the model-free methods (their recipe is not the presets'
    difference)."""
    if config.get("preset") != new or config.get("method") in MODEL_FREE:
        return None
    values = json.loads(json.dumps(config))
    for path, value in preset_changes(config["method"], old, new).items():
        put(values, path, value)
    return setting_key(values)


def _curve(evals: list[list[tuple[int, float]]]) -> dict[str, list]:
    steps, mean, std, seeds = seed_curve(evals)
    return {"env_steps": [int(s) for s in steps], "mean": [round(float(m), 2) for m in mean],
            "std": [round(float(d), 2) for d in std], "seeds": [int(n) for n in seeds]}


def collect(folder: Path, preset: str = OLD) -> list[dict[str, Any]]:
    """One record per setting of the runs of ``preset`` among the checkpoints under ``folder`` that trained an
    actor and evaluated it: its setting, method, task, background, reward weight, checkpoints and curve."""
    groups: dict[str, dict[str, Any]] = {}
    for path in sorted(folder.rglob("*.safetensors")):
        if ".probe-" in path.name:
            continue
        try:
            card = read_card(path)
        except CheckpointError:
            continue
        if card.preset != preset or card.world_model_only or not card.eval:
            continue
        values = setting(card.config, NOT_SETTING)
        group = groups.setdefault(values_key(values), {
            "setting": values, "method": card.method, "task": card.task,
            "background": card.background,
            "reward_scale": card.config.get("objective", {}).get("scales", {}).get("reward", 1.0),
            "checkpoints": [], "evals": []})
        group["checkpoints"].append(path.relative_to(folder).as_posix())
        group["evals"].append([(e.env_steps, e.return_mean) for e in card.eval])
    return [{**{k: v for k, v in g.items() if k != "evals"}, **_curve(g["evals"])} for g in groups.values()]


def store(folder: Path, out: Path = STORED, preset: str = OLD) -> dict[str, Any]:
    """Write :func:`collect`'s records of ``folder`` to ``out`` (JSON); returns the document."""
    doc = {"preset": preset, "made_by": f"python scripts/preset_curves.py --checkpoints {folder.as_posix()} "
                                        f"--preset {preset}", "curves": collect(folder, preset)}
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(doc, indent=1) + "\n")
    return doc


def load(path: Path = STORED) -> dict[str, dict[str, Any]]:
    """``{key: record}`` of a stored file; empty where there is none. Each stored setting is rebuilt as a card's
    config is (a config field added since the file was written counts as its default), so the stored curves
    keep matching new runs after the checkpoints they came from have left. A file that is not such a document
    is a ``ValueError`` naming it."""
    if not path.exists():
        return {}
    try:
        doc = json.loads(path.read_text())
        records = [{**r, "setting": setting(r["setting"], NOT_SETTING)} for r in doc["curves"]]
        return {values_key(r["setting"]): r for r in records}
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as e:
        raise ValueError(f"{path} is not a stored preset-curves file ({e})") from e


def reference(config: dict[str, Any], stored: dict[str, dict[str, Any]]) -> dict[str, Any] | None:
    """The stored old-preset curve of the same run as ``config`` (a new-preset run), or None."""
    k = old_key(config)
    return stored.get(k) if k is not None else None


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoints", type=Path, default=ROOT / "checkpoints")
    p.add_argument("--preset", default=OLD, help="The preset whose runs' curves are stored.")
    p.add_argument("--out", type=Path, default=STORED)
    p.add_argument("--print", action="store_true", help="Print the stored file's curves; write nothing.")
    args = p.parse_args()
    if args.print:
        records = list(load(args.out).values())
    else:
        records = store(args.checkpoints, args.out, args.preset)["curves"]
        print(f"wrote {len(records)} settings to {args.out}")
    for r in records:
        print(f"{r['method']:>20s} {r['task']:>16s} bg {r['background']:<7s} lambda4 {r['reward_scale']:g}: "
              f"{r['mean'][-1]:.1f} at {r['env_steps'][-1] // 1000}k (seeds {r['seeds'][-1]}; "
              f"{', '.join(r['checkpoints'])})")


if __name__ == "__main__":
    main()
