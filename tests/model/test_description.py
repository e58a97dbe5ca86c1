"""Platform descriptions (``ccrlib.model.description``, ``load_platform``) and the chain model built from
any of them: the paper's platform from its shipped TOML, the numbers of the earlier hard-wired model, open
chains against closed forms (a tendon-bent arc, a tip moment, a small-load cantilever), a rod carried
by another rod's station, point wrenches as inputs, and descriptions that are refused with an error
naming the entry.

References: Euler-Bernoulli closed forms (kappa = T r / EI under a tendon tension T at offset r along
the whole rod; kappa = M / EI under a tip moment; tip deflection F L^3 / 3EI and w L^4 / 8EI under a
small tip force and a small distributed weight), finite differences of frames, and values saved from
the hard-wired model that descriptions replaced (``data/hard_wired_model_5699fbb.npz``, written by that revision's
``make_platform`` and ``solve_equilibrium`` at fixed random q, u, lambda).
"""

from __future__ import annotations

import copy
import math
import re
import tomllib
from pathlib import Path

import numpy as np
import pytest
import torch

from ccrlib import DescriptionError, StaticModel, load_platform, make_platform, solve_equilibrium
from ccrlib.model import lie
from ccrlib.model.chain import ChainModel
from ccrlib.model.description import PLATFORMS, parse_description
from helpers import F64, path_tol

DATA = Path(__file__).with_name("data")
ROOT = Path(__file__).resolve().parents[2]
L, D, E, NU = 0.4, 1.8e-3, 207e9, 0.3
EI = E * math.pi * D ** 4 / 64


def one_arm(**changes) -> dict:
    """A single clamped arm along world x, bending about local z (in-plane), one tendon at +y, a tip
    force and a tip moment as inputs, gravity off: the open-chain test platform."""
    raw = {
        "name": "one_arm",
        "loads": {"gravity": 0.0},
        "inputs": [{"name": "T", "unit": "N", "range": [0.0, 5.0]},
                   {"name": "fy", "unit": "N", "range": [-1.0, 1.0]},
                   {"name": "mz", "unit": "N m", "range": [-0.1, 0.1]}],
        "rods": [{"name": "arm", "length": L, "diameter": D, "youngs_modulus": E, "poisson_ratio": NU,
                  "density": 7800.0, "strains": {"bend_y": 2, "bend_z": 2}}],
        "stations": [{"name": "tip", "rod": "arm", "X": L}, {"name": "mid", "rod": "arm", "X": L / 2}],
        "tendons": [{"name": "t1", "rod": "arm", "offset": [1.8e-3, 0.0], "input": "T"}],
        "point_loads": [{"name": "tip_load", "station": "tip", "force": [0, "fy", 0], "moment": [0, 0, "mz"]}],
        "markers": ["mid", "tip"],
    }
    for k, v in changes.items():
        raw[k] = v
    return raw


def frame_jacobian_fd(model, q: torch.Tensor, name: str, eps: float = 1e-6) -> torch.Tensor:
    """Body Jacobian (6, n) of a named frame by central differences:
    vee(log(g(q - eps e_j)^-1 g(q + eps e_j))) / (2 eps) per column."""
    cols = []
    for j in range(model.n):
        d = torch.zeros(model.n, dtype=F64)
        d[j] = eps
        cols.append(lie.log_se3(lie.inv_se3(model.frame(q - d, name)) @ model.frame(q + d, name)) / (2 * eps))
    return torch.stack(cols, -1)


@pytest.fixture(scope="module")
def arm():
    return ChainModel(parse_description(one_arm()))


