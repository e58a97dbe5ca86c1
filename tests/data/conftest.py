"""Fixtures shared by the tests of ccrlib.data: the paper's platform and its equilibria on a small
experimental grid (helpers.SMALL_LEVELS)."""

import pytest

from ccrlib import make_platform, solve_equilibrium
from ccrlib.data.recording import experimental_inputs
from helpers import SMALL_LEVELS


@pytest.fixture(scope="module")
def nominal():
    return make_platform()


@pytest.fixture(scope="module")
def solved(nominal):
    grid = experimental_inputs(SMALL_LEVELS)
    sol = solve_equilibrium(nominal, grid, warn=False)
    assert bool(sol.converged.all())
    return grid, sol
