"""Platforms whose tendons are driven by displacement: the inputs are strokes, the tensions unknowns.

A motor that holds a tendon's position commands how far the tendon is pulled in (a stroke), not
its tension. For such a tendon (``drive = "displacement"`` in the description) the free length is

    l_free = l_ref - s * u_k + slack,      l_ref = X1 - X0 (its length along the straight rod),

with u_k its input [m] and s its sign (a tendon with a ``release_slack`` is let out at a stroke of
zero, to l_ref + release_slack, or without limit), and the equilibrium has one more unknown per tendon, its
tension tau >= 0, with the complementarity condition

    taut:  l(q) = l_free + tau / k, tau >= 0;      slack:  l(q) < l_free, tau = 0,

k the tendon's stiffness (infinite by default: inextensible), l(q) its length along the deformed rod
(:meth:`ccrlib.model.chain.ChainModel.tendon_lengths`).
Everything else is the tension-driven platform's: :class:`DisplacementDrivenModel` wraps the
*tension twin* (:meth:`~ccrlib.model.description.PlatformDescription.tension_twin`: each such tendon
pulled by a tension input of its own) and shares its kinematics; the equilibria come from
:func:`ccrlib.solve.displacement.solve_displacement` (which :func:`ccrlib.solve_equilibrium` calls
for these models). Quantities that need the tensions (the residual of eq. 18, the actuation) are
the twin's, at the tensions of a solution: ``model.tension_model.residual(sol.q, model.tension_inputs(u,
sol.tensions))``.
"""

from __future__ import annotations

import torch

from .chain import ChainModel
from .description import PlatformDescription
from .shapes import broadcast_shapes

__all__ = ["DisplacementDrivenModel"]

_F64 = torch.float64

# What the wrapper shares with its tension twin: everything that depends on q alone.
_KINEMATICS = frozenset({
    "n", "n_c", "rod_names", "station_names", "marker_names", "tendon_names", "stack", "tips", "free_rods",
    "markers", "marker_kinematics", "marker_jacobian", "marker_positions", "kinematic_structure", "state",
    "state_block", "frame", "poses", "closure_error", "constraint_jacobian", "check_q", "tendon_lengths",
    "tendon_geometry", "station_jacobian", "station_index", "elastic_energy", "gravitational_potential",
    "local_coordinates", "gravity_vector", "jacobian_at", "check_lam", "batch_shape",
})


