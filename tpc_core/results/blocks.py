"""Rewrite one generated block of README.md: the text between ``<!-- NAME:begin -->`` and ``<!-- NAME:end -->``.

Used by the scripts that regenerate README's figures and tables from the checkpoints' cards, so that no number
in those blocks is typed by hand.
"""

from __future__ import annotations

from pathlib import Path


def rewrite_block(readme: Path, name: str, text: str) -> None:
    """Replace the block ``name`` of ``readme`` with ``text``; a clear error when its markers are missing."""
    begin, end = f"<!-- {name}:begin -->", f"<!-- {name}:end -->"
    content = readme.read_text()
    if begin not in content or end not in content:
        raise SystemExit(f"{readme} lacks the markers {begin} ... {end}")
    head, rest = content.split(begin, 1)
    _, tail = rest.split(end, 1)
    readme.write_text(f"{head}{begin}\n{text}\n{end}{tail}")


def publish(text: str, readme: Path | None, name: str) -> None:
    """Print ``text`` and, where ``readme`` is given, make it the file's block ``name`` (the scripts' ``--readme``)."""
    print(text)
    if readme:
        rewrite_block(readme, name, text)
        print(f"rewrote the {name} block of {readme}")
