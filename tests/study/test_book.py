"""Tests of the book (``ccrlib.study.book``): results page, offline build, and what a browser shows.

The build test runs the study on the smoke profile into a temporary folder (about two
minutes on two cores: the notebooks must be executed by papermill to have outputs; nbmake
keeps none), builds the book from it with warnings as errors, and opens the pages in
headless Chromium. Set ``CCR_BOOK_RESULTS=<dir>`` to build from results that are already
there instead (e.g. ``results-smoke/`` after ``python -m ccrlib.study.runner --profile smoke``).

The Chromium check is skipped, with the reason, where Debian's ``chromium`` is not
installed (``.ci/run`` tries to install it).
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
from pathlib import Path
from urllib.parse import unquote, urlparse

import pandas as pd
import pytest

from ccrlib.paper import paper_table
from ccrlib.study import book
from ccrlib.study import runner as study

TITLE = "Constraint-aware PINNs for a co-manipulative continuum robot"
CORE_NOTEBOOKS = ("01_gvs_model", "02_dataset", "03_ann_vs_pinn", "04_solver_benchmark")


# --------------------------------------------------------------------------------------
# The results page on hand-made tables (fast, no build)
# --------------------------------------------------------------------------------------


def _fake_results(root: Path, table4: bool) -> Path:
    """A results root with the paper's own numbers as 'ours' (so every Δ is zero)."""
    tables = root / "tables"
    tables.mkdir(parents=True)
    p2 = paper_table("table2_reduction_pct")
    t2 = pd.DataFrame({"n_data": p2["n_data"], "noise": p2["noise"], "model": "pinn"})
    stems = (("rel_l2_pct", "rel_l2_reduction"), ("mean_E_phys", "E_phys_reduction"), ("mean_e", "e_reduction"))
    for stem, pcol in stems:
        t2[f"{stem} red. mean [%]"] = p2[pcol]
        t2[f"{stem} red. std [%]"] = 1.0
    t2.to_csv(tables / "table2.csv", index=False)
    p3 = paper_table("table3")
    p3 = p3.replace({"Direct PINN": "PINN (plain PyTorch forward)",
                     "Nonlinear solver": "paper's LM solver (ours, faithful)"})
    extra = pd.DataFrame([["our solver, cold", 1e-12, 1e-13, 1e-13, 15.0],
                          ["PINN (compiled C forward)", 0.1597, 4.456e-4, 1.437e-3, 0.0179742]], columns=p3.columns)
    t3 = pd.concat([p3, extra])
    t3.insert(1, "inputs", "30 benchmark inputs")
    t3.to_csv(tables / "table3.csv", index=False)
    if table4:
        t4 = paper_table("table4").copy()
        t4["model"] = ["before fine-tuning", "after fine-tuning"]
        t4.to_csv(tables / "table4.csv", index=False)
    (root / "figures").mkdir()
    for name in ("01_zero_input_arch.png", "fig3_ann_vs_pinn.png"):
        (root / "figures" / name).write_bytes(b"not really a png")
    return root


