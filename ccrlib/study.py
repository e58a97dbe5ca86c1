"""The study runner: execute every notebook in order and record what it did.

Usage::

    python -m ccrlib.study [--profile full|smoke] [--only NN ...] [--out DIR] [--notebooks DIR]

For each ``notebooks/NN_*.py`` (sorted by name) the runner converts the jupytext source
with ``jupytext.read``, executes it with papermill (kernel ``python3``, working
directory = the notebooks folder, parameter ``profile`` injected after the cell tagged
``parameters``) and writes the executed notebook to ``<results root>/notebooks/NN_*.ipynb``.

The results root is ``--out`` if given, else ``$CCR_RESULTS``, else ``<repo>/results``
for the full profile and ``<repo>/results-<profile>`` (gitignored) for any other, so a
smoke run never overwrites the committed full results.
The kernels inherit the environment, so the runner exports

- ``PYTHONPATH`` (repo root prepended): the kernels can ``import ccrlib``;
- ``CCR_PROFILE``: the profile, for code that reads it rather than the parameter;
- ``CCR_RESULTS``: the results root, so ``ccrlib.paths.figures_dir()`` etc. in the
  notebook write under the same (possibly redirected) root.

These are set only while the runner executes and restored afterwards.

``<results root>/manifest.json`` is rewritten atomically after every notebook, so an
interrupted run still leaves an accurate record. Per notebook it holds the name,
source, parameters, status (``ok`` / ``failed`` / ``skipped`` / ``running``), start
time, wall time, the files written under the results root (found by comparing
modification times before and after) and, on failure, the cell that failed. Overall it
holds the code version (``git describe --always --dirty``), Python / torch / papermill
/ jupytext versions, profile and total wall time.

Notebooks depend on earlier ones (02 writes the datasets that 03-05 train on), so the
first failure stops the run; the notebooks after it are recorded as ``skipped``. With
``--only`` the entries of notebooks that were not run are kept from the previous
manifest (each entry carries its own code version and profile).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterable, Iterator, Sequence
from datetime import datetime, timezone
from importlib import metadata
from pathlib import Path
from typing import Any

from ccrlib import paths
from ccrlib.profiles import PROFILE_NAMES, resolve_profile

KERNEL_NAME = "python3"
KERNELSPEC = {"name": KERNEL_NAME, "display_name": "Python 3 (ipykernel)", "language": "python"}
MANIFEST_NAME = "manifest.json"


# --------------------------------------------------------------------------------------
# Discovery
# --------------------------------------------------------------------------------------


def find_notebooks(notebooks_dir: Path, only: Iterable[str] | None = None) -> list[Path]:
    """Return the jupytext sources ``NN_*.py`` of ``notebooks_dir``, sorted by name.

    :param notebooks_dir: folder holding the notebooks.
    :param only: notebook numbers (``"01"``, ``"3"``) or full stems (``"03_ann_vs_pinn"``)
        to keep; ``None`` keeps all.
    :returns: paths of the selected sources.
    :raises ValueError: if an ``only`` entry matches no notebook.
    """
    sources = sorted(p for p in Path(notebooks_dir).glob("[0-9][0-9]_*.py") if p.is_file())
    if only is None:
        return sources
    selected: list[Path] = []
    for key in only:
        key = str(key)
        matches = [p for p in sources if p.stem == key or p.stem.split("_", 1)[0] == key.zfill(2)]
        if not matches:
            names = ", ".join(p.stem for p in sources) or "none"
            raise ValueError(f"--only {key!r} matches no notebook in {notebooks_dir} (found: {names})")
        selected.extend(m for m in matches if m not in selected)
    return sorted(selected)


# --------------------------------------------------------------------------------------
# Small helpers
# --------------------------------------------------------------------------------------


def code_version(repo: Path = paths.ROOT) -> str:
    """Return ``git describe --always --dirty`` of ``repo``, or ``"unknown"`` if that fails.

    It fails, for instance, outside a git checkout or before the first commit.
    """
    try:
        proc = subprocess.run(
            ["git", "describe", "--always", "--dirty"],
            cwd=repo,
            capture_output=True,
            text=True,
            timeout=30,
        )
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    out = proc.stdout.strip()
    return out if proc.returncode == 0 and out else "unknown"


def _version(dist: str) -> str:
    """Installed version of distribution ``dist`` (read from metadata: no slow import of torch)."""
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return "not installed"


def _snapshot(root: Path) -> dict[str, tuple[int, int]]:
    """Map each file under ``root`` (relative POSIX path) to ``(mtime_ns, size)``."""
    if not root.is_dir():
        return {}
    snap: dict[str, tuple[int, int]] = {}
    for p in root.rglob("*"):
        # Skip our own manifest and its temporary files: they are bookkeeping, not outputs.
        if p.name == MANIFEST_NAME or p.name.startswith(".manifest-"):
            continue
        try:
            st = p.stat()
        except OSError:  # vanished between listing and stat
            continue
        if p.is_file():
            snap[p.relative_to(root).as_posix()] = (st.st_mtime_ns, st.st_size)
    return snap


def _changed(before: dict[str, tuple[int, int]], after: dict[str, tuple[int, int]]) -> list[str]:
    """Files present in ``after`` that are new or whose mtime/size differ from ``before``."""
    return sorted(k for k, v in after.items() if before.get(k) != v)


def _rel(path: Path) -> str:
    """``path`` relative to the repository root if it lies inside, else absolute."""
    path = Path(path).resolve()
    try:
        return path.relative_to(paths.ROOT).as_posix()
    except ValueError:
        return str(path)


def _utc_now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


@contextlib.contextmanager
def _environ(updates: dict[str, str]) -> Iterator[None]:
    """Set environment variables for the duration of the block, then restore them.

    Kernels are child processes, so they see these values; restoring keeps
    ``run_study`` side-effect free for callers such as the tests.
    """
    saved = {k: os.environ.get(k) for k in updates}
    os.environ.update(updates)
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def write_manifest(manifest: dict[str, Any], results_root: Path) -> Path:
    """Write ``manifest`` to ``<results_root>/manifest.json`` atomically.

    The JSON goes to a temporary file in the same folder, which then replaces the
    manifest in one ``os.replace``: a reader never sees a half-written file.

    :returns: path of the manifest.
    """
    results_root.mkdir(parents=True, exist_ok=True)
    target = results_root / MANIFEST_NAME
    fd, tmp = tempfile.mkstemp(dir=results_root, prefix=".manifest-", suffix=".json.tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            json.dump(manifest, f, indent=2)
            f.write("\n")
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    return target


def _load_previous_entries(results_root: Path) -> dict[str, dict[str, Any]]:
    """Per-notebook entries of an existing manifest (empty if none or unreadable)."""
    try:
        old = json.loads((results_root / MANIFEST_NAME).read_text(encoding="utf-8"))
        return {e["name"]: e for e in old.get("notebooks", [])}
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return {}


def _failure_info(exc: BaseException) -> dict[str, Any]:
    """Describe a notebook failure: the cell (if papermill knows it) and the error."""
    import papermill

    if isinstance(exc, papermill.PapermillExecutionError):
        # cell_index counts the cells of the *executed* notebook, which has papermill's
        # injected-parameters cell after the parameters cell; the first source line
        # identifies the cell unambiguously.
        lines = (exc.source or "").strip().splitlines()
        return {
            "cell_index": exc.cell_index,
            "execution_count": exc.exec_count,
            "cell_first_line": lines[0] if lines else "",
            "ename": exc.ename,
            "evalue": exc.evalue,
        }
    # Kernel death, timeout, bad notebook...: papermill knows no cell.
    return {
        "cell_index": None,
        "execution_count": None,
        "cell_first_line": None,
        "ename": type(exc).__name__,
        "evalue": str(exc),
    }


def _describe_failure(name: str, failure: dict[str, Any]) -> str:
    where = ""
    if failure.get("cell_index") is not None:
        where = (
            f" in cell {failure['cell_index']} of the executed notebook"
            f" (execution count {failure['execution_count']}, starts {failure['cell_first_line']!r})"
        )
    return f"notebook {name} FAILED{where}: {failure['ename']}: {failure['evalue']}"


# --------------------------------------------------------------------------------------
# Runner
# --------------------------------------------------------------------------------------


def results_root_for(profile: str, out: str | os.PathLike[str] | None = None) -> Path:
    """Return the results root a run writes to.

    ``out`` if given, else ``$CCR_RESULTS`` if set, else ``<repo>/results`` for the
    full profile. A non-full profile with neither goes to ``<repo>/results-<profile>``
    (gitignored): a smoke run must never overwrite the committed full results.

    :param profile: resolved profile name.
    :param out: explicit results root, or ``None``.
    :returns: absolute path (not created).
    """
    if out is not None:
        return Path(out).expanduser().resolve()
    if os.environ.get("CCR_RESULTS") or profile == "full":
        return Path(os.environ.get("CCR_RESULTS") or paths.ROOT / "results").expanduser().resolve()
    return paths.ROOT / f"results-{profile}"


def run_study(
    profile: str | None = None,
    only: Sequence[str] | None = None,
    out: str | os.PathLike[str] | None = None,
    notebooks_dir: str | os.PathLike[str] | None = None,
    extra_parameters: dict[str, str] | None = None,
) -> dict[str, Any]:
    """Execute the study notebooks in order and write the manifest.

    :param profile: ``"full"`` or ``"smoke"``; ``None`` -> ``$CCR_PROFILE`` -> ``"full"``.
    :param only: notebook numbers or stems to run (see :func:`find_notebooks`); ``None`` runs all.
    :param out: results root; ``None`` -> ``$CCR_RESULTS`` -> ``<repo>/results`` (full)
        or ``<repo>/results-<profile>`` (other profiles), see :func:`results_root_for`.
    :param notebooks_dir: folder of the ``NN_*.py`` sources; ``None`` -> ``<repo>/notebooks``.
    :param extra_parameters: further notebook parameters (strings), passed to every notebook run,
        e.g. ``{"recording": "/data/lab.csv"}`` for notebook 05.
    :returns: the manifest (also written to ``<results root>/manifest.json``). Its
        ``"status"`` is ``"ok"`` or ``"failed"``; on failure ``manifest["failure"]``
        names the notebook and the cell. It does not raise on a notebook failure.
    :raises ValueError: for an unknown profile, an ``only`` entry that matches nothing,
        or no notebooks at all.
    """
    import jupytext
    import papermill
    from tqdm.auto import tqdm

    profile = resolve_profile(profile)
    nb_dir = Path(notebooks_dir).resolve() if notebooks_dir is not None else paths.NOTEBOOKS
    results_root = results_root_for(profile, out)
    sources = find_notebooks(nb_dir, only)
    if not sources:
        raise ValueError(f"no notebooks NN_*.py found in {nb_dir}")
    executed_dir = results_root / "notebooks"
    executed_dir.mkdir(parents=True, exist_ok=True)

    parameters = {"profile": profile, **(extra_parameters or {})}
    entries = _load_previous_entries(results_root) if only is not None else {}
    version = code_version()
    for src in sources:  # planned entries first, so the manifest shows what is still to come
        entries[src.stem] = {
            "name": src.stem,
            "source": _rel(src),
            "executed": _rel(executed_dir / f"{src.stem}.ipynb"),
            "parameters": parameters,
            "profile": profile,
            "code_version": version,
            "status": "skipped",
            "start_time_utc": None,
            "wall_time_s": None,
            "outputs_written": [],
        }

    manifest: dict[str, Any] = {
        "status": "running",
        "profile": profile,
        "code_version": version,
        "python_version": platform.python_version(),
        "torch_version": _version("torch"),
        "papermill_version": _version("papermill"),
        "jupytext_version": _version("jupytext"),
        "platform": platform.platform(),
        "results_root": str(results_root),
        "start_time_utc": _utc_now(),
        "total_wall_time_s": None,
        "notebooks_run": [s.stem for s in sources],
        "failure": None,
        "notebooks": [],
    }

    def save() -> None:
        manifest["notebooks"] = [entries[k] for k in sorted(entries)]
        write_manifest(manifest, results_root)

    pythonpath = os.pathsep.join(p for p in (str(paths.ROOT), os.environ.get("PYTHONPATH", "")) if p)
    env = {"PYTHONPATH": pythonpath, "CCR_PROFILE": profile, "CCR_RESULTS": str(results_root)}

    t_study = time.perf_counter()
    failure: dict[str, Any] | None = None
    print(f"study: profile={profile}, {len(sources)} notebook(s), results -> {results_root}", flush=True)
    with _environ(env):
        # disable=None: a live bar on a terminal, none in logs (the lines below still print).
        bar = tqdm(sources, desc="study", unit="nb", file=sys.stdout, disable=None)
        for i, src in enumerate(bar, start=1):
            name = src.stem
            entry = entries[name]
            bar.set_postfix_str(name)
            bar.write(f"[{i}/{len(sources)}] {name} ...")
            entry.update(status="running", start_time_utc=_utc_now())
            save()

            target = executed_dir / f"{name}.ipynb"
            before = _snapshot(results_root)
            t0 = time.perf_counter()
            try:
                nb = jupytext.read(src)
                # Header-less jupytext sources carry no kernelspec; papermill needs one.
                nb.metadata["kernelspec"] = dict(KERNELSPEC)
                papermill.execute_notebook(
                    nb,
                    str(target),
                    parameters=parameters,
                    kernel_name=KERNEL_NAME,
                    cwd=str(nb_dir),
                    progress_bar=False,
                )
            except Exception as exc:  # any failure of one notebook is recorded, not fatal here
                failure = {"notebook": name, "source": _rel(src), **_failure_info(exc)}
                entry.update(status="failed", failure=failure)
            else:
                entry["status"] = "ok"
            entry["wall_time_s"] = round(time.perf_counter() - t0, 3)
            entry["outputs_written"] = _changed(before, _snapshot(results_root))
            save()

            status = "ok" if failure is None else "FAILED"
            bar.write(f"[{i}/{len(sources)}] {name}: {status} in {entry['wall_time_s']:.1f} s")
            if failure is not None:
                bar.write("  " + _describe_failure(name, failure))
                bar.write(f"  executed notebook with the traceback: {target}")
                break
        bar.close()

    manifest["status"] = "ok" if failure is None else "failed"
    manifest["failure"] = failure
    manifest["total_wall_time_s"] = round(time.perf_counter() - t_study, 3)
    save()
    print(
        f"study {manifest['status']} in {manifest['total_wall_time_s']:.1f} s; "
        f"manifest: {results_root / MANIFEST_NAME}",
        flush=True,
    )
    return manifest


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry point; returns the process exit status (0 ok, 1 failed)."""
    parser = argparse.ArgumentParser(
        prog="python -m ccrlib.study",
        description="Execute notebooks/NN_*.py in order with papermill and write the manifest.",
    )
    parser.add_argument(
        "--profile",
        choices=PROFILE_NAMES,
        default=None,
        help="study profile (default: $CCR_PROFILE, else full)",
    )
    parser.add_argument(
        "--only", nargs="+", metavar="NN", default=None, help="run only these notebooks, e.g. --only 01 03"
    )
    parser.add_argument(
        "--out",
        metavar="DIR",
        default=None,
        help="results root (default: $CCR_RESULTS, else <repo>/results for full, <repo>/results-smoke for smoke)",
    )
    parser.add_argument(
        "--notebooks",
        metavar="DIR",
        default=None,
        help="folder of the NN_*.py sources (default: <repo>/notebooks)",
    )
    parser.add_argument(
        "-p",
        "--param",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="a further notebook parameter (a string), e.g. -p recording=/data/lab.csv for notebook 05",
    )
    args = parser.parse_args(argv)
    extra = {}
    for item in args.param:
        name, sep, value = item.partition("=")
        if not sep or not name.isidentifier() or name == "profile":
            parser.error(f"-p expects NAME=VALUE with a parameter name other than profile, got {item!r}")
        extra[name] = value
    try:
        manifest = run_study(profile=args.profile, only=args.only, out=args.out, notebooks_dir=args.notebooks,
                             extra_parameters=extra)
    except ValueError as exc:
        parser.error(str(exc))  # exits with status 2
    if manifest["status"] != "ok":
        print(_describe_failure(manifest["failure"]["notebook"], manifest["failure"]), file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
