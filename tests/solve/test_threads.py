"""The thread policy of solves (``ccrlib.solve.threads``): one thread for one input, torch's setting
for a batch, the previous setting restored, and overrides that are checked."""

from __future__ import annotations

import pytest
import torch

from ccrlib import make_platform, solve_equilibrium
from ccrlib.solve import threads


@pytest.fixture(autouse=True)
def _default_policy(monkeypatch: pytest.MonkeyPatch):
    monkeypatch.delenv("CCR_SINGLE_INPUT_THREADS", raising=False)
    threads.set_single_input_threads(None)
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    yield
    threads.set_single_input_threads(None)
    torch.set_num_threads(before)


def test_one_input_runs_on_one_thread_and_the_setting_comes_back() -> None:
    seen = []
    with threads.threads_for(1):
        seen.append(torch.get_num_threads())
    with threads.threads_for(8):
        seen.append(torch.get_num_threads())
    assert seen == [1, 2] and torch.get_num_threads() == 2
    with pytest.raises(RuntimeError), threads.threads_for(1):
        raise RuntimeError("inside")
    assert torch.get_num_threads() == 2


def test_overrides(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("CCR_SINGLE_INPUT_THREADS", "0")
    with threads.threads_for(1):
        assert torch.get_num_threads() == 2          # 0: torch's setting
    threads.set_single_input_threads(2)
    assert threads.single_input_threads() == 2
    threads.set_single_input_threads(None)
    monkeypatch.setenv("CCR_SINGLE_INPUT_THREADS", "two")
    with pytest.raises(ValueError, match="CCR_SINGLE_INPUT_THREADS"):
        threads.single_input_threads()
    for bad in (-1, 1.5, True):
        with pytest.raises(ValueError):
            threads.set_single_input_threads(bad)


def test_a_single_solve_gives_the_same_equilibrium_on_one_thread_and_restores_the_setting() -> None:
    model = make_platform()
    u = torch.tensor([1.0, -2.0, 3.0, 0.5], dtype=torch.float64)
    one = solve_equilibrium(model, u)
    assert torch.get_num_threads() == 2
    threads.set_single_input_threads(0)
    both = solve_equilibrium(model, u)
    scale = float(one.q.abs().max())
    assert bool(one.converged) and float((one.q - both.q).abs().max()) <= 1e-10 * scale
