"""Bad and unusual input to the model and the solvers: errors that name the argument at fault, empty
batches, batch shapes that do not broadcast, any number of marker stations, the LM baseline's q0
shapes and its evaluation budget (issue 11, section 4).

References are independent of the code path under test: marker positions against the poses of the
same stations (``poses``, through the chain state), per-input results against single-input calls,
and the LM's evaluation count against a counter wrapped around ``model.residual``.
"""

from __future__ import annotations

import dataclasses
import math
import warnings

import pytest
import torch

from ccrlib import arch_guess, make_platform, solve_equilibrium, solve_lm_baseline
from ccrlib.data.recording import MARKER_NAMES
from ccrlib.model.chain import ChainModel
from ccrlib.model.platform import PlatformParameters, paper_description
from helpers import F64, path_tol, platform, t64

N, NC = 16, 12


@pytest.fixture(scope="module")
def model():
    return platform(True)


def _q_near(model, seed=0, batch=()):
    """A configuration near the arch (finite, not closed), batched."""
    g = torch.Generator().manual_seed(seed)
    return arch_guess(model) + 1e-2 * torch.randn(*batch, model.n, dtype=F64, generator=g)


# =============================================================================================
# platform parameters: checked at construction, naming the field
# =============================================================================================

@pytest.mark.parametrize("stations", [(0.1, 0.2), (0.3, 0.1), (0.4,), (0.05, 0.15, 0.25, 0.35, 0.4, 0.2)])
def test_any_number_of_marker_stations(stations):
    """markers(q) has 2 * len(stations) rows, CR1's in the stations' order then CR2's, named to match,
    each the position of its arm's station (read from the poses of the chain state)."""
    m = make_platform(marker_stations=stations)
    k = len(stations)
    assert m.marker_names == tuple(f"CR{a}_M{i}" for a in (1, 2) for i in range(1, k + 1))
    q = _q_near(m, batch=(3,))
    p = m.markers(q)
    assert p.shape == (3, 2 * k, 3) and p.dtype == F64
    g = m.poses(q)                                                    # (3, 3 rods, S, 4, 4)
    L = m.params.arm_length
    for arm in (0, 1):
        for i, x in enumerate(stations):
            ref = g[:, arm, m.stack.station(arm, x / L), :3, 3]
            torch.testing.assert_close(p[:, arm * k + i], ref, rtol=1e-13, atol=path_tol(ref, 1.0))
    assert m.markers(q[0]).shape == (2 * k, 3)
    assert m.markers(q[:0]).shape == (0, 2 * k, 3)


def test_default_model_keeps_its_eight_markers(model):
    assert model.marker_names == MARKER_NAMES and len(MARKER_NAMES) == 8
    assert model.markers(_q_near(model)).shape == (8, 3)


def test_marker_stations_are_stored_as_a_tuple_of_floats():
    p = PlatformParameters(marker_stations=[0.1, 0.2, 0.3, 0.4])
    assert p.marker_stations == (0.1, 0.2, 0.3, 0.4) and all(type(x) is float for x in p.marker_stations)
    assert hash(p) == hash(PlatformParameters())                  # usable as a cache key
    assert p == PlatformParameters()


@pytest.mark.parametrize("stations", [(), (0.1, float("nan")), (0.1, 0.5), (0.0, 0.2), (-0.1,), "abc", (True,), 0.1],
                         ids=["none", "nan", "beyond-tip", "zero", "negative", "string", "bool", "scalar"])
def test_bad_marker_stations_are_refused_naming_the_field(stations):
    with pytest.raises(ValueError, match="marker_stations"):
        make_platform(marker_stations=stations)


@pytest.mark.parametrize("field", ["arm_length", "arm_diameter", "arm_youngs_modulus", "object_length",
                                   "object_diameter", "object_youngs_modulus", "base_separation", "tendon_offset"])
@pytest.mark.parametrize("value", [0.0, -1.0, float("nan"), float("inf"), True, "1"])
def test_positive_fields_are_checked_by_name(field, value):
    with pytest.raises(ValueError, match=rf"^{field} must") as exc:
        make_platform(**{field: value})
    assert "marker_stations" not in str(exc.value)                # arm_length=0 used to blame the markers


@pytest.mark.parametrize("field", ["arm_density", "object_density", "gravity"])
def test_non_negative_fields_are_checked_by_name(field):
    for value in (-1.0, float("nan"), float("-inf"), None):
        with pytest.raises(ValueError, match=rf"^{field} must"):
            make_platform(**{field: value})
    make_platform(**{field: 0})                                   # zero is allowed (no gravity load)


