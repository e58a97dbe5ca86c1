"""The equilibrium solver against the paper's Levenberg-Marquardt baseline, and the solver's contract:
agreement of the two solvers, the KKT multipliers, honest failure reports, batching and warm starts,
and input checks.

References: the residual E = [E_phys; e] of eq. (18) and the KKT equations K q - B_q u - F_g = A^T lambda,
recomputed here at the returned q through the model's public functions (never the solver's own norms);
the LM baseline (scipy's MINPACK 'lm' on E with a 3-point difference Jacobian) is the independent
solver. The LM runs are kept to two warm-started inputs (~0.6 s each).
"""

from __future__ import annotations

import dataclasses
import math
import warnings

import pytest
import torch

from ccrlib import EquilibriumSolution, arch_guess, make_platform, solve_equilibrium, solve_lm_baseline
from helpers import F64, path_tol, platform, t64

N, NC = 16, 12
TOL = 1e-10                                   # solve_equilibrium's default tolerance
LM_ACCEPT = 1e-5                              # the paper's acceptance threshold (Sec. IV-A)

# two nearby, fairly large inputs; the LM's warm start is our solution at a neighbouring input
U_PAIR = ((4.0, -3.0, 2.0, -5.0), (4.5, -3.5, 2.0, -4.5))
U_NEIGHBOUR = (3.5, -3.0, 2.0, -4.5)
U_BATCH = ((4.0, -3.0, 2.0, -5.0), (-1.0, 2.0, 0.5, 0.0), (0.0, 0.0, 3.0, -5.0), (5.0, 5.0, -5.0, -5.0))
U_LARGE = (5.0, 5.0, -5.0, -5.0)


def norms(model, q, u):
    """(||E_phys||, ||e||) of eq. (18), recomputed at q through the public residual."""
    with torch.no_grad():
        R = model.residual(q, u)
    return torch.linalg.vector_norm(R[..., :N], dim=-1), torch.linalg.vector_norm(R[..., N:], dim=-1)


def assert_reported_norms_are_true(model, sol, u):
    """The norms a solution reports are the residual's at the q it returns (no stale values)."""
    Ep, en = norms(model, sol.q, u)
    # Relative: the reported norms come from the same operations on the same batch as model.residual
    # (equal to the bit on every kernel tried), while a stale norm would be off by orders of magnitude.
    torch.testing.assert_close(sol.E_phys_norm, Ep, rtol=1e-12, atol=1e-15)
    torch.testing.assert_close(sol.e_norm, en, rtol=1e-12, atol=1e-15)


@pytest.fixture(scope="module")
def pair():
    """Our solutions and the LM baseline's at U_PAIR (LM warm-started from our neighbouring solution)."""
    model = platform(True)
    U = t64(U_PAIR)
    ours = solve_equilibrium(model, U)
    neighbour = solve_equilibrium(model, t64(U_NEIGHBOUR))
    assert bool(neighbour.converged)
    lm = solve_lm_baseline(model, U, q0=neighbour.q)
    return model, U, ours, lm


# =============================================================================================
# 1. the two solvers agree
# =============================================================================================

def test_lm_baseline_reports_success_honestly(pair):
    model, U, _, lm = pair
    assert lm.q.shape == (2, N) and lm.q.dtype == F64
    assert lm.accepted.dtype == torch.bool and lm.accepted.tolist() == [True, True]
    assert all(int(k) > 0 for k in lm.nfev)
    # at least one 3-point Jacobian (2 n evaluations) and one evaluation of the residual per input
    assert all(int(k) >= 2 * N + 1 for k in lm.nfev)
    assert all(float(s) > 0 and math.isfinite(float(s)) for s in lm.seconds)
    assert len(lm.messages) == 2 and all(isinstance(m, str) and m for m in lm.messages)
    # the acceptance rule holds at the returned q (recomputed here)
    for i in range(2):
        R = model.residual(lm.q[i], U[i])
        assert float(torch.linalg.vector_norm(R[:N])) < LM_ACCEPT and float(torch.linalg.vector_norm(R[N:])) < LM_ACCEPT
        assert float(lm.E_norm[i]) < LM_ACCEPT and float(lm.e_norm[i]) < LM_ACCEPT


