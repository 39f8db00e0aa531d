"""Reference actions of every shipped checkpoint, so that a change to the code can be seen not to change how
an existing agent acts (``tests/test_checkpoint.py`` compares them).

    python scripts/action_refs.py            # check: each shipped checkpoint against its stored actions
    python scripts/action_refs.py --write    # (re)write the entries of new or changed files

Each checkpoint acts (its mode policy, from a reset) on the same seeded sequence of :data:`STEPS` random
frames, in fp32 (so the figures do not depend on whether the CPU has native bf16); the actions go to
``tests/data/action_refs.json`` keyed by the file's path under ``checkpoints/`` and stamped with its sha256.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from tpc_core.analysis.cache import checkpoint_hash  # noqa: E402
from tpc_core.checkpoint import load_agent  # noqa: E402
from tpc_core.files import write_text  # noqa: E402

CHECKPOINTS = ROOT / "checkpoints"
REFS = ROOT / "tests" / "data" / "action_refs.json"
STEPS, SEED = 12, 0
#: Largest difference between a stored and a recomputed action (of [-1, 1]) that counts as the same: fp32
#: summation order differs between CPUs by ~1e-6 per op.
TOLERANCE = 1e-3


def shipped(folder: Path = CHECKPOINTS) -> list[Path]:
    """Every agent checkpoint under ``folder`` (the probes are decoders, not agents)."""
    return sorted(p for p in folder.rglob("*.safetensors") if ".probe-" not in p.name)


def actions(path: Path, steps: int = STEPS, seed: int = SEED) -> list[list[float]]:
    """The mode actions ``(steps, A)`` of the checkpoint at ``path`` on :data:`STEPS` seeded random frames."""
    agent = load_agent(path, precision="fp32")
    size = agent.cfg.env.image_size
    frames = np.random.default_rng(seed).integers(0, 256, (steps, 1, size, size, 3), dtype=np.uint8)
    torch.manual_seed(seed)  # a mode taken over samples (behavior.mode = samples) draws them
    out, state = [], None
    with torch.no_grad():
        for frame in frames:
            action, state, _ = agent.act(torch.as_tensor(frame), state, explore=False)
            out.append([round(float(a), 6) for a in action[0].cpu()])
    return out


def key(path: Path, folder: Path = CHECKPOINTS) -> str:
    return path.relative_to(folder).as_posix()


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--write", action="store_true", help="Store the actions of new or changed checkpoints.")
    p.add_argument("--checkpoints", type=Path, default=CHECKPOINTS, help="The folder of the checkpoints.")
    p.add_argument("--refs", type=Path, default=REFS, help="The stored actions (JSON).")
    args = p.parse_args()
    folder, store = args.checkpoints, args.refs
    refs = json.loads(store.read_text()) if store.exists() else {}
    files = shipped(folder)
    bad = 0
    for path in files:
        name, digest = key(path, folder), checkpoint_hash(path)
        entry = refs.get(name)
        if entry is not None and entry["sha256"] == digest and not args.write:
            diff = float(np.abs(np.array(actions(path)) - np.array(entry["actions"])).max())
            bad += diff > TOLERANCE
            print(f"{name}: max |diff| {diff:.2e}{'  CHANGED' if diff > TOLERANCE else ''}")
        elif args.write and (entry is None or entry["sha256"] != digest):
            refs[name] = {"sha256": digest, "steps": STEPS, "seed": SEED, "actions": actions(path)}
            print(f"{name}: written")
        elif not args.write:
            bad += 1
            print(f"{name}: no stored actions for this file (run with --write)")
    if args.write:
        refs = {k: v for k, v in sorted(refs.items()) if (folder / k).exists()}
        write_text(store, json.dumps(refs, indent=1) + "\n")
        print(f"wrote {store} ({len(refs)} checkpoints)")
    elif bad:
        sys.exit(f"{bad} of {len(files)} checkpoints act differently or have no stored actions")


if __name__ == "__main__":
    main()
