"""The interactive page's assets (``ccrlib.study.interactive``) on their own: the exported network and
kinematics reproduce ``net.predict`` and ``model.markers`` when evaluated from the exported data
alone, in Python (a transcription of the page's arithmetic) and, where Node.js is installed, by the
page's own script (``book/interactive/ccr_view.js``). The page in a browser: tests/study/test_book.py.
"""

from __future__ import annotations

import base64
import json
import math
import shutil
import subprocess

import numpy as np
import pytest
import torch

from ccrlib import make_platform, solve_equilibrium
from ccrlib.learn.networks import NetworkConfig, ShapeNetwork
from ccrlib.model.lie import exp_se3
from ccrlib.study import book
from ccrlib.study.interactive import ASSET_NAME, PAGE_SCRIPT, exact_asset, motion_asset, network_asset, write_assets

F64 = torch.float64


@pytest.fixture(scope="module")
def model():
    return make_platform()


def tiny_net(model, activation="tanh", seed=0) -> ShapeNetwork:
    """An untrained network with a made-up normalisation that gives q of the platform's scale."""
    torch.manual_seed(seed)
    q0 = solve_equilibrium(model, torch.zeros(4, dtype=F64)).q
    return ShapeNetwork(NetworkConfig(hidden=(16, 16), activation=activation), -5 * torch.ones(4), 5 * torch.ones(4),
                        q0, 0.01 + 0.02 * q0.abs())


def inputs(n=6, seed=1):
    gen = torch.Generator().manual_seed(seed)
    return -5 + 10 * torch.rand(n, 4, dtype=F64, generator=gen)


# -- a transcription of the page's arithmetic, from the exported data only -----------------------
def predict_from(N: dict, u) -> list:
    x = [2 * (ui - lo) / (hi - lo) - 1 for ui, lo, hi in zip(u, N["u_min"], N["u_max"])]
    for k, layer in enumerate(N["layers"]):
        y = [sum(w * xj for w, xj in zip(row, x)) + b for row, b in zip(layer["weight"], layer["bias"])]
        last = k == len(N["layers"]) - 1
        x = y if last else [math.tanh(v) if N["activation"] == "tanh" else max(v, 0.0) for v in y]
    return [m + s * v for m, s, v in zip(N["q_mean"], N["q_std"], x)]


def exp_from(x, series_t):
    w, v = np.array(x[:3]), np.array(x[3:])
    t = float(w @ w)
    if t < series_t:
        a = sum((-1) ** i * t ** i / math.factorial(2 * i + 1) for i in range(9))
        b = sum((-1) ** i * t ** i / math.factorial(2 * i + 2) for i in range(9))
        c = sum((-1) ** i * t ** i / math.factorial(2 * i + 3) for i in range(9))
    else:
        th = math.sqrt(t)
        a, b, c = math.sin(th) / th, (1 - math.cos(th)) / t, (th - math.sin(th)) / (th * t)
    W = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
    g = np.eye(4)
    g[:3, :3] = (1 - b * t) * np.eye(3) + a * W + b * np.outer(w, w)
    g[:3, 3] = ((1 - c * t) * np.eye(3) + b * W + c * np.outer(w, w)) @ v
    return g


def markers_from(K: dict, q) -> np.ndarray:
    q = np.asarray(q)
    qloc = (q @ np.array(K["gather"])).reshape(K["R"], K["m"])
    phi, h = np.array(K["phi"]), np.array(K["h"])
    rods = []
    for r in range(K["R"]):
        rel = [np.eye(4)]
        for k in range(K["K"]):
            x1, x2 = (phi[r, k, i] @ qloc[r] + np.array(K["xi_star"]) for i in range(2))
            ad = np.concatenate([np.cross(x1[:3], x2[:3]), np.cross(x1[3:], x2[:3]) + np.cross(x1[:3], x2[3:])])
            omega = 0.5 * h[r, k] * (x1 + x2) + K["magnus_c"] * h[r, k] ** 2 * ad
            rel.append(rel[-1] @ exp_from(omega, K["series_t"]))
        b = K["bases"][r]
        base = np.array(b["pose"]) if b["kind"] == "world" else exp_from(q[b["twist"]], K["series_t"])
        rods.append((base, rel))

    def pose(e):
        base, rel = rods[e["rod"]]
        g = base @ rel[e["station"]]
        return g if e["offset"] is None else g @ np.array(e["offset"])
    return np.array([pose(e)[:3, 3] for e in K["markers"]])