def test_results_page_puts_every_paper_table_beside_ours(tmp_path: Path) -> None:
    res = _fake_results(tmp_path / "res", table4=True)
    page = book.results_page(res, tmp_path / "figs")
    for heading in ("## Table II", "## Table III", "## Table IV", "## The paper's figures and ours"):
        assert heading in page
    # Paper's numbers appear in columns headed as the paper's; equal inputs give zero differences.
    assert "paper's [%]" in page and "45.26" in page and "67.88" in page
    assert "+0.0" in page and "1 ×" in page
    assert "before: ours (synthetic)" in page and "after: paper's" in page and "0.497" in page
    assert "not in these results`" not in page
    assert page.count("**Reading.**") == 4  # Tables II, III (two: the pair, the like-for-like rows) and IV
    # Fig. 2 of the paper (the study's "Fig. 3") is ours; Figs. 4-5 are not produced yet.
    assert "fig3_ann_vs_pinn" in page and (tmp_path / "figs" / "fig3_ann_vs_pinn.png").is_file()
    assert page.count("has not written it yet") == 2
    assert "our solver, cold" in page  # our extra Table III rows, without paper columns
    # The like-for-like pairs: each PINN evaluation's speed-up over the LM solve beside the paper's.
    like = page[page.index("**Like for like.**"):page.index("Table III, our further rows")]
    assert "| PINN (plain PyTorch forward) | 30 benchmark inputs | 0.1597 | 0.177 | 101,377 × |" in like
    assert "| PINN (compiled C forward) | 30 benchmark inputs | 0.1597 | 0.018 | 1,000,000 × |" in like
    assert "| paper: Direct PINN | its 30 benchmark configurations | 0.1597 | 0.177 | 101,377 × |" in like
    assert "Our LM solve is 1 times faster than the paper's" in like        # the same LM time as the paper's


def test_results_page_says_what_is_missing(tmp_path: Path) -> None:
    res = _fake_results(tmp_path / "res", table4=False)
    (res / "tables" / "table3.csv").unlink()
    page = book.results_page(res)
    assert "Table IV: not in these results" in page and "table4.csv" in page
    assert "Table III: not in these results" in page
    assert "## Table II" in page and "45.26" in page