def test_lm_baseline_reports_the_true_norms_in_float64(pair):
    """The reported ||E||, ||e|| are the residual's at the returned q, in float64 (as everything in the
    library): for an accepted input and for one stopped by max_nfev."""
    model, U, _, lm = pair
    stopped = solve_lm_baseline(model, U[:1], max_nfev=1, extra_guesses=0)
    for res in (lm, stopped):
        assert res.E_norm.dtype == F64 and res.e_norm.dtype == F64 and res.seconds.dtype == F64
        for i in range(len(res.q)):
            R = model.residual(res.q[i], U[i])
            assert float(res.E_norm[i]) == pytest.approx(float(torch.linalg.vector_norm(R)), rel=1e-12)
            assert float(res.e_norm[i]) == pytest.approx(float(torch.linalg.vector_norm(R[N:])), rel=1e-12)


def test_our_solver_satisfies_the_residual_to_tol(pair):
    model, U, ours, _ = pair
    assert ours.converged.tolist() == [True, True]
    Ep, en = norms(model, ours.q, U)
    assert float(Ep.max()) < TOL and float(en.max()) < TOL
    assert_reported_norms_are_true(model, ours, U)


def test_solvers_agree(pair):
    """Both solve E(q, u) = 0 at the same equilibrium: the difference is the baseline's accuracy."""
    _, _, ours, lm = pair
    dq = float((ours.q - lm.q).abs().max())
    assert dq < 1e-9, dq


def test_multipliers_close_the_kkt_equations(pair):
    """K q - B_q u - F_g = A^T lambda at our solution: -generalized_force(q, u) = A^T lambda, and the
    KKT residual vanishes. The baseline (which has no lambda) implies the same multipliers through
    the least-squares solution of A^T lambda = -f at its own q."""
    model, U, ours, lm = pair
    for i in range(2):
        q, lam, u = ours.q[i], ours.lam[i], U[i]
        assert lam.shape == (NC,)
        A = model.constraint_jacobian(q)
        f = model.generalized_force(q, u)
        torch.testing.assert_close(-f, A.T @ lam, rtol=0, atol=1e-9)
        # the same balance, assembled from the pieces K q, B_q u, F_g
        lhs = model.K @ q - model.actuation_force(q, u) - model.gravity_force(model.state(q))
        torch.testing.assert_close(lhs, A.T @ lam, rtol=0, atol=1e-9)
        kkt = model.kkt_residual(q, lam, u)
        assert kkt.shape == (N + NC,)
        assert float(torch.linalg.vector_norm(kkt)) < TOL
        # the baseline's implied multipliers
        A_lm = model.constraint_jacobian(lm.q[i])
        f_lm = model.generalized_force(lm.q[i], u)
        lam_lm = torch.linalg.lstsq(A_lm.T, -f_lm[:, None]).solution[:, 0]
        torch.testing.assert_close(lam_lm, lam, rtol=0, atol=1e-9)


# =============================================================================================
# 2. failure is reported, not hidden
# =============================================================================================

def test_tiny_iteration_budget_is_reported():
    model = platform(True)
    u = t64(U_LARGE)
    with pytest.warns(RuntimeWarning, match="did not converge"):
        sol = solve_equilibrium(model, u, q0=arch_guess(model), max_iter=1, warn=True)
    assert not bool(sol.converged)
    assert_reported_norms_are_true(model, sol, u)
    assert max(float(sol.E_phys_norm), float(sol.e_norm)) >= TOL


def test_tiny_iteration_budget_without_warning_is_still_flagged():
    model = platform(True)
    u = t64(U_LARGE)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)            # warn=False: silent ...
        sol = solve_equilibrium(model, u, q0=arch_guess(model), max_iter=1, warn=False)
    assert not bool(sol.converged)                                # ... but never "converged"
    assert_reported_norms_are_true(model, sol, u)


