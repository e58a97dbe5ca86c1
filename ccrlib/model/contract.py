"""The model contract: what solvers, trainers and plots may use of a static model, written down once.

:class:`~ccrlib.model.chain.ChainModel` implements it for every platform description. The solvers'
iterations, the training losses and Sec. V's transfer use nothing else of a model; a model's
structure (``rod_names``, ``slices``, ``bases_of_rods``, ``free_rods``, ``closure_error``, the named
stations) is also used by the initial guesses of ``ccrlib.solve.guesses`` and by the plots, which
therefore need a ChainModel. Shapes: q (..., n), u (..., n_u), lam (..., n_c), all float64; the
leading dimensions are batch dimensions and broadcast. Units: SI (m, rad, N, N m, J).

Two kinds of method:

* checked methods take anything tensor-like, check shapes and finiteness (a ValueError naming the
  argument) and handle empty batches;
* ``*_block`` kernels (and ``project``, ``traced``) take float64 tensors already checked with
  ``check_q`` / ``check_u`` and of one common batch shape, and check nothing: they are what inner
  loops call. They are differentiable with autograd, except ``traced``.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import torch

__all__ = ["StaticModel", "DisplacementDrivenContract"]


@runtime_checkable
class StaticModel(Protocol):
    """A static model ``E(q, u) = [E_phys; e] = 0`` of a (closed or open) chain.

    Attributes:
        n: generalised coordinates; n_c: constraint equations (0 for an open chain); n_u: inputs.
        input_names: (n_u,) names, in the order of u; input_ranges: (n_u, 2) [lo, hi] the inputs
            are meant for. marker_names: the marker stations, in the order of ``markers``.
        station_names: every named station (``frame`` accepts each).
        description: the platform description (hashable; it keys the solvers' caches).
        batch_block: samples per block of ``residual_batched``. name: the platform's name.
        fast_single_input: whether one input at a time runs through ``traced``.
    """

    n: int
    n_c: int
    n_u: int
    name: str
    input_names: tuple
    input_ranges: torch.Tensor
    marker_names: tuple
    station_names: tuple
    description: Any
    batch_block: int
    fast_single_input: bool

    # -- checked -----------------------------------------------------------------------------
    def check_q(self, q, name: str = "q") -> torch.Tensor:
        """Q as float64 (..., n); ValueError for a wrong shape or a non-finite entry."""

    def check_u(self, u, name: str = "u") -> torch.Tensor:
        """U as float64 (..., n_u); ValueError for a wrong shape or a non-finite entry."""

    def residual(self, q, u) -> torch.Tensor:
        """E = [E_phys; e] (eq. 18): (..., n + n_c)."""

    def kkt_residual(self, q, lam, u) -> torch.Tensor:
        """[K q - B_q u - F_g - A^T lam; e] (eqs. 13, 15): (..., n + n_c)."""

    def state(self, q, jacobian: bool = True):
        """Poses, Jacobian increments, closure error e (..., n_c) and constraint Jacobian A (..., n_c, n)."""

    def frame(self, q, name: str) -> torch.Tensor:
        """World pose of a named station: (..., 4, 4)."""

    def markers(self, q) -> torch.Tensor:
        """World positions of the marker stations [m]: (..., M, 3)."""

    def marker_jacobian(self, q) -> torch.Tensor:
        """d(markers)/dq in the world frame: (..., M, 3, n)."""

    def kinematic_structure(self) -> dict:
        """The forward kinematics as plain data (bases, strain bases, stations), for ports of it."""

    def marker_kinematics(self, q) -> tuple[torch.Tensor, torch.Tensor]:
        """The markers (..., M, 3) and d(markers)/dq (..., M, 3, n) in one kinematics pass."""

    def actuation_force(self, q, u) -> torch.Tensor:
        """B_q(q) u, the input-driven generalised force: (..., n)."""

    # -- kernels (checked inputs, one batch shape) ---------------------------------------------
    def state_block(self, q: torch.Tensor, jacobian: bool = True, closure: bool = True):
        """``state`` without checks; ``closure=False`` leaves out the connections' e and A."""

    def force_block(self, st, u: torch.Tensor) -> torch.Tensor:
        """F = B_q u + F_g - K q (eq. 10) at a state: (..., n)."""

    def actuation_block(self, q: torch.Tensor, u: torch.Tensor, st=None) -> torch.Tensor:
        """B_q(q) u without checks: (..., n)."""

    def project(self, A: torch.Tensor, f: torch.Tensor) -> torch.Tensor:
        """P f = f - A^T (A A^T)^-1 A f (eq. 16): (..., n)."""

    def residual_block(self, q: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """E of one block: (..., n + n_c)."""

    def residual_batched(self, q: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """E in blocks of ``batch_block`` samples: (..., n + n_c)."""

    def kkt_block(self, q: torch.Tensor, lam: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """The KKT residual: (..., n + n_c)."""

    def marker_positions(self, st) -> torch.Tensor:
        """Marker positions from a state: (..., M, 3)."""

    def traced(self, key: str, fn, *args) -> torch.Tensor:
        """``fn(*args)`` through a cached TorchScript trace (one input at a time, no autograd)."""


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

    def tension_inputs(self, u: torch.Tensor, tensions: torch.Tensor) -> torch.Tensor:
        """The twin's inputs for u and the stroke tendons' tensions [N]."""