# -- the paper's platform from its description ---------------------------------------------------
def test_shipped_description_is_make_platform():
    shipped = load_platform("paper_ccr")
    built = make_platform()
    assert shipped.description == built.description and shipped.params == built.params
    assert (shipped.n, shipped.n_c, shipped.n_u) == (16, 12, 4)
    assert shipped.input_names == ("u1", "u2", "u3", "u4")
    assert shipped.marker_names == tuple(f"CR{a}_M{i}" for a in (1, 2) for i in range(1, 5))
    g = torch.Generator().manual_seed(3)
    q = 0.3 * torch.randn(4, 16, generator=g, dtype=F64)
    u = 5 * (2 * torch.rand(4, 4, generator=g, dtype=F64) - 1)
    # the same description builds the same model: identical numbers
    torch.testing.assert_close(shipped.residual(q, u), built.residual(q, u), rtol=0, atol=0)
    torch.testing.assert_close(shipped.markers(q), built.markers(q), rtol=0, atol=0)
    # a path works as well as the name
    assert load_platform(PLATFORMS / "paper_ccr.toml").description == built.description


@pytest.mark.parametrize("overrides", [dict(arm_order=2, object_order=1), dict(n_gauss=7, zanna_order=2),
                                       dict(tendon_offset=3.6e-3, gravity=0.0)])
def test_shipped_parameters_are_make_platform_keywords(overrides):
    assert load_platform("paper_ccr", **overrides).description == make_platform(**overrides).description
    with pytest.raises(TypeError, match="unknown parameter"):
        load_platform("paper_ccr", arm_lenght=0.3)


@pytest.mark.parametrize("variant", ["default", "rich"])
def test_the_numbers_of_the_hard_wired_model(variant):
    """make_platform() gives the residuals, KKT residuals, markers and equilibria of the flat,
    hard-wired model it replaced (git 5699fbb), within 1e-12 of their magnitude."""
    ref = np.load(DATA / "hard_wired_model_5699fbb.npz")
    model = make_platform() if variant == "default" else make_platform(arm_order=2, object_order=1, torsion=True)
    q, u, lam = (torch.from_numpy(ref[f"{variant}/{k}"]) for k in ("q", "u", "lam"))
    for name, now in (("residual", model.residual(q, u)), ("kkt", model.kkt_residual(q, lam, u)),
                      ("markers", model.markers(q)), ("solution", solve_equilibrium(model, u).q)):
        old = torch.from_numpy(ref[f"{variant}/{name}"])
        torch.testing.assert_close(now, old, rtol=0, atol=path_tol(old, rel=1e-12), msg=name)


def test_the_model_meets_its_contract():
    for model in (make_platform(), ChainModel(parse_description(one_arm()))):
        assert isinstance(model, StaticModel)


# -- open chains against closed forms ------------------------------------------------------------
def test_an_open_chain_has_no_constraints(arm):
    assert (arm.n, arm.n_c, arm.n_u) == (6, 0, 3)
    q, u = torch.zeros(arm.n, dtype=F64), torch.zeros(arm.n_u, dtype=F64)
    assert arm.residual(q, u).shape == (6,) and arm.closure_error(q).shape == (0,)
    assert arm.constraint_jacobian(q).shape == (0, 6)
    torch.testing.assert_close(arm.projector(q), torch.eye(6, dtype=F64), rtol=0, atol=0)
    torch.testing.assert_close(arm.frame(q, "tip")[:3, 3], torch.tensor([L, 0.0, 0.0], dtype=F64), rtol=0,
                               atol=1e-15)


@pytest.mark.parametrize("which", ["tendon", "moment"])
def test_open_chain_bends_into_the_closed_form_arc(arm, which):
    """Under a tendon tension T at offset r (or a tip moment M about z) the arm bends into an arc of
    curvature T r / EI (M / EI): tip at (sin(kL)/k, (1 - cos(kL))/k, 0), towards the tendon."""
    u = torch.tensor([4.0, 0.0, 0.0] if which == "tendon" else [0.0, 0.0, 0.05], dtype=F64)
    k = (4.0 * 1.8e-3 if which == "tendon" else 0.05) / EI
    # tol 1e-13 on the residual [N m]: with the bending stiffness EI/L ~ 0.27 N m the coordinates
    # are within ~4e-13, the tip within ~2e-13 m.
    sol = solve_equilibrium(arm, u, tol=1e-13)
    assert bool(sol.converged) and sol.lam.shape == (0,)
    tip = arm.frame(sol.q, "tip")[:3, 3]
    ref = torch.tensor([math.sin(k * L) / k, (1 - math.cos(k * L)) / k, 0.0], dtype=F64)
    torch.testing.assert_close(tip, ref, rtol=0, atol=1e-12)
    torch.testing.assert_close(arm.markers(sol.q)[1], tip, rtol=0, atol=path_tol(tip))