def test_impossible_geometry_is_not_reported_as_converged():
    """Arms of 0.4 m and an object of 0.22 m (1.02 m in all) cannot span 1.2 m: no equilibrium exists.

    Either a clear error that names the geometry, or a result flagged not converged (with a warning)
    whose residual norms are the true ones at the q returned."""
    model = make_platform(base_separation=1.2)
    u = t64((0.0, 0.0, 0.0, 0.0))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            sol = solve_equilibrium(model, u)
        except (ValueError, RuntimeError) as exc:
            msg = str(exc)
            assert "1.2" in msg or "span" in msg or "base_separation" in msg, msg
            return
    assert not bool(sol.converged)
    assert any(issubclass(w.category, RuntimeWarning) for w in caught)
    assert_reported_norms_are_true(model, sol, u)
    assert float(sol.e_norm) >= TOL


def test_lm_with_a_tiny_evaluation_budget_is_not_accepted():
    model = platform(True)
    U = t64(U_PAIR[:1])
    # the arch only: scipy stops on max_nfev, which is not convergence
    lm = solve_lm_baseline(model, U, max_nfev=5, extra_guesses=0)
    assert lm.accepted.tolist() == [False]
    assert "function evaluations" in lm.messages[0]
    assert int(lm.nfev[0]) > 0 and float(lm.seconds[0]) > 0


def test_lm_with_a_hopeless_budget_is_rejected_within_it():
    """max_nfev = 1 (the total budget of an input): no guess can get anywhere; the input is rejected,
    and the fallback guesses get no evaluations beyond the budget."""
    model = platform(True)
    U = t64(U_PAIR[:1])
    with pytest.warns(RuntimeWarning, match="max_nfev"):
        one = solve_lm_baseline(model, U, max_nfev=1, extra_guesses=0)
    with pytest.warns(RuntimeWarning, match="max_nfev"):
        all_ = solve_lm_baseline(model, U, max_nfev=1, extra_guesses=2)
    for lm in (one, all_):
        assert lm.accepted.tolist() == [False]
        R = model.residual(lm.q[0], U[0])
        assert float(torch.linalg.vector_norm(R)) >= LM_ACCEPT     # really not a solution
        assert float(lm.E_norm[0]) >= LM_ACCEPT                    # and not reported as one
    assert int(all_.nfev[0]) == int(one.nfev[0]) == 1               # the budget is the total


# =============================================================================================
# 3. batched = per sample; every start reaches the same equilibrium
# =============================================================================================

@pytest.fixture(scope="module")
def batch():
    model = platform(True)
    U = t64(U_BATCH)
    sol = solve_equilibrium(model, U)
    assert sol.converged.tolist() == [True] * 4
    return model, U, sol


def test_batched_solve_equals_per_sample_solves(batch):
    model, U, sol = batch
    assert sol.q.shape == (4, N) and sol.lam.shape == (4, NC) and sol.converged.shape == (4,)
    assert sol.E_phys_norm.shape == (4,) and sol.e_norm.shape == (4,) and sol.iterations.shape == (4,)
    torch.testing.assert_close(sol.u, U, rtol=0, atol=0)
    assert_reported_norms_are_true(model, sol, U)
    for i in range(4):
        one = solve_equilibrium(model, U[i])
        assert one.q.shape == (N,) and one.converged.shape == ()
        assert bool(one.converged)
        # batch and single solves take the same iterations on other kernels: rounding apart (5e-16 seen)
        torch.testing.assert_close(one.q, sol.q[i], rtol=0, atol=path_tol(sol.q[i], 1.0, rel=1e-12))
        torch.testing.assert_close(one.lam, sol.lam[i], rtol=0, atol=path_tol(sol.lam[i], 1.0, rel=1e-12))


def _same_equilibrium(model, U, ref, other):
    assert other.converged.tolist() == [True] * len(U)
    # Both stop at ||F_KKT|| <= 1e-11, so q can differ by up to ||J^-1|| (q rows, about 57) times
    # that; against a 1e-14 solution both the old and the current solver are within 2.2e-11.
    torch.testing.assert_close(other.q, ref.q, rtol=0, atol=5e-11)
    # lambda follows from q (A^T lambda = -f): equal to within the conditioning of that solve
    torch.testing.assert_close(other.lam, ref.lam, rtol=0, atol=1e-9)
    Ep, en = norms(model, other.q, U)
    assert float(Ep.max()) < TOL and float(en.max()) < TOL


