"""The model contract: what solvers, trainers and plots may use of a static model, written down once.

:class:`~ccrlib.model.chain.ChainModel` implements it for every platform description. A model is its
sizes and names, its input ranges, input checks, and one evaluation entry, :meth:`StaticModel.evaluate`,
that gives the statics at (q, u) from one state (the residual of eqs. 13-18, the reactions, the
Jacobians, the markers); tracing and batching are the model's business, not its callers'. The
forward kinematics (``frame``, ``markers``, ``marker_kinematics``) and the actuation B_q u complete
it. A model's structure (``rod_names``, ``slices``, ``bases_of_rods``, ``free_rods``, the named
stations) is used by the initial guesses of ``ccrlib.solve.guesses``, the shooting reference and the
plots, which therefore need a ChainModel.

Shapes: q (..., n), u (..., n_u), lam (..., n_c), all float64; the leading dimensions are batch
dimensions and broadcast. Units: SI (m, rad, N, N m, J). Every method checks its arguments
(a ValueError naming the argument for a wrong shape, a non-finite entry, a non-real dtype; only
``evaluate`` and ``actuation_force`` can be told not to, with ``check=False``, for the float64
tensors a solver made itself) and handles empty batches.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import torch

__all__ = ["StaticModel", "Evaluation", "DisplacementDrivenContract", "CompiledContract"]


@dataclass
class Evaluation:
    """What :meth:`StaticModel.evaluate` returns, with the batch shape of its arguments.

    Always: ``E_phys`` (..., n), the projected equilibrium P(q) [B_q u + F_g - K q] (eq. 17), and
    ``e`` (..., n_c), the closure error (eq. 13). On request (else None): ``kkt`` (..., n + n_c) the
    KKT residual [K q - B_q u - F_g - A^T lam; e] (eqs. 13, 15); ``lam`` (..., n_c) the least-squares
    reactions; ``A`` (..., n_c, n) the constraint Jacobian (eq. 14); ``kkt_jacobian`` (..., N, N)
    d(kkt)/d[q; lam]; ``input_jacobian`` (..., N, n_u) d(kkt)/du; ``markers`` (..., M, 3) [m].
    """

    E_phys: torch.Tensor
    e: torch.Tensor
    kkt: torch.Tensor | None = None
    lam: torch.Tensor | None = None
    A: torch.Tensor | None = None
    markers: torch.Tensor | None = None
    kkt_jacobian: torch.Tensor | None = None
    input_jacobian: torch.Tensor | None = None

    @property
    def residual(self) -> torch.Tensor:
        """E = [E_phys; e] (eq. 18): (..., n + n_c)."""
        return torch.cat([self.E_phys, self.e], dim=-1)


@runtime_checkable
class StaticModel(Protocol):
    """A static model ``E(q, u) = [E_phys; e] = 0`` of a (closed or open) chain.

    Attributes:
        n: generalised coordinates; n_c: constraint equations (0 for an open chain); n_u: inputs.
        name: the platform's name; description: its description (hashable; it keys the solvers' caches).
        input_names: (n_u,) names, in the order of u; input_ranges: (n_u, 2) [lo, hi] the inputs
            are meant for. marker_names: the marker stations, in the order of ``markers``.
        station_names: every named station (``frame`` accepts each).
    """

    n: int
    n_c: int
    n_u: int
    name: str
    description: Any
    input_names: tuple
    input_ranges: torch.Tensor
    marker_names: tuple
    station_names: tuple

    def check_q(self, q, name: str = "q") -> torch.Tensor:
        """The coordinates as float64 (..., n); ValueError for a wrong shape, a non-real dtype or a non-finite entry."""

    def check_u(self, u, name: str = "u") -> torch.Tensor:
        """The inputs as float64 (..., n_u); ValueError for a wrong shape, a non-real dtype or a non-finite entry."""

    def evaluate(self, q, u, lam=None, *, multipliers: bool = False, constraint_jacobian: bool = False,
                 kkt_jacobian: bool = False, input_jacobian: bool = False, markers: bool = False,
                 check: bool = True) -> Evaluation:
        """The statics at (q, u[, lam]) from one state: an :class:`Evaluation`. ``check=False`` skips
        the argument checks (for float64 tensors a solver made itself)."""

    def residual(self, q, u) -> torch.Tensor:
        """E = [E_phys; e] (eq. 18): (..., n + n_c); ``evaluate(q, u).residual``."""

    def actuation_force(self, q, u, check: bool = True) -> torch.Tensor:
        """B_q(q) u, the input-driven generalised force (eq. 8): (..., n)."""

    def frame(self, q, name: str) -> torch.Tensor:
        """World pose of a named station: (..., 4, 4)."""

    def markers(self, q) -> torch.Tensor:
        """World positions of the marker stations [m]: (..., M, 3)."""

    def marker_kinematics(self, q) -> tuple[torch.Tensor, torch.Tensor]:
        """The markers (..., M, 3) and d(markers)/dq (..., M, 3, n) in one kinematics pass."""


@runtime_checkable
class DisplacementDrivenContract(Protocol):
    """What the solvers use of a platform with displacement-driven tendons
    (:class:`~ccrlib.model.displacement.DisplacementDrivenModel`), besides its kinematics (those of
    :class:`StaticModel`, shared with its tension twin).

    Attributes:
        tension_model: the :class:`StaticModel` of the tension twin; stroke_tendons: (T_d,) names.
        reference_lengths, slack, compliance: (T_d,) [m], [m], [m/N].
        twin_tendon_index, twin_tension_input_index: (T_d,) positions among the twin's tendons and inputs.
    """

    tension_model: Any
    stroke_tendons: tuple
    reference_lengths: torch.Tensor
    slack: torch.Tensor
    compliance: torch.Tensor
    twin_tendon_index: torch.Tensor
    twin_tension_input_index: torch.Tensor

    def strokes(self, u: torch.Tensor) -> torch.Tensor:
        """The stroke tendons' strokes [m]: (..., n_u) -> (..., T_d)."""

    def free_lengths(self, u: torch.Tensor) -> torch.Tensor:
        """Their free lengths [m] (+inf: released): (..., n_u) -> (..., T_d)."""

    def stroke_tendon_lengths(self, q: torch.Tensor) -> torch.Tensor:
        """Their lengths along the deformed rods [m]: (..., n) -> (..., T_d)."""

    def stroke_tendon_geometry(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Their lengths (..., T_d) [m] and generalised forces per unit tension (..., T_d, n)."""

    def tension_inputs(self, u: torch.Tensor, tensions: torch.Tensor) -> torch.Tensor:
        """The twin's inputs for u and the stroke tendons' tensions [N]."""


@runtime_checkable
class CompiledContract(Protocol):
    """What the single-input solvers may use of a model whose statics are compiled
    (:meth:`ccrlib.model.chain.ChainModel.prepare`), an optional extension of :class:`StaticModel`.

    Attributes:
        compiled: None (not prepared), or a :class:`ccrlib.model.compiled.CompiledModel`: the
            model's evaluation and KKT Jacobians of one input as NumPy functions, equal to
            ``evaluate``'s to rounding. A model without the attribute counts as not prepared.
    """

    compiled: Any
