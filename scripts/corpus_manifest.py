"""Write assets/corpus/manifest.json: the natural-video corpus's sources (origin, licence, split) and clips.

    python scripts/corpus_manifest.py [--out assets/corpus/manifest.json] [--size 64]

Builds the corpus into the cache first if needed (tpc_core.envs.corpus); prints its size on disk and build time.
"""

from __future__ import annotations

import argparse
import shutil
import time
from pathlib import Path

from tpc_core.envs import corpus


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path("assets/corpus/manifest.json"))
    parser.add_argument("--size", type=int, default=64)
    parser.add_argument("--rebuild", action="store_true", help="delete the cached clips first (times a build)")
    args = parser.parse_args()
    folder = corpus.corpus_dir(args.size)
    if args.rebuild and folder.exists():
        shutil.rmtree(folder)
    start = time.perf_counter()
    data = corpus.write_manifest(args.out, args.size)
    seconds = time.perf_counter() - start
    size = sum(f.stat().st_size for f in folder.glob("*.npy"))
    splits = {s: sum(c["split"] == s for c in data["clips"]) for s in corpus.SPLITS}
    print(f"{len(data['clips'])} clips ({splits['train']} train, {splits['test']} test) from "
          f"{len(data['sources'])} sources; {size / 2**20:.0f} MiB in {folder}; built/read in {seconds:.1f} s")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
