"""The compiled single-input network kernel (``mlp_kernel.c``), built on first use.

One PINN prediction is five small matrix-vector products and four activations. In NumPy each of
those nine calls has a fixed cost of about a microsecond besides its arithmetic, which put the
single prediction at about 24 us on the study machine; the C kernel does the whole pass in one
``ctypes`` call (``benchmarks/network_speed.py`` prints both). It is an optional speed-up of
:class:`ccrlib.learn.networks.FastPredictor`, never a requirement:

* **Build.** The source is compiled with the C compiler found as ``$CC``, ``cc``, ``gcc`` or
  ``clang`` (on this project's machines, Debian's gcc 12), ``-O3 -ffast-math`` and, where
  accepted, ``-march=native -mprefer-vector-width=256``; then it is linked as a shared library
  in a separate step *without* ``-ffast-math``. GCC before 13 links ``crtfastmath.o`` into a
  ``-ffast-math`` shared library, and its constructor switches the whole Python process to
  flushing subnormal numbers to zero (seen here: after loading such a one-step build, NumPy
  gave 2^-1060 * 0.5 = 0; ``tests/test_native.py`` checks that ours does not).
* **Cache.** The library is written to ``$CCRLIB_NATIVE_CACHE``, else ``$XDG_CACHE_HOME/ccrlib``,
  else ``~/.cache/ccrlib`` (where none of these can be created: a private temporary folder,
  for this process only), under a name keyed by the source, the compile and link commands, the
  compiler's version and the CPU's flags line (``-march=native`` code is only valid on that
  CPU; a home folder shared by machines whose CPUs report the same flags but differ otherwise
  is not told apart). Beside each library a ``.sha256`` file holds its size and SHA-256 digest,
  written after the library; a cached library is loaded only when both agree, and is rebuilt
  otherwise (a library cut short by a full disk or a crash would else be mapped as it is, and
  the process killed by SIGBUS on touching its missing pages). Each write is atomic (a
  temporary file in the cache folder, flushed to disk with ``fsync``, then ``os.replace``), so
  parallel test workers may build at once. Old builds are not evicted: :func:`clear_cache`
  removes them.
* **Check.** After loading, the kernel is compared with NumPy on small random networks of both
  activations; a NaN or a mismatch above 1e-12 rejects it. A cached library that fails to load
  or to pass is deleted, and the next, more portable flags are tried.
* **Fallback.** With ``CCRLIB_NATIVE=0``, without a compiler, or when every build fails,
  :func:`network_kernel` returns None and :func:`kernel_status` says why; the predictor then
  evaluates the same function in NumPy.
"""

from __future__ import annotations

import ctypes
import functools
import os
import shlex
import subprocess
from pathlib import Path

import numpy as np

from ..builds import build_library, cache_dir, compiler_version, find_compiler, remove_library

__all__ = ["CompiledNetwork", "network_kernel", "kernel_status", "forget_kernel", "clear_cache", "find_compiler",
           "SOURCE", "ARCH_FLAGS"]

SOURCE = Path(__file__).with_name("mlp_kernel.c")
_COMPILE_FLAGS = ("-O3", "-ffast-math", "-fPIC", "-std=c99")
_LINK_FLAGS = ("-shared",)
_LIBS = ("-lm",)
_CACHE_VERSION = b"2"      # bump when the build procedure changes in a way the key does not see
#: The architecture flags tried in order until a build compiles and passes its self-check.
#: 256-bit vectors: 14.1 against 15.3 us per prediction with GCC's 128-bit default for this CPU
#: (AMD EPYC, znver1), benchmarks/network_speed.py; the last entry is portable.
ARCH_FLAGS = (("-march=native", "-mprefer-vector-width=256"), ("-march=native",), ())
_ACTIVATIONS = {"expit": 0, "relu": 1}

_state: dict = {}   # once per process: "lib" (ctypes.CDLL or None), "status" (str)


class _Network(ctypes.Structure):
    """``ccr_network`` of mlp_kernel.c (native alignment on both sides)."""

    _fields_ = [("n_layers", ctypes.c_int32), ("activation", ctypes.c_int32),
                ("sizes", ctypes.c_void_p), ("params", ctypes.c_void_p), ("input", ctypes.c_void_p),
                ("work", ctypes.c_void_p), ("output", ctypes.c_void_p)]


