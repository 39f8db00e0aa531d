"""Fit the probes that ship beside checkpoints, on the same frames for every method, and report their quality.

    python scripts/fit_probes.py checkpoints/tpc_cartpole_none_s0.safetensors \\
        checkpoints/spc_cartpole_none_s0.safetensors checkpoints/dreamer_cartpole_none_s0.safetensors \\
        --background none --policy checkpoints/tpc_cartpole_none_s0.safetensors \\
        --out assets/probes/quality_cartpole_none.json

Episodes of ``--policy`` (a competent one, so the cart stays in view) are re-rendered under ``--background``;
each checkpoint's probe is fitted to a held-out plateau, saved as ``<stem>.probe-<background>.safetensors``
(what the app loads) and scored on the last ``--test-episodes``. Prints each probe's foreground error against
the mean frame's (target: at most half) and, for Dreamer, its error against Dreamer's own decoder on the same
frames (target: within 1.5x). See ``tpc_core/analysis/probe_quality.py``.

Under a background that fills the frame with a new natural image every step, ``--loss balanced`` weighs the
agent's pixels (~1% of a cartpole frame) as the background's; whole-frame MSE is then set by the background
alone and no probe draws the cart:

    python scripts/fit_probes.py checkpoints/random_online/{tpc,spc,dreamer}_cartpole_random_s0.safetensors \\
        --background random --policy checkpoints/tpc_cartpole_none_s0.safetensors --loss balanced \\
        --out assets/probes/quality_cartpole_random.json

``--add`` fits only the checkpoints missing from the ``--out`` report (a further seed) and adds their rows, after
checking that the frames and settings are the stored report's.

    python scripts/fit_probes.py --report assets/probes/quality_cartpole_none.json --readme docs/RESULTS.md

rewrites the ``probes`` block (``--block NAME``: another) of a page from a stored report, without fitting.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from tpc_core.analysis.probe_quality import fit_shipped_probes, markdown, merge_reports
from tpc_core.analysis.probes import PROBE_LOSSES, ProbeSettings
from tpc_core.cli_config import background_setting
from tpc_core.files import write_text
from tpc_core.results.blocks import rewrite_block


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("checkpoints", nargs="*", type=Path)
    p.add_argument("--background", default="none", type=background_setting,
                   help="none | video | random | motion | dial | dial@p (the dial at jump probability p)")
    p.add_argument("--policy", type=Path, help="Checkpoint whose policy collects the episodes.")
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--test-episodes", type=int, default=2)
    p.add_argument("--seed", type=int, default=7_000)
    p.add_argument("--max-epochs", type=int, default=ProbeSettings.epochs)
    p.add_argument("--loss", default=ProbeSettings.loss, choices=list(PROBE_LOSSES),
                   help="mse: whole-frame pixel MSE; balanced: the agent's and the background's MSE weighed alike "
                        "(for backgrounds that fill the frame with unpredictable images)")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--no-save", action="store_true", help="Report only; do not write probe files.")
    p.add_argument("--out", type=Path, default=None)
    p.add_argument("--add", action="store_true",
                   help="Fit only the checkpoints missing from the --out report and add them to it.")
    p.add_argument("--report", type=Path, default=None, help="Use this stored report instead of fitting.")
    p.add_argument("--readme", type=Path, default=None, help="Rewrite the <!-- BLOCK --> block of this page.")
    p.add_argument("--block", default="probes", help="Name of the block --readme rewrites.")
    args = p.parse_args()
    if args.report:
        report = json.loads(args.report.read_text())
        print(markdown(report))
        if args.readme:
            rewrite_block(args.readme, args.block, markdown(report))
            print(f"rewrote the {args.block} block of {args.readme}")
        return
    if not args.checkpoints or args.policy is None:
        p.error("give the checkpoints and --policy (or --report)")
    stored = None
    if args.add:
        if args.out is None or not args.out.exists():
            p.error("--add needs --out naming an existing report")
        stored = json.loads(args.out.read_text())
        kept = [c for c in args.checkpoints if c.name in stored["checkpoints"]]
        if kept:
            print("kept from " + str(args.out) + ": " + ", ".join(c.name for c in kept))
        args.checkpoints = [c for c in args.checkpoints if c.name not in stored["checkpoints"]]
        if not args.checkpoints:
            print("nothing to fit: every checkpoint is in the report")
            return
    torch.set_num_threads(args.threads)
    report = fit_shipped_probes(args.checkpoints, args.background, args.policy, args.episodes, args.test_episodes,
                                args.seed, ProbeSettings(epochs=args.max_epochs, loss=args.loss), save=not args.no_save)
    if stored is not None:
        report = merge_reports(stored, report)
    print(f"\nbackground {args.background}, episodes of {report['policy']}; "
          f"{report['test_frames_in_view']:.0%} of the test frames show the agent")
    print(f"{'checkpoint':40s} {'fg MSE':>8s} {'mean frame':>10s} {'ratio':>6s} {'<= 0.5':>6s} "
          f"{'own dec.':>8s} {'probe/own':>9s} {'epochs':>6s} {'s':>5s}")
    for name, row in report["checkpoints"].items():
        own = row["own_decoder"]
        ratio = row["foreground_vs_baseline"]
        print(f"{name:40s} {row['errors']['foreground']:8.4f} {row['baseline']['foreground']:10.4f} {ratio:6.2f} "
              f"{'yes' if ratio <= 0.5 else 'no':>6s} {own['mse'] if own else float('nan'):8.4f} "
              f"{row.get('probe_vs_own_decoder', float('nan')):9.2f} {row['fit']['epochs']:6d} "
              f"{row['fit']['seconds']:5.0f}")
    if args.out:
        write_text(args.out, json.dumps(report, indent=1) + "\n")
        print(f"wrote {args.out}")
    if args.readme:
        rewrite_block(args.readme, args.block, markdown(report))


if __name__ == "__main__":
    main()