def test_pages_print_no_absolute_path_of_the_results(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The results and index pages name the results folder relative to the repo, else by its name."""
    res = _fake_results(tmp_path / "res", table4=False)
    page = book.results_page(res) + book._index_page(res, [])
    assert str(tmp_path) not in page
    assert "Rendered from `res` (no manifest.json there)" in page
    assert "`res/tables/table4.csv` does not exist" in page
    (res / "manifest.json").write_text('{"notebooks": []}')
    assert "Rendered from `res`; per notebook" in book.results_page(res)
    # Inside the repository: the path relative to it.
    monkeypatch.setattr(book.paths, "ROOT", tmp_path)
    page = book.results_page(res)
    assert "Rendered from `res`; per notebook" in page and str(tmp_path) not in page
    monkeypatch.setattr(book.paths, "ROOT", tmp_path.parent)
    assert f"Rendered from `{tmp_path.name}/res`;" in book.results_page(res)


def test_toc_lists_only_present_notebooks(tmp_path: Path) -> None:
    text = book.write_toc(["01_gvs_model", "03_ann_vs_pinn"], tmp_path / "_toc.yml").read_text()
    assert "root: index" in text and "file: results" in text
    assert "notebooks/01_gvs_model" in text and "notebooks/03_ann_vs_pinn" in text
    assert "05_experimental_transfer" not in text


def test_stage_refuses_results_without_notebooks(tmp_path: Path) -> None:
    with pytest.raises(book.BookError, match="no executed notebooks"):
        book.stage(tmp_path / "empty", tmp_path / "src")


def test_mathjax_is_vendored() -> None:
    mj = book.vendored_mathjax()
    assert (mj / "tex-mml-chtml.js").is_file()
    assert (mj / "output" / "chtml" / "fonts" / "woff-v2").is_dir()


# --------------------------------------------------------------------------------------
# The real build, from smoke results
# --------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def smoke_results(tmp_path_factory: pytest.TempPathFactory) -> Path:
    given = os.environ.get("CCR_BOOK_RESULTS")
    if given:
        return Path(given).resolve()
    out = tmp_path_factory.mktemp("book-smoke-results")
    manifest = study.run_study(profile="smoke", out=out)
    assert manifest["status"] == "ok", f"smoke study failed: {manifest['failure']}"
    return out


@pytest.fixture(scope="module")
def html(smoke_results: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("book")
    return book.build(smoke_results, out, quiet=True)  # -W: any Sphinx warning fails here


def test_book_builds_every_page(html: Path, smoke_results: Path) -> None:
    for page in ("index.html", "results.html"):
        assert (html / page).is_file(), page
    for name in CORE_NOTEBOOKS:
        assert (html / "notebooks" / f"{name}.html").is_file(), name
    has_05 = (smoke_results / "notebooks" / "05_experimental_transfer.ipynb").is_file()
    assert (html / "notebooks" / "05_experimental_transfer.html").is_file() == has_05
    results = (html / "results.html").read_text(encoding="utf-8")
    if (smoke_results / "tables" / "table4.csv").is_file():
        assert "before: ours (synthetic)" in results
    else:
        assert "Table IV: not in these results" in results
    assert "smoke" in (html / "index.html").read_text(encoding="utf-8")  # says which profile


def test_book_loads_nothing_from_the_network(html: Path) -> None:
    remote = re.compile(r"<(?:script|link|img)\b[^>]*(?:src|href)=\"(?:https?:)?//", re.I)
    for page in html.rglob("*.html"):
        text = page.read_text(encoding="utf-8")
        hits = remote.findall(text)
        assert not hits, f"{page.relative_to(html)} loads remote assets: {hits[:3]}"
        assert "widget-state+json" not in text, f"{page.relative_to(html)} embeds ipywidget state"
    assert (html / "_static" / "mathjax" / "tex-mml-chtml.js").is_file()
    assert 'src="_static/mathjax/tex-mml-chtml.js' in (html / "results.html").read_text(encoding="utf-8")


def _chromium() -> str:
    for name in ("chromium", "chromium-browser"):
        exe = shutil.which(name)
        if exe:
            return exe
    pytest.skip("chromium is not installed (Debian package 'chromium'; .ci/run tries to install it): "
                "the browser check of the book is skipped")


def _browse(exe: str, page: Path, profile: Path, *args: str) -> subprocess.CompletedProcess:
    cmd = [
        exe, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync",
        f"--user-data-dir={profile}", "--window-size=1280,2400", "--hide-scrollbars",
        "--virtual-time-budget=10000", *args, page.as_uri(),
    ]  # fmt: skip
    # The timeout guards against the hang the tooling notes describe (redirect pages).
    return subprocess.run(cmd, capture_output=True, text=True, timeout=120)


def test_pages_render_in_headless_chromium(html: Path, tmp_path: Path) -> None:
    exe = _chromium()
    for page in ("index.html", "results.html"):
        proc = _browse(exe, html / page, tmp_path / "profile", "--dump-dom")
        dom = proc.stdout
        assert proc.returncode == 0 and "<html" in dom, \
            f"{page}: chromium exit {proc.returncode}: {proc.stderr[-2000:]}"
        assert "<title>" in dom and TITLE in dom, page
        assert "<table" in dom, f"{page}: no table rendered"
        # MathJax (vendored) ran: TeX became mjx-container elements.
        assert "<mjx-container" in dom, f"{page}: math not rendered by MathJax"
        if page == "results.html":
            assert "Results beside the paper" in dom
            imgs = [unquote(urlparse(s).path) for s in re.findall(r'<img[^>]*src="([^"]+)"', dom)]
            figs = [s for s in imgs if "fig3_ann_vs_pinn" in s]
            assert figs, f"results page shows no fig3_ann_vs_pinn image (images: {imgs})"
            for src in figs:
                target = Path(src) if src.startswith("/") else html / src
                assert target.is_file() and target.stat().st_size > 1000, src
    shot = tmp_path / "results.png"
    proc = _browse(exe, html / "results.html", tmp_path / "profile", f"--screenshot={shot}")
    assert shot.is_file(), f"no screenshot: {proc.stderr[-2000:]}"
    from PIL import Image

    with Image.open(shot) as im:
        gray = im.convert("L")
        lo, hi = gray.getextrema()
        assert im.size == (1280, 2400) and hi - lo > 100, "blank screenshot"