def test_small_tip_force_gives_the_cantilever_deflection(arm):
    """F L^3 / 3EI: exact in linear theory for a basis with linear curvature; the large-deflection
    correction is of relative order (delta / L)^2 ~ 1e-6 here."""
    F = 1e-3
    sol = solve_equilibrium(arm, torch.tensor([0.0, F, 0.0], dtype=F64))
    delta = float(arm.frame(sol.q, "tip")[1, 3])
    assert delta == pytest.approx(F * L ** 3 / (3 * EI), rel=1e-5)


def test_point_wrench_generalised_force_is_J_transpose_w(arm):
    """tau = J^T [R^T m; R^T f] for a world wrench at the tip; B_q's columns are the unit wrenches."""
    q = torch.tensor([0.3, -0.2, 0.1, 0.4, -0.1, 0.2], dtype=F64)
    J = arm.station_jacobian(q, "tip")
    R = arm.frame(q, "tip")[:3, :3]
    u = torch.tensor([0.0, 0.7, -0.02], dtype=F64)
    w = torch.cat([R.T @ torch.tensor([0.0, 0.0, -0.02], dtype=F64), R.T @ torch.tensor([0.0, 0.7, 0.0], dtype=F64)])
    ref = J.T @ w
    torch.testing.assert_close(arm.actuation_force(q, u), ref, rtol=0, atol=path_tol(ref))
    torch.testing.assert_close(arm.actuation_matrix(q, u) @ u, ref, rtol=0, atol=path_tol(ref))


def test_station_jacobian_against_finite_differences(arm):
    q = torch.tensor([0.3, -0.2, 0.1, 0.4, -0.1, 0.2], dtype=F64)
    torch.testing.assert_close(arm.station_jacobian(q, "mid"), frame_jacobian_fd(arm, q, "mid"),
                               rtol=0, atol=1e-8)


# -- a rod carried by another rod's station ------------------------------------------------------
def two_segments(density: float = 0.0, gravity: float = 0.0) -> dict:
    """The arm of :func:`one_arm` cut in two halves: the second based at the first one's tip."""
    seg = {"length": L / 2, "diameter": D, "youngs_modulus": E, "poisson_ratio": NU, "density": density,
           "strains": {"bend_y": 2, "bend_z": 2}}
    return {"name": "two_segments", "loads": {"gravity": gravity},
            "inputs": [{"name": "fy", "unit": "N"}],
            "rods": [{"name": "s1", **seg}, {"name": "s2", **seg, "base": "s1_tip"}],
            "stations": [{"name": "s1_tip", "rod": "s1", "X": L / 2}, {"name": "tip", "rod": "s2", "X": L / 2}],
            "point_loads": [{"name": "f", "station": "tip", "force": [0, "fy", 0]}],
            "markers": ["s1_tip", "tip"]}


def test_serial_segments_under_a_tip_force_are_one_cantilever():
    model = ChainModel(parse_description(two_segments()))
    assert (model.n, model.n_c) == (12, 0)
    F = 1e-3
    sol = solve_equilibrium(model, torch.tensor([F], dtype=F64))
    assert bool(sol.converged)
    assert float(model.frame(sol.q, "tip")[1, 3]) == pytest.approx(F * L ** 3 / (3 * EI), rel=1e-5)