@pytest.mark.parametrize("kw,field", [(dict(n_gauss=0), "n_gauss"), (dict(n_gauss=True), "n_gauss"),
                                      (dict(arm_order=-1), "arm_order"), (dict(arm_order=True), "arm_order"),
                                      (dict(object_order=1.0), "object_order"), (dict(zanna_order=3), "zanna_order"),
                                      (dict(arm_poisson_ratio=0.5), "arm_poisson_ratio"),
                                      (dict(object_poisson_ratio=float("nan")), "object_poisson_ratio"),
                                      (dict(torsion=1), "torsion")])
def test_discrete_and_bounded_fields_are_checked_by_name(kw, field):
    with pytest.raises(ValueError, match=rf"^{field} must"):
        make_platform(**kw)


def test_stations_beyond_a_short_arm_blame_the_stations():
    """A positive arm_length shorter than the default stations: then the stations are at fault."""
    with pytest.raises(ValueError, match="marker_stations"):
        make_platform(arm_length=0.25)
    m = make_platform(arm_length=0.25, marker_stations=(0.1, 0.25))
    assert m.markers(torch.zeros(m.n, dtype=F64)).shape == (4, 3)


def _unchecked(**kw) -> ChainModel:
    """A model built past the constructor's checks (for examining what the checks refuse)."""
    p = PlatformParameters()
    for k, v in kw.items():
        object.__setattr__(p, k, v)
    return ChainModel(paper_description(p), p)


def test_arm_order_zero_with_object_order_zero_is_refused_with_its_reason():
    """Constant-curvature, bending-only arms and object: 12 coordinates, 12 closure equations, and
    the constraint Jacobian is rank deficient (a mechanism), so the KKT system is singular. The
    refusal says so; the reason is checked on the model built past the check."""
    with pytest.raises(ValueError, match="arm_order=0") as exc:
        make_platform(arm_order=0)
    assert "object_order" in str(exc.value) and "torsion" in str(exc.value)
    bad = _unchecked(arm_order=0)
    assert bad.n == bad.n_c == 12
    q = arch_guess(bad)
    assert float(bad.closure_error(q).abs().max()) < 1e-12          # the arch closes the chain ...
    s = torch.linalg.svdvals(bad.constraint_jacobian(q))
    assert float(s[-1]) < 1e-12 * float(s[0])                       # ... at a singular constraint Jacobian
    assert float(s[-2]) > 1e-3 * float(s[0])                        # of rank 11
    # One more coordinate of any kind removes the degeneracy: these are built and are regular.
    for kw in (dict(arm_order=0, object_order=1), dict(arm_order=0, torsion=True), dict(arm_order=1)):
        m = make_platform(**kw)
        s = torch.linalg.svdvals(m.constraint_jacobian(arch_guess(m)))
        assert float(s[-1]) > 1e-4 * float(s[0]), kw


# =============================================================================================
# the model: empty batches, batch shapes, argument names
# =============================================================================================

def _call(model, method, q, u, lam):
    f = getattr(model, method)
    if method in ("residual", "projected_equilibrium", "generalized_force", "actuation_force", "actuation_matrix"):
        return f(q, u)
    if method == "kkt_residual":
        return f(q, lam, u)
    if method == "gravity_force":
        return f(model.state(q))
    if method == "state":
        return f(q).A
    if method == "tendon_geometry":
        return f(q)[1]
    return f(q)


ALL_METHODS = ["residual", "projected_equilibrium", "generalized_force", "actuation_force", "actuation_matrix",
               "kkt_residual", "markers", "closure_error", "constraint_jacobian", "projector", "poses", "state",
               "tendon_lengths", "tendon_geometry", "elastic_energy", "gravitational_potential", "gravity_force"]


@pytest.mark.parametrize("method", ALL_METHODS)
@pytest.mark.parametrize("batch", [(0,), (2, 0)], ids=["0", "2x0"])
def test_empty_batch_gives_empty_results_of_the_right_shape(model, method, batch):
    one = _call(model, method, _q_near(model, batch=(1,)), torch.ones(1, 4, dtype=F64), torch.ones(1, NC, dtype=F64))
    out = _call(model, method, torch.zeros(*batch, N, dtype=F64), torch.zeros(*batch, 4, dtype=F64),
                torch.zeros(*batch, NC, dtype=F64))
    assert out.shape == (*batch, *one.shape[1:]) and out.dtype == F64