class CompiledNetwork:
    """A fully connected network y = W_L act(... act(W_1 x + b_1) ...) + b_L for one input.

    weights: (n_out, n_in) float64 matrices, biases: (n_out,) vectors, one of each per layer;
    activation: "expit" or "relu" (hidden layers; the last layer is linear). Write the input
    into ``input[...]`` (n_in,), call :meth:`run`, read ``output`` (n_out,). The buffers are
    reused, so one instance must not be shared between threads. A non-finite input, or a NaN
    pre-activation, gives NaN outputs.
    """

    def __init__(self, lib: ctypes.CDLL, weights, biases, activation: str):
        if activation not in _ACTIVATIONS:
            raise ValueError(f"activation must be one of {sorted(_ACTIVATIONS)}, got {activation!r}")
        weights = [np.asarray(w, dtype=np.float64) for w in weights]
        biases = [np.asarray(b, dtype=np.float64) for b in biases]
        if len(weights) != len(biases) or not weights:
            raise ValueError("need one bias per weight matrix, and at least one layer")
        if weights[0].ndim != 2:
            raise ValueError(f"weights must be matrices (n_out, n_in), got shape {weights[0].shape}")
        sizes = [int(weights[0].shape[1])]
        blocks = []
        for w, b in zip(weights, biases):
            if w.ndim != 2 or w.shape[1] != sizes[-1] or b.shape != (w.shape[0],):
                raise ValueError(f"layer shapes do not chain: weight {w.shape}, bias {b.shape}, "
                                 f"input width {sizes[-1]}")
            if not (np.isfinite(w).all() and np.isfinite(b).all()):
                raise ValueError("the network's weights or biases are not finite")
            sizes.append(int(w.shape[0]))
            blocks += [b, w.T.ravel()]                    # bias, then W^T (n_in, n_out) row-major
        arrays = {"sizes": np.array(sizes, dtype=np.int32),
                  "params": np.ascontiguousarray(np.concatenate(blocks)),
                  "input": np.zeros(sizes[0]), "output": np.zeros(sizes[-1]),
                  "work": np.zeros(2 * max(sizes[1:-1], default=1))}
        struct = _Network(len(weights), _ACTIVATIONS[activation],
                          *(arrays[k].ctypes.data for k in ("sizes", "params", "input", "work", "output")))
        # A partial of the struct's address is called at C level: the least per-call overhead
        # (byref measured 0.25 us slower). The struct holds raw addresses, so run() keeps the
        # struct and its arrays alive itself: a kept run() never touches freed memory.
        self._arrays = arrays
        self.run = functools.partial(lib.ccr_network_forward, ctypes.addressof(struct))
        self.run.keep_alive = (struct, arrays)

    @property
    def input(self) -> np.ndarray:
        """The input buffer (n_in,): write into it (``input[...] = x``); it cannot be rebound."""
        return self._arrays["input"]

    @property
    def output(self) -> np.ndarray:
        """The output buffer (n_out,), overwritten by each :meth:`run`."""
        return self._arrays["output"]


def network_kernel():
    """The loaded kernel library (ctypes.CDLL), building it on first use, or None (see
    :func:`kernel_status`)."""
    if "status" not in _state:
        _state["lib"], _state["status"] = _load()
    return _state["lib"]


def kernel_status() -> str:
    """Why :func:`network_kernel` is or is not available, in one line."""
    network_kernel()
    return _state["status"]


def forget_kernel() -> None:
    """Forget this process's kernel: the next :func:`network_kernel` loads or builds it again,
    reading ``$CC``, ``CCRLIB_NATIVE`` and ``CCRLIB_NATIVE_CACHE`` anew. The cached builds stay."""
    _state.clear()


def clear_cache() -> list[Path]:
    """Delete the cached builds (the next use builds again); returns the files removed."""
    forget_kernel()
    removed = []
    for path in cache_dir().glob("mlp_kernel-*.so"):
        remove_library(path)
        removed.append(path)
    return removed


def _load():
    if os.environ.get("CCRLIB_NATIVE", "1").strip() == "0":
        return None, "disabled by CCRLIB_NATIVE=0: NumPy path"
    cc, problem = find_compiler()
    if cc is None:
        return None, f"{problem}: NumPy path"
    try:
        version = compiler_version(cc)
    except (OSError, subprocess.SubprocessError) as exc:
        return None, f"the C compiler {shlex.join(cc)} does not run ({exc}): NumPy path"
    failures = []
    for arch in ARCH_FLAGS:
        flags = _COMPILE_FLAGS + arch
        try:
            path = build_library("mlp_kernel", SOURCE, cc, version, flags, _LINK_FLAGS, _LIBS,
                                 key=(_CACHE_VERSION,), timeout=120)
        except (OSError, subprocess.SubprocessError, RuntimeError) as exc:
            failures.append(f"[{' '.join(arch) or 'portable'}] {exc}")
            continue
        try:
            lib = ctypes.CDLL(str(path))
            lib.ccr_network_forward.argtypes = [ctypes.c_void_p]
            lib.ccr_network_forward.restype = None
            error = _self_check(lib)
        except (OSError, AttributeError) as exc:
            error, reason = np.inf, f"does not load ({exc})"
        else:
            reason = f"disagrees with NumPy by {error:.1e} on its self-check"
        if error <= 1e-12:                          # False for NaN too
            return lib, f"compiled C kernel ({Path(cc[0]).name} {' '.join(flags)}; {path})"
        failures.append(f"[{' '.join(arch) or 'portable'}] the built kernel {reason}")
        remove_library(path)                        # never reuse a rejected build
    return None, f"the C kernel could not be built or used ({'; '.join(failures)}): NumPy path"


def _self_check(lib) -> float:
    """Largest relative |kernel - NumPy| over a few inputs of small random networks of both
    activations; inf if the kernel gives a non-finite number where NumPy does not."""
    rng = np.random.default_rng(0)
    sizes = [3, 40, 9, 5]        # widths that exercise the 32-, 8- and 1-wide code paths
    worst = 0.0
    for activation in _ACTIVATIONS:
        ws = [rng.normal(size=(o, i)) for i, o in zip(sizes[:-1], sizes[1:])]
        bs = [rng.normal(size=o) for o in sizes[1:]]
        net = CompiledNetwork(lib, ws, bs, activation)
        for x in rng.normal(scale=3.0, size=(4, sizes[0])):
            h = x
            for w, b in zip(ws[:-1], bs[:-1]):
                a = w @ h + b
                h = 1.0 / (1.0 + np.exp(-a)) if activation == "expit" else np.maximum(a, 0.0)
            ref = ws[-1] @ h + bs[-1]
            net.input[...] = x
            net.run()
            if not np.isfinite(net.output).all():
                return np.inf
            worst = max(worst, float(np.abs(net.output - ref).max() / max(1.0, np.abs(ref).max())))
    return worst
