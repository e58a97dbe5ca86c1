"""What the benchmarks print about where they ran: git revisions of the trees compared, and the CPU.

Shared by ``exact_speed.py`` and ``revision_speed.py`` (they import it from their own folder).
"""

from __future__ import annotations

import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def git(*args: str, cwd: Path = ROOT) -> str:
    """The output of ``git -C cwd args...``; CalledProcessError if git fails."""
    return subprocess.run(["git", "-C", str(cwd), *args], check=True, capture_output=True, text=True).stdout.strip()


def describe_new(tree: Path) -> str:
    """'<HEAD> (clean)' or '<HEAD> + uncommitted changes' of the tree, or that it is no git tree."""
    try:
        head = git("rev-parse", "--short", "HEAD", cwd=tree)
        dirty = git("--no-optional-locks", "status", "--porcelain", cwd=tree)
    except subprocess.CalledProcessError:
        return "(not a git tree)"
    return f"{head} + uncommitted changes" if dirty else f"{head} (clean)"


def cpu_model() -> str:
    """The CPU's model name from /proc/cpuinfo, or '(unknown CPU)'."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return "(unknown CPU)"


def extract_revision(rev: str, dest: Path, paths: tuple[str, ...]) -> None:
    """``paths`` of git revision ``rev`` of this repository written into ``dest`` (``git archive``)."""
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", rev, *paths], check=True, capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(dest)], input=archive, check=True)