@pytest.mark.parametrize("method", ["residual", "projected_equilibrium", "generalized_force", "actuation_force",
                                    "actuation_matrix", "kkt_residual"])
def test_one_empty_input_broadcasts_to_an_empty_result(model, method):
    """One input (n,) against an empty batch of the other: an empty batch."""
    q, u, lam = _q_near(model), torch.ones(4, dtype=F64), torch.ones(NC, dtype=F64)
    trailing = _call(model, method, q, u, lam).shape
    assert _call(model, method, q, torch.zeros(0, 4, dtype=F64), lam).shape == (0, *trailing)
    assert _call(model, method, torch.zeros(0, N, dtype=F64), u, lam).shape == (0, *trailing)


@pytest.mark.parametrize("method", ["residual", "projected_equilibrium", "generalized_force", "actuation_force",
                                    "actuation_matrix", "kkt_residual"])
def test_batches_that_do_not_broadcast_name_the_inputs(model, method):
    q = _q_near(model, batch=(2,))
    u = torch.ones(3, 4, dtype=F64)
    lam = torch.ones(NC, dtype=F64)
    with pytest.raises(ValueError, match=r"\bq\b.*\bu\b") as exc:
        _call(model, method, q, u, lam)
    assert "(2,)" in str(exc.value) and "(3,)" in str(exc.value)
    if method == "kkt_residual":
        with pytest.raises(ValueError, match=r"\blam\b"):
            model.kkt_residual(q, torch.ones(3, NC, dtype=F64), torch.ones(2, 4, dtype=F64))


def test_broadcasting_batches_still_work(model):
    """q (2, 1, n) against u (3, 4): the (2, 3) grid of every pair, as the pairs one by one."""
    q = _q_near(model, batch=(2, 1))
    u = t64([(1.0, -2.0, 0.5, 0.0), (0.0, 3.0, -1.0, 2.0), (-4.0, 0.0, 0.0, 1.0)])
    R = model.residual(q, u)
    assert R.shape == (2, 3, N + NC)
    model.fast_single_input = False
    try:
        for i in range(2):
            for j in range(3):
                ref = model.residual(q[i, 0], u[j])
                torch.testing.assert_close(R[i, j], ref, rtol=1e-10, atol=1e-12 * float(ref.abs().max()))
    finally:
        model.fast_single_input = True


def test_actuation_force_has_the_batch_shape_of_q_and_u(model):
    """With constant tendon forces tau does not depend on q; it still has q's batch (it had u's only)."""
    q = _q_near(model, batch=(3,))
    u = t64((1.0, -2.0, 0.5, 3.0))
    tau = model.actuation_force(q, u)
    assert tau.shape == (3, N)
    for i in range(3):
        one = model.actuation_force(q[i], u)        # another matmul shape: last bits may differ by kernel
        torch.testing.assert_close(tau[i], one, rtol=0, atol=path_tol(one, 1.0))
    tau[0, 0] = 123.0                                              # rows are not views of one another
    assert float(tau[1, 0]) != 123.0


def test_non_finite_lambda_is_refused(model):
    lam = torch.zeros(NC, dtype=F64)
    lam[2] = float("nan")
    with pytest.raises(ValueError, match=r"\blam\b"):
        model.kkt_residual(_q_near(model), lam, torch.zeros(4, dtype=F64))


def test_state_without_jacobians_is_refused_by_the_statics(model):
    st = model.state(_q_near(model), jacobian=False)
    with pytest.raises(ValueError, match="Jacobians"):
        model.gravity_force(st)
    with pytest.raises(ValueError, match="Jacobians"):
        model.generalized_force(None, torch.zeros(4, dtype=F64), st=st)


# =============================================================================================
# the solvers: empty batches, q0 shapes and names
# =============================================================================================

@pytest.mark.parametrize("batch", [(0,), (2, 0)], ids=["0", "2x0"])
def test_solve_equilibrium_of_an_empty_batch(model, batch):
    for q0 in (None, arch_guess(model)):
        sol = solve_equilibrium(model, torch.zeros(*batch, 4, dtype=F64), q0=q0)
        assert sol.q.shape == (*batch, N) and sol.lam.shape == (*batch, NC)
        assert sol.converged.shape == batch and sol.converged.dtype == torch.bool
        assert sol.E_phys_norm.shape == batch and sol.e_norm.shape == batch and sol.iterations.shape == batch
        assert sol.q.dtype == F64 and sol.iterations.dtype == torch.long
    with pytest.raises(ValueError, match=r"\bq0\b"):                # a wrong start is still refused
        solve_equilibrium(model, torch.zeros(*batch, 4, dtype=F64), q0=torch.zeros(3, N, dtype=F64))


