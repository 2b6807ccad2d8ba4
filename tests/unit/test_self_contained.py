"""The repository stands on its own: no source, script, config or document refers to the
reference material kept beside a checkout (``../shared/reference``: the paper, its facts and
architecture notes), which a user of the project does not have."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
OUTSIDE = re.compile(r"\.\./shared/reference|\b(facts|architecture|wave2|paper)\.md\b")
SUFFIXES = {".py", ".md", ".yaml", ".yml", ".toml", ".sh", ".txt", ".cfg"}
SKIP = {".venv", ".git", "out", "hcbf.egg-info", "__pycache__"}


def _files():
    for path in ROOT.rglob("*"):
        if path.is_file() and path.suffix in SUFFIXES and not SKIP.intersection(path.relative_to(ROOT).parts):
            yield path


def test_no_file_refers_to_material_outside_the_repository():
    found = []
    for path in _files():
        if path == Path(__file__).resolve():
            continue
        for number, line in enumerate(path.read_text(errors="replace").splitlines(), 1):
            if OUTSIDE.search(line):
                found.append(f"{path.relative_to(ROOT)}:{number}: {line.strip()}")
    assert not found, "\n".join(found)