def test_serial_segments_under_their_weight_are_one_cantilever():
    """Gravity along -z on both halves: the second half's weight loads the first through its base
    (w L^4 / 8EI at the tip, w the weight per length; quadratic curvature, exact for order 2)."""
    rho = 100.0
    raw = two_segments(density=rho, gravity=9.81)
    for rod in raw["rods"]:
        rod["strains"] = {"bend_y": 2, "bend_z": 2}
    model = ChainModel(parse_description(raw))
    sol = solve_equilibrium(model, torch.tensor([0.0], dtype=F64))
    w = rho * math.pi * D ** 2 / 4 * 9.81
    # delta / L ~ 2e-4: the large-deflection correction is of relative order 1e-7
    assert float(model.frame(sol.q, "tip")[2, 3]) == pytest.approx(-w * L ** 4 / (8 * EI), rel=1e-6)


def test_serial_station_jacobian_against_finite_differences():
    model = ChainModel(parse_description(two_segments()))
    q = 0.3 * torch.randn(model.n, generator=torch.Generator().manual_seed(5), dtype=F64)
    torch.testing.assert_close(model.station_jacobian(q, "tip"), frame_jacobian_fd(model, q, "tip"),
                               rtol=0, atol=1e-8)


def test_tendon_ending_inside_a_rod_bends_only_its_span():
    """A tendon along [0, L/2] only: its length is L/2 when straight, its generalised force is -dl/dq,
    and under tension T it turns the tip by exactly (T r / EI) L/2. (Its moment T r acts on the span
    only; with a uniform EI and a Legendre basis the Galerkin solution keeps the curvature's mean, the
    P_0 coefficient, exactly, so the tip angle is exact although the step in curvature is not.)"""
    raw = one_arm()
    raw["rods"][0]["strains"] = {"bend_y": 4, "bend_z": 4}
    raw["tendons"][0]["span"] = [0.0, L / 2]
    model = ChainModel(parse_description(raw))
    zero = torch.zeros(model.n, dtype=F64)
    assert float(model.tendon_lengths(zero)[0]) == pytest.approx(L / 2, rel=1e-14)
    q = 0.2 * torch.randn(model.n, generator=torch.Generator().manual_seed(2), dtype=F64)
    _, b = model.tendon_geometry(q)
    J = torch.autograd.functional.jacobian(model.tendon_lengths, q)
    torch.testing.assert_close(b, -J, rtol=0, atol=path_tol(J))
    sol = solve_equilibrium(model, torch.tensor([4.0, 0.0, 0.0], dtype=F64), tol=1e-13)
    R = model.frame(sol.q, "tip")[:3, :3]
    k = 4.0 * 1.8e-3 / EI
    assert math.atan2(float(R[1, 0]), float(R[0, 0])) == pytest.approx(k * L / 2, rel=1e-11)


# -- refused descriptions ------------------------------------------------------------------------
def _broken(path: str, value):
    raw = copy.deepcopy(one_arm())
    keys = path.split(".")
    node = raw
    for key in keys[:-1]:
        node = node[int(key)] if key.isdigit() else node[key]
    last = keys[-1]
    if value is KeyError:
        del node[last]
    else:
        node[int(last) if last.isdigit() else last] = value
    return raw


