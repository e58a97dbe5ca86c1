"""The compiled network kernel (``ccrlib.native``): its results against NumPy, its build cache,
that loading it leaves the process's floating point alone, and its fallbacks.

References: the network written out in NumPy, layer by layer; IEEE subnormal arithmetic.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ccrlib import native

needs_compiler = pytest.mark.skipif(native._compiler() is None, reason="no C compiler on this machine")


def _numpy_network(ws, bs, activation, x):
    h = x
    for w, b in zip(ws[:-1], bs[:-1]):
        a = w @ h + b
        h = 1.0 / (1.0 + np.exp(-a)) if activation == "expit" else np.maximum(a, 0.0)
    return ws[-1] @ h + bs[-1]


@pytest.fixture
def fresh_state(monkeypatch, tmp_path):
    """A process state with no kernel loaded yet and an empty build cache of its own."""
    monkeypatch.setattr(native, "_state", {})
    monkeypatch.setenv("CCRLIB_NATIVE_CACHE", str(tmp_path / "cache"))
    return tmp_path / "cache"


@needs_compiler
@pytest.mark.parametrize("activation", ["expit", "relu"])
@pytest.mark.parametrize("sizes", [(4, 128, 128, 128, 128, 16), (1, 33, 7, 1), (5, 8), (2, 64, 40, 3)])
def test_compiled_network_equals_numpy(activation, sizes):
    lib = native.network_kernel()
    assert lib is not None, native.kernel_status()
    rng = np.random.default_rng(sum(sizes))
    ws = [rng.normal(size=(o, i)) / np.sqrt(i) * 3 for i, o in zip(sizes[:-1], sizes[1:])]
    bs = [rng.normal(size=o) for o in sizes[1:]]
    net = native.CompiledNetwork(lib, ws, bs, activation)
    for x in rng.normal(scale=2.0, size=(6, sizes[0])):
        net.input[...] = x
        net.run()
        np.testing.assert_allclose(net.output, _numpy_network(ws, bs, activation, x), rtol=1e-13, atol=1e-13)


@needs_compiler
def test_compiled_network_rejects_layers_that_do_not_chain_and_non_finite_weights():
    lib = native.network_kernel()
    w1, w2 = np.ones((3, 2)), np.ones((2, 3))
    with pytest.raises(ValueError, match="chain"):
        native.CompiledNetwork(lib, [w1, np.ones((2, 4))], [np.ones(3), np.ones(2)], "expit")
    with pytest.raises(ValueError, match="chain"):
        native.CompiledNetwork(lib, [w1, w2], [np.ones(2), np.ones(2)], "expit")
    with pytest.raises(ValueError, match="finite"):
        native.CompiledNetwork(lib, [w1, w2 * np.nan], [np.ones(3), np.ones(2)], "expit")
    with pytest.raises(ValueError, match="activation"):
        native.CompiledNetwork(lib, [w1, w2], [np.ones(3), np.ones(2)], "tanh")


@needs_compiler
def test_loading_the_kernel_keeps_subnormal_numbers():
    # A -ffast-math shared library linked by GCC < 13 would switch the process to flush-to-zero
    # on load; in a fresh interpreter, subnormal arithmetic must survive the kernel's loading.
    code = ("import numpy as np; from ccrlib import native; assert native.network_kernel() is not None;"
            "t = np.float64(2.0 ** -1060); print(repr(float(t * np.float64(0.5))), repr(float(t + t)))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         cwd=Path(__file__).resolve().parents[1]).stdout.split()
    assert float(out[0]) == 2.0 ** -1061 and float(out[1]) == 2.0 ** -1059


@needs_compiler
def test_build_is_cached_and_reused(fresh_state):
    assert native.network_kernel() is not None
    built = sorted(fresh_state.glob("mlp_kernel-*.so"))
    assert len(built) == 1 and str(built[0]) in native.kernel_status()
    assert not [p for p in fresh_state.iterdir() if p not in built]      # no temporary left behind
    stamp = built[0].stat().st_mtime_ns
    native._state.clear()
    assert native.network_kernel() is not None
    assert sorted(fresh_state.glob("mlp_kernel-*.so")) == built and built[0].stat().st_mtime_ns == stamp


def test_disabled_by_environment(fresh_state, monkeypatch):
    from ccrlib.networks import NetworkConfig, ShapeNetwork, fast_predictor
    import torch

    monkeypatch.setenv("CCRLIB_NATIVE", "0")
    assert native.network_kernel() is None and "CCRLIB_NATIVE=0" in native.kernel_status()
    net = ShapeNetwork(NetworkConfig(), torch.zeros(4) - 5, torch.zeros(4) + 5, torch.zeros(16), torch.ones(16))
    assert fast_predictor(net).backend == "numpy"
    with pytest.raises(RuntimeError, match="CCRLIB_NATIVE=0"):
        fast_predictor(net, "c")


def test_a_failing_compiler_falls_back_to_numpy(fresh_state, monkeypatch, tmp_path):
    broken = tmp_path / "broken-cc"
    broken.write_text("#!/bin/sh\necho 'broken-cc: cannot compile' >&2\nexit 1\n")
    broken.chmod(0o755)
    monkeypatch.setenv("CC", str(broken))
    assert native.network_kernel() is None
    status = native.kernel_status()
    assert "could not be built" in status and "cannot compile" in status and "NumPy" in status
    assert not list(fresh_state.glob("*.so"))


def test_no_compiler_falls_back_to_numpy(fresh_state, monkeypatch):
    monkeypatch.setattr(native, "_compiler", lambda: None)
    assert native.network_kernel() is None and "no C compiler" in native.kernel_status()
