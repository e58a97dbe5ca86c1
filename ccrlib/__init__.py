"""ccrlib: GVS statics of a two-arm co-manipulative continuum robot, its solvers and its PINNs.

The public face::

    from ccrlib import make_platform, solve_equilibrium
    model = make_platform()            # the paper's 16-coordinate model of the platform
    model.residual(q, u)               # [E_phys; e], eq. (18)
    model.markers(q)                   # (..., 8, 3) marker positions [m]
    sol = solve_equilibrium(model, u)  # batched equilibrium solve
    base = solve_lm_baseline(model, u) # the paper's LM solver
    net = load_model("results/models/pinn_full.pt"); net.predict(u)
"""

from .learn.networks import load_model
from .model.platform import PlatformParameters, make_platform
from .solve.equilibrium import EquilibriumSolution, arch_guess, solve_equilibrium, solve_lm_baseline

__all__ = ["PlatformParameters", "make_platform", "solve_equilibrium", "EquilibriumSolution", "arch_guess",
           "solve_lm_baseline", "load_model"]