BAD = [
    ("point_loads.0.station", "nose", r"point_loads 'tip_load'.station = 'nose' is not a known station"),
    ("tendons.0.span", [0.0, 0.5], r"tendons 't1': span \[0.0, 0.5\] m must lie within rod 'arm'"),
    ("tendons.0.rod", "leg", r"tendons 't1'.rod = 'leg' is not a known rod"),
    ("stations.0.X", 0.41, r"stations 'tip': X = 0.41 m lies outside rod 'arm'"),
    ("inputs.0.unit", "mm", r"inputs 'T': unit 'mm' is inconsistent with its use by tendons 't1'"),
    ("inputs.2.unit", "N", r"inputs 'mz': unit 'N' is inconsistent with its use by point_loads 'tip_load'.moment"),
    ("rods.0.diameter", 1.8, r"rods 'arm': diameter 1.8 m is not smaller than its length"),
    ("rods.0.youngs_modulus", -1.0, r"rods 'arm': youngs_modulus must be a positive"),
    ("rods.0.strains", {"bend_q": 1}, r"rods 'arm'.strains: unknown entry 'bend_q'"),
    ("rods.0.base", "elsewhere", r"rods 'arm': base = 'elsewhere' is not 'world', 'free' or a station"),
    ("rods.0.base_rotation", [[1, 0, 0], [0, 1, 0], [0, 0, -1]], r"rods 'arm'.base_rotation is a reflection"),
    ("rods.0.length", "$len", r"'\$len' names no entry of \[parameters\]"),
    ("markers", ["tip", "toe"], r"markers\[1\] = 'toe' is not a known station"),
    ("tendons.0.sign", 2, r"tendons 't1': sign must be 1 or -1"),
    ("tendons.0.offset", [0.0, 0.0], r"tendons 't1': a tendon on the backbone"),
    ("colour", "red", r"unknown top-level entry 'colour'"),
]


@pytest.mark.parametrize("path, value, message", BAD, ids=[b[0] for b in BAD])
def test_invalid_descriptions_are_refused_naming_the_entry(path, value, message):
    with pytest.raises(DescriptionError, match=message):
        parse_description(_broken(path, value))


def test_an_input_that_drives_nothing_is_refused():
    raw = one_arm()
    raw["inputs"].append({"name": "spare", "unit": "N"})
    with pytest.raises(DescriptionError, match="inputs 'spare': drives nothing"):
        parse_description(raw)


def test_connections_to_unknown_stations_and_duplicate_names_are_refused():
    raw = one_arm()
    raw["connections"] = [{"name": "C1", "a": "tip", "b": "nowhere"}]
    with pytest.raises(DescriptionError, match=r"connections 'C1': b = 'nowhere' is not a known station"):
        parse_description(raw)
    raw = one_arm()
    raw["stations"].append({"name": "tip", "rod": "arm", "X": 0.1})
    with pytest.raises(DescriptionError, match="stations: the name 'tip' is used twice"):
        parse_description(raw)


def test_a_base_on_a_later_rod_is_refused():
    raw = two_segments()
    raw["rods"] = raw["rods"][::-1]
    with pytest.raises(DescriptionError, match="rods 's2': its base is on rod 's1', which must come before it"):
        parse_description(raw)


