"""Export a training run's checkpoint as a compact, act-only file for shipping (float16, no optimiser).

    python scripts/export_checkpoint.py runs/tpc_cpu_s0/checkpoint.safetensors checkpoints/tpc_s0.safetensors
"""

from __future__ import annotations

import argparse
from pathlib import Path

from tpc_core import checkpoint


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("source", type=Path, help="A run's checkpoint.safetensors.")
    p.add_argument("target", type=Path, help="Where the compact file goes (e.g. checkpoints/NAME.safetensors).")
    args = p.parse_args()
    path, card = checkpoint.export(args.source, args.target)
    print(f"{path}: {path.stat().st_size / 1e6:.1f} MB (from {args.source.stat().st_size / 1e6:.1f} MB); "
          f"{card.method} {card.task} {card.background} seed {card.seed}, {card.env_steps} env steps")


if __name__ == "__main__":
    main()
