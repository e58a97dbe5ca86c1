"""ccrlib: GVS statics of a two-arm co-manipulative continuum robot, its solvers and its PINNs.

The public face (shared/design/study.md)::

    from ccrlib import make_platform, solve_equilibrium
    model = make_platform()            # the paper's 16-coordinate model of the platform
    model.residual(q, u)               # [E_phys; e], eq. (18)
    model.markers(q)                   # (..., 8, 3) marker positions [m]
    sol = solve_equilibrium(model, u)  # batched equilibrium solve
"""

from .platform import PlatformParameters, make_platform
from .solvers import EquilibriumSolution, arch_guess, solve_equilibrium

__all__ = ["PlatformParameters", "make_platform", "solve_equilibrium", "EquilibriumSolution", "arch_guess"]