def test_lm_baseline_of_an_empty_batch(model):
    lm = solve_lm_baseline(model, torch.zeros(0, 4, dtype=F64))
    assert lm.q.shape == (0, N) and lm.q.dtype == F64
    assert lm.accepted.shape == (0,) and lm.accepted.dtype == torch.bool
    assert lm.E_norm.shape == lm.e_norm.shape == lm.nfev.shape == lm.seconds.shape == (0,)
    assert lm.messages == []


@pytest.mark.parametrize("solver", ["equilibrium", "lm"])
def test_q0_errors_name_q0(model, solver):
    nan_q0 = arch_guess(model)
    nan_q0[3] = float("nan")
    u = torch.zeros(4, dtype=F64)
    for bad in (torch.zeros(15, dtype=F64), nan_q0):
        with pytest.raises(ValueError, match=r"\bq0\b"):
            if solver == "lm":
                solve_lm_baseline(model, u, q0=bad, max_nfev=1, extra_guesses=0, warn=False)
            else:
                solve_equilibrium(model, u, q0=bad)


@pytest.fixture(scope="module")
def neighbours(model):
    """Two inputs and our solutions at neighbouring inputs (LM starts near the answer)."""
    U = t64([(4.0, -3.0, 2.0, -5.0), (-1.0, 2.0, 0.5, 0.0)])
    nb = solve_equilibrium(model, U * 0.9)
    assert bool(nb.converged.all())
    return U, nb.q


def test_lm_accepts_q0_of_shape_n_or_1_by_n(model, neighbours):
    U, Q = neighbours
    a = solve_lm_baseline(model, U[:1], q0=Q[0])
    b = solve_lm_baseline(model, U[:1], q0=Q[:1])                  # u[None] with q0=q[None]
    c = solve_lm_baseline(model, U[0], q0=Q[:1])
    assert a.accepted.tolist() == [True]
    for other in (b, c):
        torch.testing.assert_close(other.q, a.q, rtol=0, atol=0)
        assert other.nfev.tolist() == a.nfev.tolist()


def test_lm_accepts_one_q0_per_input(model, neighbours):
    """q0 (N, n): each input's first guess is its own row (no continuation), as in a solve of it alone."""
    U, Q = neighbours
    lm = solve_lm_baseline(model, U, q0=Q)
    assert lm.q.shape == (2, N) and lm.accepted.tolist() == [True, True]
    for k in range(2):
        # exact: the baseline solves one input at a time, so both runs are the same operations
        one = solve_lm_baseline(model, U[k], q0=Q[k])
        torch.testing.assert_close(lm.q[k], one.q[0], rtol=0, atol=0)
        assert int(lm.nfev[k]) == int(one.nfev[0])
    # the batch shape of u is accepted as well
    lm2 = solve_lm_baseline(model, U[None], q0=Q[None])
    torch.testing.assert_close(lm2.q, lm.q, rtol=0, atol=0)


@pytest.mark.parametrize("u_shape,q0_shape",
                         [((2, 4), (3, N)), ((4,), (2, N)), ((2, 4), (2, 1, N)), ((2, 4), (N + 1,))],
                         ids=["3-for-2", "2-for-1", "2x1-for-2", "n+1"])
def test_lm_refuses_a_q0_of_the_wrong_shape_naming_it(model, u_shape, q0_shape):
    q0 = torch.zeros(q0_shape, dtype=F64)
    with pytest.raises(ValueError, match=r"\bq0\b"):
        solve_lm_baseline(model, torch.zeros(u_shape, dtype=F64), q0=q0, max_nfev=1, extra_guesses=0, warn=False)


# =============================================================================================
# the LM baseline's evaluation budget
# =============================================================================================

class _Counting:
    """model.residual with a count of its calls (each call is one residual evaluation)."""

    def __init__(self, model):
        self.model, self.calls = model, 0

    def __enter__(self):
        inner = type(self.model).residual.__get__(self.model)

        def counted(q, u):
            self.calls += 1
            return inner(q, u)

        self.model.residual = counted
        return self

    def __exit__(self, *exc):
        del self.model.residual


