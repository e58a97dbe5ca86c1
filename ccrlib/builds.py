"""Compiled shared libraries built on this machine and cached on disk: the compiler, the cache
folder, and durable, verified writes. Used by the network kernel (:mod:`ccrlib.learn.native`) and
the compiled exact model (:mod:`ccrlib.model.compiled`).

* The compiler is ``$CC`` (which may carry words, e.g. ``ccache gcc``), else the first of ``cc``,
  ``gcc``, ``clang`` on the ``PATH``.
* The cache is ``$CCRLIB_NATIVE_CACHE``, else ``$XDG_CACHE_HOME/ccrlib``, else ``~/.cache/ccrlib``;
  where it cannot be created, a private temporary folder for this process only.
* Beside each library a ``.sha256`` file holds its size and SHA-256 digest, written after the
  library; a cached library counts only when both agree (a library cut short by a full disk or a
  crash would else be mapped as it is, and the process killed by SIGBUS on touching its missing
  pages). Each write is atomic (a temporary file in the cache folder, flushed with ``fsync``, then
  ``os.replace``), so parallel processes may build the same library at once.
"""

from __future__ import annotations

import hashlib
import os
import platform
import shlex
import shutil
import subprocess
import tempfile
from pathlib import Path

__all__ = ["find_compiler", "compiler_version", "cache_dir", "cpu_flags", "build_library", "digest_path",
           "is_intact", "remove_library"]

_private: dict = {}


def find_compiler() -> tuple[list[str] | None, str | None]:
    """The C compiler to build with: (its command as a list, None), or (None, why there is none).
    ``$CC``, if set, is used alone (it may carry words, e.g. ``ccache gcc``); else the first of
    ``cc``, ``gcc``, ``clang`` on the ``PATH``."""
    if os.environ.get("CC", "").strip():
        cc = shlex.split(os.environ["CC"])
        found = shutil.which(cc[0])
        if found is None:
            return None, f"$CC={os.environ['CC']!r} is not found"
        return [found, *cc[1:]], None
    for name in ("cc", "gcc", "clang"):
        if shutil.which(name):
            return [shutil.which(name)], None
    return None, "no C compiler ($CC, cc, gcc or clang) found"


def compiler_version(cc: list[str]) -> str:
    """The compiler's ``--version`` text; OSError or subprocess.SubprocessError if it does not run."""
    return subprocess.run([*cc, "--version"], capture_output=True, text=True, errors="replace", timeout=30).stdout


def cache_dir() -> Path:
    """The cache folder of compiled libraries (created), or a private temporary one where it cannot be."""
    if os.environ.get("CCRLIB_NATIVE_CACHE"):
        cache = Path(os.environ["CCRLIB_NATIVE_CACHE"])
    else:
        cache = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "ccrlib"
    try:
        cache.mkdir(parents=True, exist_ok=True)
    except OSError:
        # Not a shared, predictable folder in /tmp: a private one, for this process only.
        cache = Path(_private.setdefault("cache", tempfile.mkdtemp(prefix="ccrlib-native-")))
    return cache


def cpu_flags() -> str:
    """The CPU's flags line (code built with ``-march=native`` is only valid on that CPU)."""
    try:
        for line in Path("/proc/cpuinfo").read_text(errors="replace").splitlines():
            if line.startswith(("flags", "Features")):
                return line
    except OSError:
        pass
    return platform.processor() or platform.machine()


def build_library(stem: str, source: Path, cc: list[str], version: str, compile_flags: tuple[str, ...],
                  link_flags: tuple[str, ...] = ("-shared",), libs: tuple[str, ...] = ("-lm",),
                  key: tuple[bytes, ...] = (), timeout: float = 600.0) -> Path:
    """The path of ``source`` (a C file) compiled with ``compile_flags`` and linked as a shared library
    in a separate step with ``link_flags`` (so that, e.g., ``-ffast-math`` never reaches the link:
    GCC before 13 then links ``crtfastmath.o``, whose constructor makes the whole process flush
    subnormal numbers to zero). Cached under ``<stem>-<digest>.so``, keyed by the source, the
    commands, the compiler's version, the CPU's flags and ``key``. RuntimeError naming the
    compiler's last message when a step fails."""
    parts = [source.read_bytes(), shlex.join(cc).encode(), " ".join(compile_flags).encode(),
             " ".join(link_flags + libs).encode(), version.encode(), cpu_flags().encode(), platform.machine().encode()]
    digest = hashlib.sha256(b"\0".join([*key, *parts])).hexdigest()[:16]
    cache = cache_dir()
    target = cache / f"{stem}-{digest}.so"
    if is_intact(target):
        return target
    with tempfile.TemporaryDirectory(dir=cache) as tmp:
        obj, lib = Path(tmp) / f"{stem}.o", Path(tmp) / f"{stem}.so"
        for step in ([*cc, *compile_flags, "-c", str(source), "-o", str(obj)],
                     [*cc, *link_flags, str(obj), "-o", str(lib), *libs]):
            done = subprocess.run(step, capture_output=True, text=True, errors="replace", timeout=timeout)
            if done.returncode != 0:
                message = (done.stderr.strip() or done.stdout.strip() or "no message").splitlines()[-1]
                raise RuntimeError(f"{Path(cc[0]).name} exited with {done.returncode}: {message}")
        data = lib.read_bytes()
        # The library first, its digest second: a digest on disk always describes a complete
        # library written before it (a reader that sees a newer library with an older digest
        # finds them disagree and builds again, which is safe).
        _write_durably(lib, data, target)
        _write_durably(Path(tmp) / f"{stem}.so.sha256", _digest_line(data), digest_path(target))
    return target


def digest_path(library: Path) -> Path:
    """The ``.sha256`` file beside a library."""
    return library.with_name(library.name + ".sha256")


def is_intact(library: Path) -> bool:
    """Whether ``library`` exists and has the size and SHA-256 digest its ``.sha256`` file records."""
    try:
        recorded = digest_path(library).read_bytes()
        data = library.read_bytes()
    except OSError:
        return False
    return recorded == _digest_line(data)


def remove_library(library: Path) -> None:
    """Delete a cached library and its digest (never reuse a rejected build)."""
    library.unlink(missing_ok=True)
    digest_path(library).unlink(missing_ok=True)


def _digest_line(data: bytes) -> bytes:
    return f"{len(data)} {hashlib.sha256(data).hexdigest()}\n".encode()


def _write_durably(scratch: Path, data: bytes, target: Path) -> None:
    """Write ``data`` to ``scratch`` (a file in ``target``'s folder), flush it to disk, then
    rename it onto ``target`` and flush the folder: ``target`` is never seen incomplete."""
    with open(scratch, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(scratch, target)
    try:
        folder = os.open(target.parent, os.O_RDONLY)
    except OSError:
        return                                   # a folder that cannot be opened cannot be synced
    try:
        os.fsync(folder)
    except OSError:
        pass
    finally:
        os.close(folder)