class DisplacementDrivenModel:
    """The model of a platform with displacement-driven tendons (see the module docstring).

    Attributes:
        description: the platform's description; ``name``, ``input_names``, ``n_u``,
            ``input_ranges`` (n_u, 2) [the inputs' units, m for strokes] are its.
        tension_model: the :class:`ChainModel` of its tension twin.
        stroke_tendons: names of the displacement-driven tendons (their tensions are the unknowns,
            in this order in :attr:`EquilibriumSolution.tensions`).
        reference_lengths: (T_d,) [m] l_ref; ``slack`` (T_d,) [m]; ``compliance`` (T_d,) [m/N] 1 / k.
        twin_tendon_index: (T_d,) where they are among the twin's tendons; twin_tension_input_index:
            (T_d,) where their tensions are among the twin's inputs.

    The kinematics (``markers``, ``state``, ``frame``, ``tendon_lengths``, ...) are the twin's; asking
    for something that needs the tensions raises an AttributeError saying so.
    """

    def __init__(self, description: PlatformDescription, params=None):
        disp = description.displacement_tendons
        if not disp:
            raise ValueError(f"platform {description.name!r} has no displacement-driven tendon: use ChainModel")
        self.description = description
        self.params = params
        self.name = description.name
        self.tension_model = ChainModel(description.tension_twin())
        self.input_names = description.input_names
        self.n_u = len(self.input_names)
        self.input_ranges = torch.tensor([i.range for i in description.inputs], dtype=_F64).reshape(self.n_u, 2)
        twin = self.tension_model
        self.stroke_tendons = tuple(t.name for t in disp)
        self._stroke_input = torch.tensor([self.input_names.index(t.input) for t in disp], dtype=torch.long)
        self._stroke_sign = torch.tensor([t.sign for t in disp], dtype=_F64)
        self.slack = torch.tensor([t.slack for t in disp], dtype=_F64)
        self.released = torch.tensor([t.release_slack is not None for t in disp], dtype=torch.bool)
        self.release_slack = torch.tensor([t.release_slack if t.release_slack is not None else 0.0 for t in disp],
                                          dtype=_F64)
        self.reference_lengths = torch.tensor([t.span[1] - t.span[0] for t in disp], dtype=_F64)
        self.compliance = torch.tensor([1.0 / t.stiffness for t in disp], dtype=_F64)     # [m/N], 0: inextensible
        # Where each displacement tendon sits in the twin's tendons, and its tension in the twin's inputs.
        self.twin_tendon_index = torch.tensor([twin.tendon_names.index(t.name) for t in disp], dtype=torch.long)
        self.twin_tension_input_index = torch.tensor([twin.input_names.index(f"{t.name}_tension") for t in disp],
                                                dtype=torch.long)
        # The other inputs (tension-driven tendons, point loads) pass through unchanged.
        self._pass = [(self.input_names.index(n), twin.input_names.index(n)) for n in twin.input_names
                      if n in self.input_names]

    def __repr__(self) -> str:
        return (f"DisplacementDrivenModel({self.name!r}, n={self.n}, n_c={self.n_c}, n_u={self.n_u}, "
                f"stroke tendons={list(self.stroke_tendons)})")

    def prepare(self, backend: str = "auto", max_size: int | None = None, max_jacobian_size: int | None = None) -> str:
        """Compile the tension twin's statics (:meth:`ChainModel.prepare`): every solve of this model
        evaluates the twin."""
        return self.tension_model.prepare(backend, max_size, max_jacobian_size)

    def __getattr__(self, name: str):
        if name in _KINEMATICS:
            return getattr(self.__dict__["tension_model"], name)
        raise AttributeError(
            f"{type(self).__name__} has no {name!r}: with displacement-driven tendons, what depends on the "
            "tendons' tensions belongs to the tension twin at a solution's tensions (model.tension_model, "
            "with model.tension_inputs(u, sol.tensions))")

    # -- inputs ----------------------------------------------------------------------------------
    def check_u(self, u, name: str = "u") -> torch.Tensor:
        """The inputs as a float64 tensor (..., n_u) (strokes in m); a ValueError for a wrong shape, NaN or inf."""
        return ChainModel._checked(u, self.n_u, name, f" (inputs {list(self.input_names)})")

    def strokes(self, u: torch.Tensor) -> torch.Tensor:
        """The displacement-driven tendons' strokes s * u_k [m]: (..., n_u) -> (..., T_d)."""
        return u[..., self._stroke_input] * self._stroke_sign

    def free_lengths(self, u: torch.Tensor) -> torch.Tensor:
        """l_free = l_ref - stroke + slack [m] of the displacement-driven tendons; for one with a
        ``release_slack`` at a stroke <= 0, l_ref + release_slack (+inf: fully released):
        (..., n_u) -> (..., T_d)."""
        d = self.strokes(u)
        free = self.reference_lengths - d + self.slack
        return torch.where(self.released & (d <= 0), self.reference_lengths + self.release_slack, free)

    def stroke_tendon_lengths(self, q: torch.Tensor) -> torch.Tensor:
        """l(q) [m] of the displacement-driven tendons along the deformed rods: (..., n) -> (..., T_d)."""
        return self.tension_model.tendon_lengths(q)[..., self.twin_tendon_index]

    def stroke_tendon_geometry(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Lengths l(q) (..., T_d) [m] of the displacement-driven tendons and their generalised forces
        per unit tension b (..., T_d, n) (dl/dq = -b^T): (..., n) -> both."""
        lengths, b = self.tension_model.tendon_geometry(q)
        return lengths[..., self.twin_tendon_index], b[..., self.twin_tendon_index, :]

    def tension_inputs(self, u: torch.Tensor, tensions: torch.Tensor) -> torch.Tensor:
        """The tension twin's inputs for inputs u (..., n_u) and the displacement-driven tendons'
        tensions (..., T_d) [N]: (..., n_u of the twin)."""
        batch = broadcast_shapes(u.shape[:-1], tensions.shape[:-1])
        out = torch.zeros(*batch, self.tension_model.n_u, dtype=_F64)
        for k, j in self._pass:
            out[..., j] = u[..., k]
        out[..., self.twin_tension_input_index] = tensions
        return out