@pytest.mark.parametrize("max_nfev", [1, 5, 40, 150])
def test_lm_max_nfev_is_the_total_budget_of_an_input(model, max_nfev):
    """Every residual evaluation of an input (all its guesses, the finite differences included) is
    counted against max_nfev and reported; a solve that runs out is not accepted, says so, and warns.
    From the arch this input needs about 200 evaluations; before, max_nfev capped each of the three
    scipy calls and left out the differences (200 took 16 952 evaluations on a hard input)."""
    u = t64((5.0, 5.0, -5.0, -5.0))
    with _Counting(model) as c, pytest.warns(RuntimeWarning, match="max_nfev"):
        lm = solve_lm_baseline(model, u, max_nfev=max_nfev, extra_guesses=2)
    assert c.calls == int(lm.nfev[0]) <= max_nfev
    assert lm.accepted.tolist() == [False]
    assert "budget" in lm.messages[0] and "function evaluations" in lm.messages[0]
    R = model.residual(lm.q[0], u)                                   # the norms are those at the q returned
    assert float(lm.E_norm[0]) == pytest.approx(float(torch.linalg.vector_norm(R)), rel=1e-12)
    if max_nfev < 1 + 2 * 2 * N:
        # not one LM step: the arch is returned (its residual is far from the acceptance threshold)
        torch.testing.assert_close(lm.q[0], arch_guess(model), rtol=0, atol=0)
        assert float(lm.E_norm[0]) >= 1e-5
    # (with 150 the best point may already be below the threshold; it is still not accepted:
    # scipy did not report convergence, the paper's rule)


def test_lm_converging_within_its_budget_reports_the_true_count(model, neighbours):
    U, Q = neighbours
    with _Counting(model) as c, warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)               # accepted: no warning
        lm = solve_lm_baseline(model, U, q0=Q, max_nfev=400)
    assert lm.accepted.tolist() == [True, True]
    assert c.calls == int(lm.nfev.sum()) and int(lm.nfev.max()) <= 400
    assert all("budget" not in m for m in lm.messages)


def test_lm_fallback_guesses_share_the_budget(model):
    """accept = 0: no guess is ever accepted, so every guess runs (each to scipy's own convergence)
    within the one budget, and the best of them is returned."""
    u = t64((4.0, -3.0, 2.0, -5.0))
    budget = 3000
    with pytest.warns(RuntimeWarning, match="not accepted"):
        one = solve_lm_baseline(model, u, accept=0.0, extra_guesses=0, max_nfev=budget)
    with _Counting(model) as c, pytest.warns(RuntimeWarning, match="not accepted"):
        three = solve_lm_baseline(model, u, accept=0.0, extra_guesses=2, max_nfev=budget)
    assert int(one.nfev[0]) < int(three.nfev[0]) == c.calls <= budget
    assert float(three.E_norm[0]) <= float(one.E_norm[0])
    assert "budget" not in three.messages[0]                           # scipy's own message


@pytest.mark.parametrize("bad", [0, -3, 2.5, True, None])
def test_lm_refuses_a_bad_max_nfev(model, bad):
    with pytest.raises(ValueError, match="max_nfev"):
        solve_lm_baseline(model, torch.zeros(4, dtype=F64), max_nfev=bad)


def test_model_parameters_survive_dataclasses_replace():
    """dataclasses.replace re-runs the checks (the proxy model is built that way)."""
    p = dataclasses.replace(PlatformParameters(), marker_stations=(0.12, 0.4))
    assert p.marker_stations == (0.12, 0.4)
    with pytest.raises(ValueError, match="object_length"):
        dataclasses.replace(p, object_length=0.0)
    assert math.isclose(p.arm_length, 0.4)


def test_numpy_numbers_are_stored_as_plain_numbers():
    """np.int64 / np.float32 parameters become int / float: the same model gets the same cache key."""
    import json

    import numpy as np

    from ccrlib.data.datasets import simulation_config

    p = PlatformParameters(arm_order=np.int64(1), arm_density=np.float64(39317.0), n_gauss=np.int32(5))
    assert type(p.arm_order) is int and type(p.n_gauss) is int and type(p.arm_density) is float
    assert p == PlatformParameters()
    assert json.dumps(dataclasses.asdict(p)) == json.dumps(dataclasses.asdict(PlatformParameters()))
    assert simulation_config(arm_order=np.int64(1)).digest() == simulation_config(arm_order=1).digest()


def test_arm_order_zero_solves_with_a_finer_object():
    """The refused case's neighbour, arm_order=0 with object_order=1, is a regular chain that solves."""
    model = make_platform(arm_order=0, object_order=1)
    sol = solve_equilibrium(model, t64((2.0, -1.0, 0.5, 1.5)))
    assert bool(sol.converged.all()) and float(sol.E_phys_norm) < 1e-9 and float(sol.e_norm) < 1e-9