# -- the tests -----------------------------------------------------------------------------------
def test_exported_network_is_the_network(model):
    """The JSON of the weights round-trips every double: evaluated from it, the map equals predict."""
    for activation in ("tanh", "relu"):
        net = tiny_net(model, activation)
        N = json.loads(json.dumps(network_asset(net)))
        u = inputs()
        ref = net.predict(u)
        got = torch.tensor([predict_from(N, ui.tolist()) for ui in u], dtype=F64)
        assert float((got - ref).abs().max()) <= 1e-13 * float(ref.abs().max())
        assert N["activation"] == activation and len(N["layers"]) == 3
        assert torch.equal(torch.tensor(N["layers"][0]["weight"], dtype=F64), net.net[0].weight.detach())


def test_network_export_refuses_what_the_page_cannot_evaluate(model):
    with pytest.raises(ValueError, match="tanh and relu"):
        network_asset(tiny_net(model, "gelu"))
    with pytest.raises(ValueError, match="ShapeNetwork"):
        network_asset(torch.nn.Linear(4, 16))


def test_kinematic_structure_gives_the_models_markers(model):
    """The exported kinematics, applied from the data alone, give model.markers (to rounding)."""
    K = json.loads(json.dumps(model.kinematic_structure()))
    assert K["n"] == 16 and K["marker_names"] == list(model.marker_names) and len(K["connections"]) == 2
    sol = solve_equilibrium(model, inputs(4))
    q = torch.cat([sol.q, sol.q[:1] + 0.3])              # equilibria, and a configuration far from any
    ref = model.markers(q).numpy()
    for i in range(len(q)):
        np.testing.assert_allclose(markers_from(K, q[i].numpy()), ref[i], rtol=0, atol=1e-13)


def test_exact_table_holds_the_equilibria_of_the_grid(model):
    E = exact_asset(model, points=2)
    assert E["values"] == [[-5.0, 5.0]] * 4 and E["n"] == 16
    q = np.frombuffer(base64.b64decode(E["q"]), dtype="<f8").reshape(16, 16)
    u = torch.tensor([-5.0, 5.0, 5.0, -5.0], dtype=F64)        # index 0b0110 (last input fastest)
    ref = solve_equilibrium(model, u).q.numpy()
    np.testing.assert_allclose(q[0b0110], ref, rtol=0, atol=1e-12 * np.abs(ref).max())
    with pytest.raises(ValueError, match="at least 2"):
        exact_asset(model, points=1)


def test_motion_asset_measures_the_grids_displacements(model):
    """The largest displacements of the stations from the u = 0 equilibrium, split along the normal of
    that shape's plane (the arms' x-z plane: y), at the inputs given."""
    u = torch.tensor([[0.0, 5.0, 0.0, -5.0], [5.0, 5.0, 5.0, 5.0]], dtype=F64)
    q = solve_equilibrium(model, u).q
    M = json.loads(json.dumps(motion_asset(model, u, q)))
    assert abs(abs(M["normal"][1]) - 1) < 1e-12 and M["span_m"] == pytest.approx(0.629)
    p0 = model.poses(solve_equilibrium(model, torch.zeros(4, dtype=F64)).q)[..., :3, 3]
    d = model.poses(q)[..., :3, 3] - p0                            # (2, R, S, 3); stations past a tip repeat it
    assert M["largest_m"] == pytest.approx(float(d.norm(dim=-1).max()), rel=1e-12)
    assert M["out_of_plane_m"] == pytest.approx(float(d[..., 1].abs().max()), rel=1e-9)
    assert M["in_plane_m"] == pytest.approx(float(d[..., [0, 2]].norm(dim=-1).max()), rel=1e-9)
    # u2 - u4 bends the arms out of their plane, u1 and u3 in it (and much less)
    assert M["out_of_plane_u"] == [0.0, 5.0, 0.0, -5.0] and M["in_plane_u"] == [5.0, 5.0, 5.0, 5.0]
    assert M["in_plane_m"] < 0.2 * M["out_of_plane_m"]
    assert [r["name"] for r in M["rods"]] == list(model.rod_names)
    assert max(r["largest_m"] for r in M["rods"]) == M["largest_m"]


def test_write_assets_is_atomic_and_checks_the_network(model, tmp_path):
    net = tiny_net(model)
    paths = write_assets(net, model, tmp_path / "a", points=2, source="test")
    assert [p.name for p in paths] == [ASSET_NAME, PAGE_SCRIPT.name]
    text = paths[0].read_text()
    assert text.startswith("// Generated") and "window.CCR_INTERACTIVE = {" in text
    data = json.loads(text[text.index("= ") + 2:].rstrip().rstrip(";"))
    assert set(data) == {"source", "network", "kinematics", "exact", "motion"}
    assert not list((tmp_path / "a").glob("*.partial"))
    other = ShapeNetwork(NetworkConfig(n_inputs=3), -torch.ones(3), torch.ones(3), torch.zeros(16), torch.ones(16))
    with pytest.raises(ValueError, match="n_u = 4"):
        write_assets(other, model, tmp_path / "b")


