"""Tests of the book (``ccrlib.study.book``): staging, offline build, and what a browser shows.
(The results page's content: tests/study/test_results_page.py.)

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

import pytest

from ccrlib.study import book
from ccrlib.study import runner as study

TITLE = "Constraint-aware PINNs for a co-manipulative continuum robot"
CORE_NOTEBOOKS = ("01_gvs_model", "02_dataset", "03_ann_vs_pinn", "04_solver_benchmark", "06_response_amplitude",
                  "07_shape_control", "08_peer_tdcr", "09_real_tdcr")


# --------------------------------------------------------------------------------------
# Staging (fast, no build)
# --------------------------------------------------------------------------------------


def test_index_page_prints_no_absolute_path_of_the_results(tmp_path: Path) -> None:
    """The index page names the results folder by its name (outside the repo), lists every notebook."""
    res = tmp_path / "res"
    res.mkdir()
    page = book.index_page(res, ["01_gvs_model"])
    assert str(tmp_path) not in page
    assert "Rendered from `res` (no manifest.json there)" in page
    assert "[01_gvs_model](notebooks/01_gvs_model.ipynb)" in page
    assert "02_dataset (not in these results)" in page
    assert "<!-- ccrlib.study.book: build info -->" not in page


def test_toc_lists_only_present_notebooks(tmp_path: Path) -> None:
    text = book.write_toc(["01_gvs_model", "03_ann_vs_pinn"], tmp_path / "_toc.yml").read_text()
    assert "root: index" in text and "file: results" in text
    assert "notebooks/01_gvs_model" in text and "notebooks/03_ann_vs_pinn" in text
    assert "05_experimental_transfer" not in text


def test_repository_url_from_the_environment_or_the_origin_remote(monkeypatch: pytest.MonkeyPatch) -> None:
    for given, expected in (("https://github.com/someone/ccr-study.git", "https://github.com/someone/ccr-study"),
                            ("git@github.com:someone/ccr-study.git", "https://github.com/someone/ccr-study"),
                            ("ssh://git@gitlab.example.org/group/ccr", "https://gitlab.example.org/group/ccr"),
                            ("/home/someone/ccr", None), ("file:///srv/ccr.git", None)):
        monkeypatch.setenv("CCR_REPOSITORY_URL", given)
        assert book.repository_url() == expected, given


def test_staged_config_links_the_repository(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    res = tmp_path / "res"
    (res / "notebooks").mkdir(parents=True)
    shutil.copy2(Path(__file__).parents[2] / "notebooks" / "01_gvs_model.ipynb", res / "notebooks")
    monkeypatch.setenv("CCR_REPOSITORY_URL", "https://github.com/someone/ccr-study")
    config = (book.stage(res, tmp_path / "src") / "_config.yml").read_text(encoding="utf-8")
    import yaml

    parsed = yaml.safe_load(config)
    assert parsed["repository"]["url"] == "https://github.com/someone/ccr-study"
    assert parsed["html"]["use_repository_button"] is True
    assert parsed["title"] == TITLE
    monkeypatch.setenv("CCR_REPOSITORY_URL", "not a url")
    assert "repository" not in yaml.safe_load((book.stage(res, tmp_path / "src") / "_config.yml").read_text())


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


def _browse(exe: str, page: Path, profile: Path, *args: str, query: str = "",
            size: str = "1280,2400") -> subprocess.CompletedProcess:
    cmd = [
        exe, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync",
        f"--user-data-dir={profile}", f"--window-size={size}", "--hide-scrollbars",
        "--virtual-time-budget=10000", *args, page.as_uri() + query,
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


def _prediction(dom: str) -> dict:
    import html as html_lib
    import json

    m = re.search(r'<pre id="prediction"[^>]*>([^<]*)</pre>', dom)
    assert m and m.group(1).strip(), "the page wrote nothing into <pre id=\"prediction\">"
    return json.loads(html_lib.unescape(m.group(1)))


def test_interactive_page_computes_what_python_does(html: Path, smoke_results: Path, tmp_path: Path) -> None:
    """The page, opened at several ?u=, evaluates the exported PINN and the GVS kinematics in the
    browser: its markers equal net.predict(u) then model.markers in Python within 1e-9 m; on a grid
    node it shows the exact equilibrium; its sliders are labelled inputs; it draws something, also
    in a narrow window."""
    import torch

    from ccrlib import load_model, make_platform, solve_equilibrium

    exe = _chromium()
    page = html / "interactive.html"
    assert page.is_file() and (html / "_static" / "interactive" / "ccr_data.js").is_file()
    net = load_model(smoke_results / "models" / "pinn_full.pt")
    model = make_platform()
    for u, on_grid in (([0.0, 0.0, 0.0, 0.0], True), ([1.0, -2.0, 3.0, 0.5], False),
                       ([5.0, -5.0, 2.0, -4.0], True), ([-3.3, 4.1, 0.7, -1.95], False),
                       ([1.234, -2.0, 3.0, 0.5], False)):      # 1.234: off the sliders' 0.05 N step
        proc = _browse(exe, page, tmp_path / "profile", "--dump-dom", query="?u=" + ",".join(map(str, u)))
        assert proc.returncode == 0, proc.stderr[-2000:]
        dom = proc.stdout
        for name in ("u1", "u2", "u3", "u4"):
            assert f'<label for="{name}">' in dom and f'id="{name}"' in dom, name
        got = _prediction(dom)
        assert got["u"] == u
        ut = torch.tensor(u, dtype=torch.float64)
        q = net.predict(ut)
        markers = model.markers(q)
        assert len(got["markers"]) == 8 and len(got["closure_um"]) == 2
        err = (torch.tensor(got["markers"], dtype=torch.float64) - markers).abs().max()
        assert float(err) < 1e-9, f"u = {u}: the page's markers are {float(err):.3g} m off Python's"
        assert float((torch.tensor(got["q"], dtype=torch.float64) - q).abs().max()) < 1e-9 * float(q.abs().max())
        assert all(c >= 0 and c < 1e4 for c in got["closure_um"])
        if on_grid:
            exact = model.markers(solve_equilibrium(model, ut).q)
            assert got["exact"] is not None, f"u = {u} is a grid node: the exact equilibrium should show"
            assert float((torch.tensor(got["exact"]["markers"], dtype=torch.float64) - exact).abs().max()) < 1e-9
            rms = float(((markers - exact) ** 2).sum(-1).mean().sqrt()) * 1e3
            assert abs(got["exact"]["rms_mm"] - rms) < 1e-6
        else:
            assert got["exact"] is None
    for query in ("?u=1,abc", "?u=1,,2,3", "?u=0x2,0,0,0"):
        proc = _browse(exe, page, tmp_path / "profile", "--dump-dom", query=query)
        assert "?u= needs 4 comma-separated decimal numbers" in proc.stdout, query
        assert _prediction(proc.stdout)["u"] == [0, 0, 0, 0], query
    from PIL import Image

    for size in ("1280,1400", "420,1400"):      # a desktop and a narrow (phone) window
        shot = tmp_path / f"interactive-{size.replace(',', 'x')}.png"
        proc = _browse(exe, page, tmp_path / "profile", f"--screenshot={shot}", query="?u=2,1,-3,0", size=size)
        assert shot.is_file(), f"no screenshot: {proc.stderr[-2000:]}"
        with Image.open(shot) as im:
            colours = im.convert("RGB").getcolors(maxcolors=1 << 16)
            # the arms' colours: CR1 blue (31, 119, 180) and CR2 orange (255, 127, 14), drawn in the view
            present = {c for _, c in colours or []}
            assert (31, 119, 180) in present and (255, 127, 14) in present, f"{size}: the robot is not drawn"


# A page opened inside an iframe of a fixed size, so that its viewport is that size both for
# --dump-dom and for --screenshot (headless Chromium's window is at least 500 px wide when it dumps
# the DOM, and its viewport then also loses the height of the browser's frame). With
# --allow-file-access-from-files the outer page reads the inner one's layout: the bounding boxes
# (x, y, width, height in CSS px, from the viewport's top left) of the view and the two fieldsets,
# first as loaded, then scrolled so that the inputs, then the "Show" fieldset, end at the viewport's
# bottom; written as JSON into the outer body's data-layout.
FRAME = """<!DOCTYPE html><html><body style="margin:0">
<iframe id="page" src="{src}" width="{width}" height="{height}" style="border:0; display:block"></iframe>
<script>
document.getElementById("page").addEventListener("load", () => {{
  const win = document.getElementById("page").contentWindow, doc = win.document;
  const box = (id) => {{
    const r = doc.getElementById(id).getBoundingClientRect();
    return [r.left, r.top, r.width, r.height];
  }};
  const boxes = () => ({{ view: box("ccr-view"), inputs: box("ccr-inputs"), show: box("ccr-show") }});
  const scrollToEnd = (id) => win.scrollTo({{ top: win.scrollY + doc.getElementById(id).getBoundingClientRect().bottom
    - win.innerHeight, behavior: "instant" }});
  const layout = {{ window: [win.innerWidth, win.innerHeight], loaded: boxes() }};
  if ({measure}) {{
    scrollToEnd("ccr-inputs");
    layout.inputs = boxes();
    scrollToEnd("ccr-show");
    layout.show = boxes();
    win.scrollTo({{ top: 0, behavior: "instant" }});
  }}
  document.body.setAttribute("data-layout", JSON.stringify(layout));
}});
</script></body></html>"""


def _framed(exe: str, page: Path, tmp_path: Path, query: str, size: str, *args: str,
            measure: bool = False) -> subprocess.CompletedProcess:
    width, height = size.split(",")
    frame = tmp_path / "frame.html"
    frame.write_text(FRAME.format(src=page.as_uri() + query, width=width, height=height,
                                  measure="true" if measure else "false"), encoding="utf-8")
    return _browse(exe, frame, tmp_path / "profile", "--allow-file-access-from-files", *args, size=size)


def _layout(dom: str) -> dict:
    import html as html_lib
    import json

    m = re.search(r'<body[^>]*data-layout="([^"]*)"', dom)
    assert m, "the framed page wrote no layout (was it loaded?)"
    return json.loads(html_lib.unescape(m.group(1)))


def _view_pixels(exe: str, page: Path, tmp_path: Path, query: str, box: list):
    """The view's pixels, an int16 array (height, width, 3), in a 1280 x 1400 window, inside its 1 px
    border; box: its [x, y, width, height] there."""
    import numpy as np
    from PIL import Image

    shot = tmp_path / "view.png"
    shot.unlink(missing_ok=True)
    proc = _framed(exe, page, tmp_path, query, "1280,1400", f"--screenshot={shot}")
    assert shot.is_file(), f"no screenshot: {proc.stderr[-2000:]}"
    x, y, w, h = box
    with Image.open(shot) as im:
        return np.asarray(im.convert("RGB").crop((round(x) + 1, round(y) + 1, round(x + w) - 1, round(y + h) - 1)),
                          dtype=np.int16)


def test_interactive_view_shows_the_motion(html: Path, tmp_path: Path) -> None:
    """The tendons move the platform by millimetres at most; the view draws that motion exaggerated
    enough to see: at the default view and exaggeration, the view at u = (3, -2, 4, -1) and at +-5 N
    on all four inputs differs from the view at u = 0 in at least 10 % of its pixels (it was 2.4 %
    at the one x10 of old). The default factors draw the largest motion over the grid at 8-20 % of
    the platform's span, and the page says that they are drawn only."""
    import json

    import numpy as np

    exe = _chromium()
    page = html / "interactive.html"
    proc = _framed(exe, page, tmp_path, "", "1280,1400", "--dump-dom")
    box = _layout(proc.stdout)["loaded"]["view"]
    assert box[2] > 600 and box[3] > 330, f"the view is {box[2]:.0f} x {box[3]:.0f} px in a 1280 px window"
    rest = _view_pixels(exe, page, tmp_path, "?u=0,0,0,0", box)
    for u in ("3,-2,4,-1", "5,5,5,5", "-5,-5,-5,-5"):
        moved = _view_pixels(exe, page, tmp_path, f"?u={u}", box)
        differ = float((np.abs(moved - rest).max(-1) > 24).mean())
        assert differ >= 0.10, f"u = ({u}): only {100 * differ:.1f} % of the view's pixels differ from u = 0"
    # the default factors, from the exported motion of the exact equilibria
    data = (html / "_static" / "interactive" / "ccr_data.js").read_text(encoding="utf-8")
    motion = json.loads(data[data.index("= ") + 2:].rstrip().rstrip(";"))["motion"]
    dom = _browse(exe, page, tmp_path / "profile", "--dump-dom", query="?u=3,-2,4,-1").stdout
    m = re.search(r"motion from u = 0 drawn ×(\d+) in the arms' plane, ×(\d+) out of it", dom)
    assert m, "the view does not say that (and how) the motion is exaggerated"
    for factor, largest in zip(map(int, m.groups()), (motion["in_plane_m"], motion["out_of_plane_m"])):
        assert 0.08 < factor * largest / motion["span_m"] <= 0.2, (factor, largest, motion["span_m"])
    assert "the numbers here and below are never exaggerated" in dom


