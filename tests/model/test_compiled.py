"""The compiled statics (``ccrlib.model.compiled``, ``ChainModel.prepare``) against the torch path.

The torch model is the reference: the compiled functions must give its residuals, reactions,
constraint Jacobian, markers and their Jacobian, and KKT Jacobians (in [q; lam] and in u) to 1e-12 relative to each
quantity's magnitude, at random states of every shipped platform, and the solvers must find the
same equilibria with them. The CasADi VM evaluates the very expressions the C code is generated
from, so the agreement tests run on it (no compile time); one test builds the C of the smallest
platform and compares it with the VM.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from ccrlib import load_platform, solve_equilibrium
from ccrlib.model import compiled as compiled_module
from ccrlib.model.compiled import compile_model, status

F64 = torch.float64
REL = 1e-12
PLATFORMS = ["paper_ccr", "tdcr_mocap", "tdcr_rao2021"]


def _statics(name):
    m = load_platform(name)
    return getattr(m, "tension_model", m)       # displacement-driven: the solves evaluate the twin


@pytest.fixture(scope="module", params=PLATFORMS)
def pair(request):
    """(torch model, the same description with its compiled statics on CasADi's VM)."""
    reference, prepared = _statics(request.param), _statics(request.param)
    # No size limits: Rao's KKT Jacobians are left to torch by default (too large to pay), but they
    # must agree too.
    prepared.prepare("vm", max_size=10**9, max_jacobian_size=10**9)
    assert prepared.compiled is not None and prepared.compiled.backend == "vm", status(prepared)
    assert prepared.compiled.kkt_fn is not None
    return reference, prepared


def _random_states(model, k=3, seed=0):
    g = torch.Generator().manual_seed(seed)
    lo, hi = model.input_ranges[:, 0], model.input_ranges[:, 1]
    lo = torch.where(torch.isfinite(lo), lo, torch.full_like(lo, -1.0))
    hi = torch.where(torch.isfinite(hi), hi, torch.full_like(hi, 1.0))
    for _ in range(k):
        q = 0.3 * torch.randn(1, model.n, generator=g, dtype=F64)
        lam = torch.randn(1, model.n_c, generator=g, dtype=F64)
        u = lo + (hi - lo) * torch.rand(1, model.n_u, generator=g, dtype=F64)
        yield q, lam, u


def _assert_close(got, ref, what):
    scale = float(ref.abs().max()) if ref.numel() else 0.0
    err = float((got - ref).abs().max()) if ref.numel() else 0.0
    assert err <= REL * scale, f"{what}: |compiled - torch| = {err:.3g}, {REL:g} x magnitude = {REL * scale:.3g}"


def test_every_field_and_jacobian_agrees_with_torch(pair):
    reference, prepared = pair
    for q, lam, u in _random_states(reference):
        kw = dict(constraint_jacobian=True, markers=True, kkt_jacobian=True, input_jacobian=True)
        for args in ((q, u, lam), (q, u)):
            extra = {} if len(args) == 3 else {"multipliers": True}
            ref = reference.evaluate(*args, **kw, **extra)
            got = prepared.evaluate(*args, **kw, **extra)
            for field in ("E_phys", "e", "kkt", "lam", "A", "markers", "kkt_jacobian", "input_jacobian"):
                if getattr(ref, field) is not None:
                    _assert_close(getattr(got, field), getattr(ref, field), f"{reference.name} {field}")
        # The markers and their Jacobian (the inverse statics' kinematics).
        if reference.marker_names:
            for got, ref in zip(prepared.marker_kinematics(q[0]), reference.marker_kinematics(q[0])):
                _assert_close(got, ref, f"{reference.name} marker kinematics")
            _assert_close(prepared.markers(q), reference.markers(q), f"{reference.name} markers")
        # Without Jacobians (the single-input fast path of the solvers), and the residual.
        _assert_close(prepared.evaluate(q, u, lam).kkt, reference.evaluate(q, u, lam).kkt, "kkt (no Jacobian)")
        _assert_close(prepared.residual(q, u), reference.residual(q, u), "residual")


def test_batches_and_autograd_keep_the_torch_path(pair):
    """On CasADi's VM the compiled functions serve single inputs without autograd; batches and
    autograd are torch's, unchanged (generated C serves batches too: the C test below)."""
    reference, prepared = pair
    q, lam, u = next(_random_states(reference, seed=3))
    qb = torch.cat([q, 1.1 * q])
    assert torch.equal(prepared.residual(qb, u.expand(2, -1)), reference.residual(qb, u.expand(2, -1)))
    qg = q.clone().requires_grad_(True)
    prepared.residual(qg, u).sum().backward()
    qr = q.clone().requires_grad_(True)
    reference.residual(qr, u).sum().backward()
    assert torch.equal(qg.grad, qr.grad)


def test_solves_find_the_torch_equilibria():
    """Single (cold and warm) and batched solves of the paper's platform on its generated C (the
    machine's cache, as a user's ``prepare()``; the VM where there is no compiler)."""
    reference, prepared = _statics("paper_ccr"), _statics("paper_ccr")
    assert prepared.prepare().startswith("compiled")
    U = torch.tensor([[2.0, 1.0, 3.0, 0.5], [0.0, 4.0, 0.0, 2.0], [-5.0, 4.9, -4.0, 3.0]], dtype=F64)
    for u in U:
        a, b = solve_equilibrium(reference, u), solve_equilibrium(prepared, u)
        assert bool(a.converged) and bool(b.converged)
        assert float((a.q - b.q).abs().max()) <= 1e-9 * float(a.q.abs().max())
        v = u + 0.01
        a, b = solve_equilibrium(reference, v, q0=a), solve_equilibrium(prepared, v, q0=b)
        assert bool(a.converged) and bool(b.converged) and b.q.shape == a.q.shape
        assert float((a.q - b.q).abs().max()) <= 1e-9 * float(a.q.abs().max())
    a, b = solve_equilibrium(reference, U), solve_equilibrium(prepared, U)
    assert bool(a.converged.all()) and bool(b.converged.all())
    assert float((a.q - b.q).abs().max()) <= 1e-9 * float(a.q.abs().max())


def test_the_c_build_agrees_with_the_vm_and_is_cached(tmp_path, monkeypatch):
    monkeypatch.setenv("CCRLIB_NATIVE_CACHE", str(tmp_path))
    if compiled_module.find_compiler()[0] is None:
        pytest.skip("no C compiler on this machine")
    model = _statics("tdcr_mocap")
    c = compile_model(model, "c")
    vm = compile_model(model, "vm")
    assert c.backend == "c" and vm.backend == "vm"
    for q, lam, u in _random_states(model, seed=5):
        args = (q[0].numpy(), u[0].numpy(), lam[0].numpy())
        a, b = c.evaluation(*args), vm.evaluation(*args)
        assert np.abs(a - b).max() <= REL * np.abs(b).max()
        for x, y in zip(c.kkt(args[0], args[2], args[1]), vm.kkt(args[0], args[2], args[1])):
            assert np.abs(x - y).max() <= REL * max(np.abs(y).max(), 1e-300)
    # Batches: the library's loop over rows gives each row's single evaluation, and torch's values.
    rows = list(_random_states(model, k=4, seed=6))
    q, lam, u = (torch.cat(x) for x in zip(*rows))
    args = (q.numpy(), u.numpy(), lam.numpy())
    batch = c.evaluation_batch(*args)
    assert np.array_equal(batch, np.stack([c.evaluation(*(a[i] for a in args)) for i in range(len(q))]))
    F, J, Ju = c.kkt_batch(args[0], args[2], args[1])
    for i in range(len(q)):
        for x, y in zip((F[i], J[i], Ju[i]), c.kkt(args[0][i], args[2][i], args[1][i])):
            assert np.array_equal(x, y)
    reference = _statics("tdcr_mocap")
    model.compiled = c
    for kw in ({}, {"kkt_jacobian": True, "input_jacobian": True}):
        got, ref = model.evaluate(q, u, lam, **kw), reference.evaluate(q, u, lam, **kw)
        for field in ("E_phys", "e", "kkt", "kkt_jacobian", "input_jacobian"):
            if getattr(ref, field) is not None:
                _assert_close(getattr(got, field), getattr(ref, field), f"batch {field}")
    sources = sorted((tmp_path / "exact").glob("*.c"))
    stamps = [p.stat().st_mtime_ns for p in sources]
    again = compile_model(model, "c")        # from the cache: nothing is generated again
    assert again.backend == "c" and [p.stat().st_mtime_ns for p in sources] == stamps
    assert "generated C" in status(model)


def test_a_large_description_keeps_torch_jacobians():
    """Above max_jacobian_size the evaluation is compiled and the KKT Jacobians stay torch's."""
    reference, model = _statics("tdcr_mocap"), _statics("tdcr_mocap")
    line = model.prepare("vm", max_jacobian_size=10)
    assert model.compiled is not None and model.compiled.kkt_fn is None and "stay torch's" in line
    q, lam, u = next(_random_states(model, seed=8))
    got = model.evaluate(q, u, lam, kkt_jacobian=True)
    ref = reference.evaluate(q, u, lam, kkt_jacobian=True)
    _assert_close(got.kkt_jacobian, ref.kkt_jacobian, "torch Jacobian")
    _assert_close(got.kkt, ref.kkt, "kkt")
    sol = solve_equilibrium(model, torch.tensor([1.0, 0.0, 2.0], dtype=F64))
    assert bool(sol.converged)


def test_a_description_too_large_is_declined_with_the_reason():
    model = _statics("tdcr_mocap")
    assert compile_model(model, "vm", max_size=10) is None
    line = model.prepare("vm", max_size=10)
    assert model.compiled is None and "not compiled" in line and "scalar operations" in line and "torch" in line
    q = torch.zeros(model.n, dtype=F64)
    assert model.residual(q, torch.zeros(model.n_u, dtype=F64)).shape == (model.n + model.n_c,)


def test_bad_backend_is_an_error():
    with pytest.raises(ValueError, match="backend"):
        compile_model(_statics("tdcr_mocap"), "gpu")
