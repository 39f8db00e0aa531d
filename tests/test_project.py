"""The project as a newcomer meets it: README's commands exist, README fits a page, the shipped checkpoints fit
their size budget."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
#: git's ``checkpoints/`` may hold at most this many bytes (a clone stays quick; superseded files leave it).
CHECKPOINT_BUDGET = 200 * 10**6
README_LINES = 200


def _make_targets() -> set[str]:
    text = (ROOT / "Makefile").read_text()
    return set(re.findall(r"^([A-Za-z][\w-]*):", text, flags=re.M))


def test_readme_commands_are_makefile_targets():
    readme = (ROOT / "README.md").read_text()
    named = set(re.findall(r"^make ([\w-]+)", readme, flags=re.M))
    assert {"serve", "test", "test-all"} <= named, named  # the two commands (and the complete suite)
    assert named <= _make_targets(), named - _make_targets()


def test_the_fast_and_the_complete_suite_differ_only_by_the_slow_marker():
    text = (ROOT / "Makefile").read_text()
    fast = text.split("\ntest:", 1)[1].split("\n\n", 1)[0]
    full = text.split("\ntest-all:", 1)[1].split("\n\n", 1)[0]
    assert '-m pytest -q -m "not slow"' in fast and "ruff check" in fast
    assert "-m pytest -q\n" in full + "\n" and "browser" in full.splitlines()[0] and "ruff check" in full
    ci = (ROOT / ".ci" / "run").read_text()
    assert "make test-all" in ci and "passed" in ci  # CI runs everything and fails when no test ran


def test_readme_fits_a_page():
    lines = (ROOT / "README.md").read_text().splitlines()
    assert len(lines) <= README_LINES, f"README.md has {len(lines)} lines (at most {README_LINES})"


def test_shipped_checkpoints_stay_within_their_size_budget():
    try:
        listed = subprocess.run(["git", "ls-files", "-z", "checkpoints"], cwd=ROOT, capture_output=True,
                                check=True).stdout.decode().split("\0")
        files = [ROOT / f for f in listed if f]
    except (OSError, subprocess.CalledProcessError):  # not a git checkout: everything under the folder
        files = [f for f in (ROOT / "checkpoints").rglob("*") if f.is_file()]
    total = sum(f.stat().st_size for f in files if f.is_file())
    assert files and total > 0
    assert total <= CHECKPOINT_BUDGET, f"checkpoints/ holds {total / 1e6:.1f} MB (budget {CHECKPOINT_BUDGET / 1e6} MB)"