def test_arch_start_reaches_the_same_equilibrium(batch):
    model, U, ref = batch
    _same_equilibrium(model, U, ref, solve_equilibrium(model, U, q0=arch_guess(model)))


def test_warm_start_from_a_neighbouring_solution(batch):
    """q0 = an EquilibriumSolution at another input (first-order step from its q, lambda, u)."""
    model, U, ref = batch
    nb = solve_equilibrium(model, t64(U_NEIGHBOUR))
    assert isinstance(nb, EquilibriumSolution)
    _same_equilibrium(model, U, ref, solve_equilibrium(model, U, q0=nb))


def test_warm_start_from_a_batch_of_solutions(batch):
    """q0 = a batch solution at shifted inputs, sample by sample."""
    model, U, ref = batch
    shifted = solve_equilibrium(model, U.clamp(-4.5, 4.5) * 0.9)
    _same_equilibrium(model, U, ref, solve_equilibrium(model, U, q0=shifted))


def test_warm_start_from_a_solution_without_its_input(batch):
    """An EquilibriumSolution with u = None is used as it is (no predictor step)."""
    model, U, ref = batch
    zero = solve_equilibrium(model, t64((0.0, 0.0, 0.0, 0.0)))
    _same_equilibrium(model, U, ref, solve_equilibrium(model, U, q0=dataclasses.replace(zero, u=None)))


def test_warm_start_from_the_answer_is_a_fixed_point(batch):
    model, U, ref = batch
    again = solve_equilibrium(model, U, q0=ref)
    _same_equilibrium(model, U, ref, again)
    # u - u0 = 0 makes the predictor step exactly zero and ref passes the tolerance: q comes back as it was
    torch.testing.assert_close(again.q, ref.q, rtol=0, atol=1e-13)


# =============================================================================================
# 4. bad input
# =============================================================================================

@pytest.mark.parametrize("u", [torch.zeros(3, dtype=F64), torch.zeros(2, 5, dtype=F64), torch.tensor(0.0, dtype=F64),
                               t64((0.0, float("nan"), 0.0, 0.0)), t64(((0.0,) * 4, (1.0, float("inf"), 0.0, 0.0)))],
                         ids=["shape3", "shape2x5", "scalar", "nan", "inf-in-batch"])
def test_bad_u_is_rejected(u):
    model = platform(True)
    with pytest.raises(ValueError, match=r"\bu\b"):
        solve_equilibrium(model, u)
    with pytest.raises(ValueError, match=r"\bu\b"):
        solve_lm_baseline(model, u, max_nfev=1, extra_guesses=0)


@pytest.mark.parametrize("u_shape,q0_shape", [((4,), (15,)), ((4,), (17,)), ((2, 4), (3, N)), ((4,), (2, N))],
                         ids=["q0-15", "q0-17", "batch-3-for-2", "batch-for-single"])
def test_bad_q0_shape_is_rejected(u_shape, q0_shape):
    model = platform(True)
    q0 = (arch_guess(model).expand(*q0_shape).clone() if q0_shape[-1] == N   # finite, only the shape is wrong
          else torch.zeros(q0_shape, dtype=F64))
    with pytest.raises(ValueError, match=r"\bq0?\b"):
        solve_equilibrium(model, torch.zeros(u_shape, dtype=F64), q0=q0)


def test_warm_start_solution_of_the_wrong_batch_is_rejected(batch):
    model, U, ref = batch
    with pytest.raises(ValueError, match=r"\bq0?\b"):
        solve_equilibrium(model, U[:3], q0=ref)                  # a solution of 4 inputs for 3 inputs


def test_nan_q0_is_rejected():
    model = platform(True)
    q0 = arch_guess(model)
    q0[3] = float("nan")
    with pytest.raises(ValueError, match=r"\bq0?\b"):
        solve_equilibrium(model, torch.zeros(4, dtype=F64), q0=q0)
    with pytest.raises(ValueError, match=r"\bq0?\b"):
        solve_lm_baseline(model, torch.zeros(4, dtype=F64), q0=q0, max_nfev=1, extra_guesses=0)
