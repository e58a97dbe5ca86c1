"""Tests of the study runner (``ccrlib.study``) on tiny throwaway notebooks.

The notebooks are written into ``tmp_path`` and executed by real kernels (about 1 s
each), so these tests check the whole chain: jupytext conversion, papermill parameter
injection, environment passed to the kernel, manifest, failure report, redirection.
Also here: the two small modules the runner relies on, ``ccrlib.profiles`` and
``ccrlib.paths``.
"""

from __future__ import annotations

import json
import os
import textwrap
from pathlib import Path

import nbformat
import pytest

from ccrlib import paths, study
from ccrlib.profiles import PROFILE_NAMES, get_profile, resolve_profile

# A notebook that records what it received: the injected profile, the profile resolved
# through ccrlib, and the environment variable, all written under figures_dir().
GOOD = '''
# %% [markdown]
# # A throwaway notebook

# %% tags=["parameters"]
profile = None

# %%
import os
from ccrlib import paths
from ccrlib.profiles import get_profile

P = get_profile(profile)
(paths.figures_dir() / "seen.txt").write_text(f"{profile} {P.name} {os.environ['CCR_PROFILE']}")
'''

# Fails in its 2nd code cell (the parameters cell is the 1st).
BAD = '''
# %% tags=["parameters"]
profile = None

# %%
raise RuntimeError("deliberate failure")

# %%
print("never reached")
'''


def _write(folder: Path, name: str, text: str) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / name
    path.write_text(textwrap.dedent(text).lstrip(), encoding="utf-8")
    return path


def _mtimes(root: Path) -> dict[str, int]:
    return {p.relative_to(root).as_posix(): p.stat().st_mtime_ns for p in root.rglob("*")} if root.exists() else {}