def test_unreadable_and_missing_files(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("name = [unclosed\n")
    with pytest.raises(DescriptionError, match="bad.toml: not valid TOML"):
        load_platform(bad)
    with pytest.raises(FileNotFoundError, match="no shipped platform 'nope'; shipped: .*paper_ccr"):
        load_platform("nope")



def test_a_bom_is_accepted_and_bytes_that_are_not_utf8_are_named(tmp_path):
    # tomllib read the BOM as a statement ("Invalid statement (at line 1, column 1)"); bytes that are
    # not UTF-8 ended in a raw UnicodeDecodeError naming no file
    text = (PLATFORMS / "tdcr_mocap.toml").read_text(encoding="utf-8")
    bom = tmp_path / "bom.toml"
    bom.write_bytes(b"\xef\xbb\xbf" + text.encode("utf-8"))
    assert load_platform(bom).description == load_platform("tdcr_mocap").description
    latin = tmp_path / "latin.toml"
    latin.write_bytes(text.encode("utf-8").replace(b"# ", b"# \xb5 ", 1))
    with pytest.raises(DescriptionError, match=r"latin\.toml: not UTF-8 text \(line 1, byte 0xb5\)"):
        load_platform(latin)


@pytest.mark.parametrize("bad", [None, 3, ["paper_ccr"], b"paper_ccr"])
def test_load_platform_of_what_is_not_a_name_or_path_is_a_type_error(bad):
    with pytest.raises(TypeError, match=r"name_or_path must be a shipped platform's name .* or a path"):
        load_platform(bad)


def _stroke_tendon(**entries) -> dict:
    raw = one_arm(inputs=[{"name": "d1", "unit": "m"}], point_loads=[])
    raw["tendons"] = [{"name": "t1", "rod": "arm", "offset": [2e-3, 0.0], "input": "d1", "drive": "displacement",
                       **entries}]
    return raw


@pytest.mark.parametrize("entries, message", [
    # a negative release_slack pulled every released tendon taut (1413.7 N at zero stroke on tdcr_mocap)
    ({"release_slack": -0.01}, r"release_slack must be >= 0 \(or inf\), got -0\.01"),
    ({"release_slack": -math.inf}, "release_slack must be a finite number"),
    ({"release_slack": math.nan}, "release_slack must be a finite number"),
    ({"slack": -0.4}, r"slack = -0\.4 m leaves no free length at zero stroke \(the tendon runs 0\.4 m\)"),
    ({"slack": math.inf}, "slack must be a finite number"),
    ({"stiffness": -1.0}, "stiffness must be positive"),
    ({"stiffness": math.nan}, "stiffness must be a finite number"),
    ({"tension_range": [0.0, math.inf]}, "tension_range must be a finite number"),
])
def test_the_numbers_of_a_stroke_driven_tendon_are_checked(entries, message):
    with pytest.raises(DescriptionError, match=message):
        parse_description(_stroke_tendon(**entries))
    # within their ranges they are accepted
    ok = parse_description(_stroke_tendon(release_slack=0.0, slack=-0.39, stiffness=1e4))
    assert ok.tendons[0].release_slack == 0.0 and ok.tendons[0].slack == -0.39


# -- the README's example ------------------------------------------------------------------------
def test_the_readme_example_description_loads_and_solves(tmp_path):
    """The section "Describing your own platform" shows a complete TOML file and the code that uses
    it; both run as printed."""
    text = (ROOT / "README.md").read_text()
    section = text[text.index("## Describing your own platform"):]
    toml_src = re.search(r"```toml\n(.*?)```", section, re.S).group(1)
    code = re.search(r"```python\n(.*?)```", section, re.S).group(1)
    tomllib.loads(toml_src)                                   # valid TOML as printed
    (tmp_path / "my_robot.toml").write_text(toml_src)
    namespace: dict = {}
    import os
    cwd = os.getcwd()
    os.chdir(tmp_path)
    try:
        exec(compile(code, "README.md", "exec"), namespace)   # noqa: S102 - the README's own example
    finally:
        os.chdir(cwd)
    assert namespace["sol"].converged.all()


# -- the generic starting strategy -----------------------------------------------------------------
def test_a_closed_chain_without_a_named_guess_reaches_an_equilibrium():
    """The paper's platform with its arch guess removed: the solver closes the loops by continuation
    from straight rods (the free joint placed on CR1's tip) and reaches a closed equilibrium, E = 0;
    the closed chain has several, and this one is not the arch (hence the description's guess)."""
    import dataclasses

    from ccrlib.solve.kkt import reference_equilibrium

    paper = make_platform()
    generic = ChainModel(dataclasses.replace(paper.description, initial_guess=None, name="paper_without_arch"))
    ref_g = reference_equilibrium(generic)
    E = generic.residual(ref_g.x[:16], torch.zeros(4, dtype=F64))
    assert float(E.abs().max()) < 1e-9
    assert float((ref_g.x[:16] - reference_equilibrium(paper).x[:16]).abs().max()) > 0.1   # another shape


def test_the_named_guesses_are_the_solvers():
    from ccrlib.model.description import INITIAL_GUESSES
    from ccrlib.solve.guesses import GUESSES

    assert set(INITIAL_GUESSES) == set(GUESSES)


def test_the_module_docstring_example_is_valid():
    """ccrlib/model/description.py's docstring shows every entry in a description that loads and solves."""
    import textwrap

    from ccrlib.model import description

    doc = description.__doc__
    raw = tomllib.loads(textwrap.dedent(doc[doc.index("::") + 3:doc.index("``[[connections]]``")]))
    model = ChainModel(parse_description(raw))
    assert (model.n, model.n_c, model.n_u) == (6, 0, 2)
    assert bool(solve_equilibrium(model, torch.tensor([2.0, 0.01], dtype=F64)).converged)


def test_a_rod_on_a_station_with_an_offset_starts_at_the_offset_frame():
    """The station's own offset frame, then the rod's base offset: the carried rod starts at the
    station's frame (``frame(q, station)``) whatever q is."""
    raw = two_segments()
    raw["stations"][0]["rotation_vector"] = [0.0, 0.0, 0.7]
    raw["stations"][0]["position"] = [0.0, 0.01, 0.0]
    model = ChainModel(parse_description(raw))
    q = 0.3 * torch.randn(model.n, generator=torch.Generator().manual_seed(8), dtype=F64)
    base = model.state(q, jacobian=False).bases[1]
    torch.testing.assert_close(base, model.frame(q, "s1_tip"), rtol=0, atol=path_tol(1.0))
    torch.testing.assert_close(model.station_jacobian(q, "tip"), frame_jacobian_fd(model, q, "tip"),
                               rtol=0, atol=1e-8)


def test_a_model_without_inputs_solves():
    raw = two_segments(density=100.0, gravity=9.81)
    raw["inputs"], raw["point_loads"] = [], []
    model = ChainModel(parse_description(raw))
    sol = solve_equilibrium(model, torch.zeros(3, 0, dtype=F64))
    assert sol.q.shape == (3, model.n) and bool(sol.converged.all())


def test_more_refusals():
    raw = one_arm()
    raw["rods"][0]["base"] = "free"
    raw["rods"][0]["base_position"] = [0, 0, 1]
    with pytest.raises(DescriptionError, match="rods 'arm': a free base has no fixed pose"):
        parse_description(raw)
    raw["rods"][0].pop("base_position")
    with pytest.raises(DescriptionError, match="rods 'arm': a free base that no connection holds"):
        parse_description(raw)
    raw = one_arm()
    raw["point_loads"].append(dict(raw["point_loads"][0]))
    with pytest.raises(DescriptionError, match="point_loads: the name 'tip_load' is used twice"):
        parse_description(raw)
    raw = one_arm()
    raw["point_loads"][0]["force"], raw["point_loads"][0]["moment"] = [0, 0, 0], [0, 0, 0]
    raw["inputs"] = raw["inputs"][:1]
    with pytest.raises(DescriptionError, match="point_loads 'tip_load': no component is driven"):
        parse_description(raw)
    with pytest.raises(DescriptionError, match="initial_guess = 'bridge' is not a known guess"):
        parse_description({**one_arm(), "initial_guess": "bridge"})
    lacks = r"initial_guess = 'arch' needs .* lacks \['CR1', 'CR2', 'obj', 'CR1_tip'\]"
    with pytest.raises(DescriptionError, match=lacks):
        parse_description({**one_arm(), "initial_guess": "arch"})
    with pytest.raises(KeyError, match="no station 'nose'"):
        parse_description(one_arm()).station("nose")


def test_a_degenerate_connection_is_named():
    """Two clamped rods joined at their clamped bases: the connection's equations are identically
    satisfied (no rank), so the reactions are not unique; the solver says which connection."""
    raw = one_arm()
    raw["rods"].append({**raw["rods"][0], "name": "arm2", "base_position": [0.0, 0.0, 0.0]})
    raw["stations"] += [{"name": "a0", "rod": "arm", "X": 0.0}, {"name": "b0", "rod": "arm2", "X": 0.0}]
    raw["connections"] = [{"name": "glued_bases", "a": "a0", "b": "b0"}]
    model = ChainModel(parse_description(raw))
    with pytest.raises(ValueError, match="connection 'glued_bases' is redundant or degenerate"):
        solve_equilibrium(model, torch.zeros(3, dtype=F64))
