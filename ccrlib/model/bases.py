"""Strain bases of the GVS parameterisation, ``xi(X) = B_xi(X) q + xi*`` (paper, eq. 3).

Convention (the platform's, chosen as SoRoSim's so that q means the same as there): for each active
strain component, in the order (torsion, bend-y, bend-z, elongation, shear-y, shear-z), the columns
hold the Legendre polynomials ``P_j(2 X / L - 1)`` for j = 0..order, ascending. Angular rows are
scaled by 1/L, so the angular coordinates are dimensionless (L times a curvature coefficient); linear
rows are not scaled.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

__all__ = ["STRAIN_COMPONENTS", "StrainBasis", "legendre", "bending_basis"]

STRAIN_COMPONENTS = ("torsion", "bend_y", "bend_z", "elongation", "shear_y", "shear_z")


def legendre(x: torch.Tensor, order: int) -> torch.Tensor:
    """Legendre polynomials P_0..P_order at x in [-1, 1] by Bonnet's recursion. (...,) -> (..., order+1)."""
    p = [torch.ones_like(x)]
    if order >= 1:
        p.append(x)
    for j in range(1, order):
        p.append(((2 * j + 1) * x * p[j] - j * p[j - 1]) / (j + 1))
    return torch.stack(p, dim=-1)


@dataclass(frozen=True)
class StrainBasis:
    """Which strain components of a rod are active, and their Legendre order.

    Attributes:
        orders: six entries, one per strain component (STRAIN_COMPONENTS order); ``None`` holds that
            component at its reference value, an integer k >= 0 expands it on P_0..P_k.
        length: rod length L [m], for the 1/L scaling of the angular rows.
    """

    orders: tuple[int | None, ...]
    length: float

    def __post_init__(self):
        if len(self.orders) != 6:
            raise ValueError(f"orders must have 6 entries (one per strain component), got {self.orders}")
        for o in self.orders:
            if o is not None and (int(o) != o or o < 0):
                raise ValueError(f"each order must be None or an integer >= 0, got {self.orders}")
        if not self.length > 0:
            raise ValueError(f"length must be positive, got {self.length}")

    @property
    def columns(self) -> list[tuple[str, int]]:
        """(component name, Legendre order) of every column, in column order."""
        return [(STRAIN_COMPONENTS[i], j) for i, o in enumerate(self.orders) if o is not None
                for j in range(o + 1)]

    @property
    def n(self) -> int:
        """Number of generalised coordinates of this rod."""
        return len(self.columns)

    def column(self, component: str, order: int = 0) -> int:
        """Index of the column of ``component`` at Legendre ``order``."""
        return self.columns.index((component, order))

    def __call__(self, xbar: torch.Tensor) -> torch.Tensor:
        """Basis matrix at normalised stations ``xbar = X / L``. (S,) -> (S, 6, n)."""
        xbar = torch.as_tensor(xbar, dtype=torch.float64)
        out = torch.zeros(*xbar.shape, 6, self.n, dtype=torch.float64)
        col = 0
        for i, o in enumerate(self.orders):
            if o is None:
                continue
            scale = 1.0 / self.length if i < 3 else 1.0
            out[..., i, col:col + o + 1] = scale * legendre(2 * xbar - 1, o)
            col += o + 1
        return out


def bending_basis(length: float, order: int, torsion: bool = False) -> StrainBasis:
    """Bending about local y and z, each on P_0..P_order; torsion on the same order if asked."""
    return StrainBasis((order if torsion else None, order, order, None, None, None), length)