def test_success_writes_notebook_manifest_and_outputs(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Default results root is $CCR_RESULTS; the profile reaches the kernel; manifest lists outputs."""
    nb_dir = tmp_path / "notebooks"
    _write(nb_dir, "01_good.py", GOOD)
    results = tmp_path / "env-results"
    monkeypatch.setenv("CCR_RESULTS", str(results))

    manifest = study.run_study(profile="smoke", notebooks_dir=nb_dir)

    assert manifest["status"] == "ok"
    assert manifest["profile"] == "smoke"
    assert (results / "figures" / "seen.txt").read_text() == "smoke smoke smoke"

    executed = results / "notebooks" / "01_good.ipynb"
    nb = nbformat.read(executed, as_version=4)
    assert nb.metadata.papermill.parameters == {"profile": "smoke"}
    assert any("injected-parameters" in c.metadata.get("tags", []) for c in nb.cells)

    on_disk = json.loads((results / "manifest.json").read_text())
    assert on_disk == manifest
    (entry,) = on_disk["notebooks"]
    assert entry["name"] == "01_good"
    assert entry["status"] == "ok"
    assert entry["parameters"] == {"profile": "smoke"}
    assert entry["wall_time_s"] > 0
    assert entry["start_time_utc"].endswith("+00:00")
    assert entry["outputs_written"] == ["figures/seen.txt", "notebooks/01_good.ipynb"]
    for key in ("code_version", "python_version", "torch_version", "total_wall_time_s"):
        assert on_disk[key], key
    assert not list(results.glob(".manifest-*")), "temporary manifest left behind"

    # The runner restores the environment it changed for the kernels.
    assert os.environ["CCR_RESULTS"] == str(results)


def test_failure_names_notebook_and_cell(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A notebook raising in its 2nd code cell: failed manifest, later notebooks skipped, exit 1."""
    nb_dir = tmp_path / "notebooks"
    _write(nb_dir, "01_good.py", GOOD)
    _write(nb_dir, "02_bad.py", BAD)
    _write(nb_dir, "03_after.py", GOOD)
    out = tmp_path / "out"

    manifest = study.run_study(profile="smoke", out=out, notebooks_dir=nb_dir)

    assert manifest["status"] == "failed"
    failure = manifest["failure"]
    assert failure["notebook"] == "02_bad"
    assert failure["ename"] == "RuntimeError"
    assert failure["evalue"] == "deliberate failure"
    assert failure["cell_first_line"] == 'raise RuntimeError("deliberate failure")'
    # Executed notebook: parameters (0), injected parameters (1), failing cell (2).
    assert failure["cell_index"] == 2
    statuses = {e["name"]: e["status"] for e in manifest["notebooks"]}
    assert statuses == {"01_good": "ok", "02_bad": "failed", "03_after": "skipped"}
    assert json.loads((out / "manifest.json").read_text())["status"] == "failed"
    # papermill keeps the executed notebook, traceback included, for inspection.
    assert (out / "notebooks" / "02_bad.ipynb").is_file()

    capsys.readouterr()
    rc = study.main(["--profile", "smoke", "--only", "02", "--out", str(out), "--notebooks", str(nb_dir)])
    err = capsys.readouterr()
    assert rc == 1
    assert "02_bad" in err.err and "cell 2" in err.err and "RuntimeError: deliberate failure" in err.err
    # --only keeps the entries of notebooks it did not run.
    statuses = {e["name"]: e["status"] for e in json.loads((out / "manifest.json").read_text())["notebooks"]}
    assert statuses["01_good"] == "ok" and statuses["02_bad"] == "failed"


def test_out_redirects_everything_away_from_repo_results(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """With ``out=``, even without $CCR_RESULTS, nothing is written under <repo>/results."""
    nb_dir = tmp_path / "notebooks"
    _write(nb_dir, "01_good.py", GOOD)
    out = tmp_path / "redirected"
    monkeypatch.delenv("CCR_RESULTS", raising=False)
    before = _mtimes(paths.ROOT / "results")

    manifest = study.run_study(profile="smoke", out=out, notebooks_dir=nb_dir)

    assert manifest["status"] == "ok"
    assert (out / "figures" / "seen.txt").is_file()
    assert (out / "notebooks" / "01_good.ipynb").is_file()
    assert (out / "manifest.json").is_file()
    assert _mtimes(paths.ROOT / "results") == before


def test_results_root_default_protects_committed_results(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """--out > $CCR_RESULTS > results/ (full only); smoke never defaults to results/."""
    monkeypatch.delenv("CCR_RESULTS", raising=False)
    assert study.results_root_for("full") == paths.ROOT / "results"
    assert study.results_root_for("smoke") == paths.ROOT / "results-smoke"
    assert study.results_root_for("smoke", tmp_path / "o") == tmp_path / "o"
    monkeypatch.setenv("CCR_RESULTS", str(tmp_path / "e"))
    assert study.results_root_for("smoke") == tmp_path / "e"
    assert study.results_root_for("full", tmp_path / "o") == tmp_path / "o"


def test_only_selects_and_rejects(tmp_path: Path) -> None:
    """``--only`` accepts numbers or stems and refuses a number that matches nothing."""
    _write(tmp_path, "01_a.py", GOOD)
    _write(tmp_path, "02_b.py", GOOD)
    _write(tmp_path, "notes.py", GOOD)  # not NN_*: never a study notebook
    assert [p.name for p in study.find_notebooks(tmp_path)] == ["01_a.py", "02_b.py"]
    assert [p.name for p in study.find_notebooks(tmp_path, ["2"])] == ["02_b.py"]
    assert [p.name for p in study.find_notebooks(tmp_path, ["02_b", "01"])] == ["01_a.py", "02_b.py"]
    with pytest.raises(ValueError, match="matches no notebook"):
        study.find_notebooks(tmp_path, ["07"])


def test_resolve_profile(monkeypatch: pytest.MonkeyPatch) -> None:
    """Explicit name > $CCR_PROFILE > "full"; anything else is refused with the valid names."""
    monkeypatch.delenv("CCR_PROFILE", raising=False)
    assert resolve_profile(None) == "full"
    monkeypatch.setenv("CCR_PROFILE", "smoke")
    assert resolve_profile(None) == "smoke"
    assert resolve_profile("full") == "full"
    with pytest.raises(ValueError, match="full, smoke"):
        resolve_profile("huge")
    assert set(PROFILE_NAMES) == {"full", "smoke"}
    assert get_profile("full").discretization_orders == (1, 2, 3, 4, 5)
    assert get_profile("smoke").discretization_orders == (1, 2, 3)


def test_paths_read_environment_at_call_time(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The ``*_dir()`` helpers follow $CCR_RESULTS / $CCR_DATA set after import, and create folders."""
    monkeypatch.setenv("CCR_RESULTS", str(tmp_path / "r"))
    monkeypatch.setenv("CCR_DATA", str(tmp_path / "d"))
    assert paths.figures_dir() == tmp_path / "r" / "figures"
    assert paths.tables_dir().is_dir() and paths.models_dir().is_dir()
    assert paths.results_notebooks_dir() == tmp_path / "r" / "notebooks"
    assert paths.data_dir() == tmp_path / "d"
    assert paths.ROOT == Path(study.__file__).resolve().parents[1]
    assert paths.NOTEBOOKS == paths.ROOT / "notebooks"