def test_book_without_a_network_writes_a_null_data_script(tmp_path):
    out = book.write_interactive_assets(tmp_path / "results", tmp_path / "dest")
    assert (tmp_path / "dest" / ASSET_NAME).read_text().strip() == "window.CCR_INTERACTIVE = null;"
    assert out[1].read_text() == PAGE_SCRIPT.read_text()


NODE_RUNNER = """
const fs = require("fs");
global.window = {};
new Function(fs.readFileSync(process.argv[1], "utf8"))();          // defines window.CCR_INTERACTIVE
const page = require(process.argv[2]);
const D = window.CCR_INTERACTIVE;
const out = JSON.parse(process.argv[3]).map((u) => {
  const q = page.predict(u, D);
  const s = page.shape(q, D);
  return { q: q, markers: s.markers, closure: s.gaps.map((g) => g.distance) };
});
process.stdout.write(JSON.stringify(out));
"""


def test_the_pages_own_script_reproduces_python(model, tmp_path):
    """ccr_view.js itself (run by Node.js on the exported data): q and the markers within 1e-12 of
    Python, the closure gaps equal to the distances between the connections' ends."""
    node = shutil.which("node") or shutil.which("nodejs")
    if node is None:
        pytest.skip("Node.js is not installed: the page's script is checked in the browser test only")
    net = tiny_net(model)
    data, script = write_assets(net, model, tmp_path, points=2)
    u = inputs(5)
    proc = subprocess.run([node, "-e", NODE_RUNNER, str(data), str(script), json.dumps(u.tolist())],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    q = net.predict(u)
    markers = model.markers(q)
    for i, o in enumerate(out):
        torch.testing.assert_close(torch.tensor(o["q"], dtype=F64), q[i], rtol=0, atol=1e-12)
        torch.testing.assert_close(torch.tensor(o["markers"], dtype=F64), markers[i], rtol=0, atol=1e-12)
        # e = log(g_b^-1 g_a); the translation of exp(e) = R_b^T (p_a - p_b) has the gap's length.
        gap = exp_se3(model.closure_error(q[i]).reshape(2, 6))[:, :3, 3].norm(dim=-1)
        np.testing.assert_allclose(o["closure"], gap.numpy(), rtol=0, atol=1e-12)
        assert float(gap.min()) > 1e-6          # an untrained network: gaps to measure


# A page without a browser: the page's script runs init() on a minimal stand-in of the DOM, in
# which the sliders (type=range, step 0.05 N) round what is written into them to their step, as
# browsers do; the boxes (type=number) keep it. Prints what the page computed, its message, and
# what the boxes show, after the page loaded at ?u=... and after the box edits given.
NODE_PAGE = """
const fs = require("fs");
const [dataPath, scriptPath, search, editsJson] = process.argv.slice(1);
const elements = {};
function element(id) {
  let value = "";
  const e = { id: id, checked: false, textContent: "", children: [], firstChild: null, listeners: {},
    setAttribute() {}, setPointerCapture() {},
    appendChild(c) { this.children.push(c); this.firstChild = this.children[0]; return c; },
    removeChild(c) { this.children.splice(this.children.indexOf(c), 1); this.firstChild = this.children[0] || null; },
    addEventListener(type, f) { (this.listeners[type] = this.listeners[type] || []).push(f); },
    fire(type) { (this.listeners[type] || []).forEach((f) => f()); } };
  const slider = /^u[0-9]+$/.test(id);
  Object.defineProperty(e, "value", { get: () => value, set: (v) => {
    value = slider ? String(Math.min(5, Math.max(-5, Math.round(Number(v) / 0.05) * 0.05))) : String(v); } });
  return e;
}
global.document = { readyState: "complete", createElementNS: () => element(null),
  getElementById: (id) => (elements[id] = elements[id] || element(id)) };
global.window = { location: { search: search, href: "file:///book/interactive.html" + search },
  history: { replaceState() {} } };
new Function(fs.readFileSync(dataPath, "utf8"))();               // window.CCR_INTERACTIVE
new Function("module", fs.readFileSync(scriptPath, "utf8"))(undefined);       // as in a page: init()
for (const [id, value, type] of JSON.parse(editsJson)) { elements[id].value = value; elements[id].fire(type); }
const names = window.CCR_INTERACTIVE.kinematics.input_names;
process.stdout.write(JSON.stringify({ computed: JSON.parse(elements["prediction"].textContent),
  readout: elements["ccr-readout"].textContent, boxes: names.map((n) => elements[n + "-value"].value) }));
"""


def _node():
    node = shutil.which("node") or shutil.which("nodejs")
    if node is None:
        pytest.skip("Node.js is not installed: the page's script is checked in the browser test only")
    return node


@pytest.fixture(scope="module")
def page_assets(model, tmp_path_factory):
    net = tiny_net(model)
    return net, write_assets(net, model, tmp_path_factory.mktemp("page"), points=2)


def _open_page(node, assets, search, edits=()):
    proc = subprocess.run([node, "-e", NODE_PAGE, str(assets[0]), str(assets[1]), search, json.dumps(list(edits))],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout)


def test_the_page_computes_at_the_values_its_boxes_show(page_assets):
    """?u=1.234,...: the slider sits at 1.25 (its step), the box shows 1.234, and the page computes at
    1.234 (it used to read the slider: 1.25)."""
    node = _node()
    net, assets = page_assets
    for search, u in (("?u=1.234,-2,3,0.5", [1.234, -2.0, 3.0, 0.5]),
                      ("?u=-4.99,1e-3,.5,%2B2.", [-4.99, 1e-3, 0.5, 2.0])):
        out = _open_page(node, assets, search)
        assert out["computed"]["u"] == u and [float(b) for b in out["boxes"]] == u, out
        q = net.predict(torch.tensor(u, dtype=F64))
        torch.testing.assert_close(torch.tensor(out["computed"]["q"], dtype=F64), q, rtol=0,
                                   atol=1e-13 * float(q.abs().max()))
        assert "needs" not in out["readout"]
    # a box edited to 2.345 is computed at 2.345; one edited to what is not a number keeps its value
    out = _open_page(node, assets, "", [["u2-value", "2.345", "change"]])
    assert out["computed"]["u"] == [0, 2.345, 0, 0] and out["boxes"][1] == "2.345"
    out = _open_page(node, assets, "?u=1,1,1,1", [["u3-value", "0x2", "change"]])
    assert out["computed"]["u"] == [1, 1, 1, 1] and out["boxes"][2] == "1"
    assert 'u3: "0x2" is not a decimal number; kept 1' in out["readout"]
    # the sliders still drive the page (their value is what they show)
    out = _open_page(node, assets, "", [["u4", "-1.3", "input"]])
    assert out["computed"]["u"] == [0, 0, 0, -1.3] and out["boxes"][3] == "-1.3"


@pytest.mark.parametrize("query", ["1,,2,3", "0x2,0,0,0", "1,2,3", "1,2,3,4,5", "1,2,3,Infinity", "1,2,3, ",
                                   "1_0,0,0,0", "1,2,3,4;", ""])
def test_a_malformed_query_is_ignored_with_a_visible_message(page_assets, query):
    # Number() read "1,,2,3" as [1, 0, 2, 3] and "0x2" as 2
    out = _open_page(_node(), page_assets[1], "?u=" + query)
    assert out["computed"]["u"] == [0, 0, 0, 0] and out["boxes"] == ["0"] * 4
    assert f'?u= needs 4 comma-separated decimal numbers, got "{query}"' in out["readout"]


def test_an_out_of_range_query_is_clipped_with_a_message(page_assets):
    out = _open_page(_node(), page_assets[1], "?u=9,0,0,-7.5")
    assert out["computed"]["u"] == [5, 0, 0, -5] and out["boxes"] == ["5", "0", "0", "-5"]
    assert "u1 = 9 is outside [-5, 5] N and was clipped" in out["readout"]


def test_a_view_in_the_query_is_taken_or_ignored_with_a_message(page_assets):
    for query in ("?view=side", "?view=90,0", "?u=1,0,0,0&view=-20.5,30"):
        out = _open_page(_node(), page_assets[1], query)
        assert "?view= needs" not in out["readout"], query
    out = _open_page(_node(), page_assets[1], "?u=1,0,0,0&view=sideways")
    assert out["computed"]["u"] == [1, 0, 0, 0]
    assert ('?view= needs one of above, front, side, top, oblique or azimuth,elevation in degrees, got "sideways"'
            in out["readout"])


def test_the_exact_table_refuses_unbounded_inputs_and_oversized_grids(model):
    from types import SimpleNamespace

    from ccrlib import load_platform

    unbounded = SimpleNamespace(n_u=4, n=16, input_names=["u1", "u2", "u3", "u4"],
                                input_ranges=torch.tensor([[-5.0, 5.0]] * 3 + [[-math.inf, math.inf]], dtype=F64))
    with pytest.raises(ValueError, match=r"input u4 .*range \[-inf, inf\].*bounded"):
        exact_asset(unbounded)
    # tdcr_rao2021: 12 inputs, 11^12 nodes (tens of terabytes of table): refused before any solve
    with pytest.raises(ValueError, match=r"11\^12 = 3138428376721 nodes.*at most"):
        exact_asset(load_platform("tdcr_rao2021"))