def test_interactive_view_stays_beside_the_sliders(html: Path, tmp_path: Path) -> None:
    """In a narrow (phone) window the view sits above the sliders and stays in sight while they are
    used: scrolled so that the inputs, then the other controls, end at the window's bottom, the view
    is still wholly in the window, above them."""
    exe = _chromium()
    page = html / "interactive.html"
    for size in ("420,800", "1280,800"):
        layout = _layout(_framed(exe, page, tmp_path, "?u=3,-2,4,-1", size, "--dump-dom", measure=True).stdout)
        width, height = layout["window"]
        assert [width, height] == [int(v) for v in size.split(",")], layout
        for scrolled in ("inputs", "show"):
            x, y, w, h = layout[scrolled]["view"]
            top = layout[scrolled][scrolled][1]
            assert 0 <= y and y + h <= top <= height, (f"{size}, scrolled to the {scrolled}: view {y:.0f}-{y + h:.0f} "
                                                       f"px, they from {top:.0f} px, window {height} px")
            assert 0 <= x and x + w <= width


def test_an_unwritable_or_empty_out_is_one_clear_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # /proc/x used to end in a FileNotFoundError traceback from pathlib; "" meant the working directory
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    for out in (str(blocker / "x"), "/proc/x"):
        for extra in ([], ["--no-build"]):
            rc = book.main(["--out", out, *extra])
            err = capsys.readouterr().err
            assert rc == 1
            assert err.startswith(f"book: cannot write the book's output folder {Path(out).resolve()}: "), err
            assert "Traceback" not in err
            assert len(err.strip().splitlines()) == 1
    with pytest.raises(book.BookError, match="empty"):
        book.build(out="")
    assert book.main(["--out", " ", "--no-build"]) == 1 and "--out is empty" in capsys.readouterr().err
