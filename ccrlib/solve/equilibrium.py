"""The equilibrium solve of any platform model: ``solve_equilibrium`` picks the solver for the model's
kind of inputs and, where u requires grad, makes the returned q a differentiable function of u.

* tension-driven models (tensions and point loads in): Newton on the KKT system,
  :func:`ccrlib.solve.tension_driven.solve_tension_driven`;
* displacement-driven ones (strokes in, :class:`~ccrlib.model.contract.DisplacementDrivenContract`):
  :func:`ccrlib.solve.displacement.solve_displacement`, the tensions solved for too.

Differentiation sits above the solvers (:mod:`ccrlib.solve.sensitivity`): they return values, and
this layer attaches the implicit derivative.
"""

from __future__ import annotations

import warnings

import torch

from .arguments import is_displacement_driven, require_static_model
from .displacement import solve_displacement
from .sensitivity import differentiable
from .solution import EquilibriumSolution
from .tension_driven import solve_tension_driven
from .threads import threads_for

__all__ = ["EquilibriumSolution", "solve_equilibrium", "warn_out_of_range"]


_RANGES: dict = {}


def _accepted_range(ranges: torch.Tensor):
    """lo, hi (n_u,) of input ranges (n_u, 2) and the bounds accepted without a warning (1e-9 of the
    range's width beyond them); cached per ranges tensor (every solve checks its inputs)."""
    hit = _RANGES.get(id(ranges))
    if hit is None or hit[0] is not ranges:
        lo, hi = ranges[:, 0], ranges[:, 1]
        slack = 1e-9 * torch.where(torch.isfinite(hi - lo), hi - lo, torch.ones_like(lo)).clamp(min=1e-300)
        if len(_RANGES) > 64:           # models made in a loop (a calibration's trials): keep it small
            _RANGES.clear()
        hit = _RANGES[id(ranges)] = (ranges, lo, hi, lo - slack, hi + slack)
    return hit[1:]


def warn_out_of_range(model, u: torch.Tensor, stacklevel: int = 3) -> None:
    """A RuntimeWarning naming the inputs of u (..., n_u) outside the model's input ranges (by more
    than 1e-9 of the range's width): the model is valid there, but the solve may take long or find a
    configuration the platform cannot reach (a rod curled on itself)."""
    if u.numel() == 0:
        return
    lo, hi, lo_ok, hi_ok = _accepted_range(model.input_ranges)
    flat = u.reshape(-1, model.n_u)
    if len(flat) == 1 and flat.device.type == "cpu":      # one input: in NumPy, a tenth of torch's cost
        try:
            x = flat[0].detach().numpy()
        except RuntimeError:                               # a tensor of torch.func: torch below
            x = None
        if x is not None and not ((x < lo_ok.numpy()) | (x > hi_ok.numpy())).any():
            return
    low, high = (flat[0], flat[0]) if len(flat) == 1 else flat.aminmax(dim=0)
    out = (low < lo_ok) | (high > hi_ok)
    if bool(out.any()):
        names = [f"{model.input_names[k]} in [{float(flat[:, k].min()):.4g}, {float(flat[:, k].max()):.4g}] "
                 f"(range [{float(lo[k]):.4g}, {float(hi[k]):.4g}])" for k in out.nonzero()[:, 0].tolist()]
        warnings.warn(f"{model.name!r}: inputs outside the input ranges: {'; '.join(names)}", RuntimeWarning,
                      stacklevel=stacklevel)


def solve_equilibrium(model, u, q0=None, tol: float = 1e-10, max_iter: int = 50, progress: bool = False,
                      warn: bool = True) -> EquilibriumSolution:
    """Equilibrium configurations for inputs u, batched.

    Args:
        model: a platform model (:func:`ccrlib.load_platform`, :func:`ccrlib.make_platform`).
        u: inputs (..., n_u); an empty batch gives an empty solution of the same shapes.
        q0: initial guesses (..., n) with the batch shape of u, or one (n,) for all, or an
            :class:`EquilibriumSolution` of the same model to warm-start from.
        tol: acceptance threshold on both ||E_phys|| and ||e|| (eq. 18).
        max_iter: iteration budget of each stage.
        progress: show a progress bar.
        warn: warn when samples do not converge, and when inputs lie outside the model's input ranges.

    Tension-driven models: :func:`ccrlib.solve.tension_driven.solve_tension_driven` (its docstring
    says how: continuation from the unloaded equilibrium, simplified Newton with a table of KKT
    Jacobians, exact Newton and retries). Displacement-driven ones:
    :func:`ccrlib.solve.displacement.solve_displacement` (strokes in, tensions out).

    When u requires grad, the returned q is a differentiable function of u (implicit differentiation
    of the KKT system, :mod:`ccrlib.solve.sensitivity`): ``torch.autograd`` gives d(f(q))/du, and
    markers computed from q are differentiable too. The explicit dq/du is
    :func:`ccrlib.solve.sensitivity.equilibrium_sensitivity`.

    A single input is solved on one torch thread (its matrices are too small to share), a batch
    with torch's setting; :mod:`ccrlib.solve.threads` says why and how to change it.
    """
    if is_displacement_driven(model):     # strokes in: the tensions are unknowns too
        uc = model.check_u(u)
        if warn:
            warn_out_of_range(model, uc)
        with threads_for(uc.numel() // max(model.n_u, 1)):
            return solve_displacement(model, u, q0=q0, tol=tol, max_iter=max_iter, progress=progress, warn=warn)
    require_static_model(model, "solve_equilibrium")
    u = model.check_u(u)
    if warn:
        warn_out_of_range(model, u)
    with threads_for(u.numel() // max(model.n_u, 1)):      # one input: one thread (ccrlib.solve.threads)
        sol = solve_tension_driven(model, u, q0=q0, tol=tol, max_iter=max_iter, progress=progress, warn=warn)
    if u.requires_grad and torch.is_grad_enabled():     # q as a differentiable function of u
        sol.q = differentiable(model, sol.q, sol.lam, u)
    return sol
