"""Every repository path and every ``ccrlib.`` name that the reader-facing files name exists.

Checked files: README.md, data/README.md, environment.txt, .ci/run and book/reproducibility.md.
A path counts when its first component is a top-level entry of the repository (``ccrlib/...``, ``tests/...``,
``notebooks/...``, ...); names with placeholders (``NN_name``, ``<...>``, ``$VAR``, ``*``) are
patterns, not paths. A dotted ``ccrlib.x.y`` must import as a module or be an attribute of one.
"""

from __future__ import annotations

import importlib
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FILES = ("README.md", "data/README.md", "environment.txt", ".ci/run", "book/reproducibility.md")
TOP = {p.name for p in ROOT.iterdir() if not p.name.startswith(".git")} - {".venv", ".ci-venv"}
PLACEHOLDER = re.compile(r"NN_|<|>|\$|\*|\{|\}|DIR")
#: What a build writes (the book's HTML): named, not committed.
GENERATED = ("book/_build/",)


def _tokens(text: str) -> set[str]:
    """Backticked words and bare path-like words (a/b/c, ccrlib.x.y) of a text."""
    words = set(re.findall(r"`([^`\s]+)`", text))
    words |= set(re.findall(r"(?<![\w/.$-])((?:\.?[\w-]+/)+[\w.-]*|ccrlib(?:\.\w+)+)(?![*\w])", text))
    return {w.rstrip(".,;:)'\"") for w in words}


def _paths(text: str) -> list[str]:
    out = []
    for w in _tokens(text):
        first = w.split("/")[0]
        if "/" in w and first in TOP and not PLACEHOLDER.search(w) and not w.startswith(GENERATED):
            out.append(w)
    return sorted(out)


def _names(text: str) -> list[str]:
    return sorted(w.split("(")[0] for w in _tokens(text) if re.fullmatch(r"ccrlib(\.\w+)+(\(.*)?", w))


def _resolves(name: str) -> bool:
    parts = name.split(".")
    for k in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:k]))
        except ImportError:
            continue
        for attr in parts[k:]:
            if not hasattr(obj, attr):
                return False
            obj = getattr(obj, attr)
        return True
    return False


@pytest.mark.parametrize("name", FILES)
def test_named_paths_exist(name):
    text = (ROOT / name).read_text(encoding="utf-8")
    missing = [p for p in _paths(text) if not (ROOT / p).exists()]
    assert not missing, f"{name} names paths that do not exist: {missing}"


@pytest.mark.parametrize("name", FILES)
def test_named_ccrlib_names_exist(name):
    text = (ROOT / name).read_text(encoding="utf-8")
    missing = [n for n in _names(text) if not _resolves(n)]
    assert not missing, f"{name} names ccrlib objects that do not exist: {missing}"


def test_the_check_finds_paths():
    """The extraction is not vacuous: the README names many paths and names."""
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    assert len(_paths(text)) > 20 and len(_names(text)) > 10
