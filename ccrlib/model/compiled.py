"""The exact model compiled from its description: residual, reactions, markers and KKT Jacobians of
one input at a time as generated C (or CasADi's virtual machine), agreeing with the torch path.

The torch model (:class:`~ccrlib.model.chain.ChainModel`) stays the differentiable reference; this is
the same arithmetic without torch's per-operation cost. One input's statics is a few hundred small
tensor operations, and torch spends some 5 us dispatching each, so an evaluation costs 1.5-2 ms
however few flops it has. Here the operations are recorded once and turned into one flat function:

1. **Record.** :func:`torch.fx.experimental.proxy_tensor.make_fx` traces the model's own kernels
   (``state_block``, ``force_block``, ``marker_positions``) for one input into a graph of ATen
   operations, with every branch of the angle switches evaluated (``lie.all_branches``), so the
   graph is valid for every input. Nothing here knows a particular robot: the graph comes from
   whatever the description builds.
2. **Scalarise.** The graph is replayed on NumPy arrays of CasADi ``SX`` scalars, giving closed-form
   expressions of the generalised force f = B_q u + F_g - K q (eq. 10), the closure error e (eq. 13),
   the constraint Jacobian A (eq. 14) and the markers. The reactions and the projected equilibrium
   follow in closed form: lam = -(A A^T)^-1 A f and E_phys = f + A^T lam (eqs. 16, 17), by a symbolic
   Cholesky factorisation. CasADi differentiates the KKT residual [-f - A^T lam; e] (eq. 15)
   symbolically for its Jacobians in [q; lam] and u.
3. **Compile.** CasADi generates C for both functions, built with the machine's C compiler
   (``CODE_FLAGS``) and cached on disk (:mod:`ccrlib.builds`), keyed by the description, the source of the model
   package and CasADi's version; without a compiler, CasADi's virtual machine evaluates the same
   expressions (slower, still faster than torch on the paper's platform).

Why CasADi: it is a maintained, pip-installable tool for exactly this (symbolic expressions of
float64 arithmetic, exact derivatives, C generation), and the tool nonlinear MPC in robotics is
usually written with. Why not numba or a hand-written extension: either would mean writing the
GVS model a second time, for one robot or with a second interpreter of descriptions.

Limits: the expressions grow with the description, and a large one costs more to build and compile
than it saves. :func:`compile_model` estimates the size from the recorded graph first (scalar
multiply-adds: the paper's platform 63 k, the mocap TDCR 34 k, Rao's TDCR 1.2 M), declines above
``MAX_SIZE`` (``None``, the reason in :func:`status`, and cached, so a next process does not record it
again), and above ``MAX_JACOBIAN_SIZE`` compiles the evaluation and the markers but leaves the KKT
Jacobians to torch (Rao's: 195 k instructions for its evaluation, 72 us a call at -O1 against
1.2 ms in torch, ``benchmarks/compiled_kernels.py``; its Jacobian has 6.7 M instructions).
Functions of more than ``LARGE`` instructions are compiled at -O1. ``tests/model/test_compiled.py``
checks every shipped platform against torch to 1e-12 relative, Rao's Jacobians with the limit lifted.
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import json
import math
import operator
import os
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from ..builds import build_library, cache_dir, compiler_version, find_compiler
from ..paths import atomic_write
from .lie import all_branches

__all__ = ["CompiledModel", "compile_model", "status", "MAX_SIZE", "MAX_JACOBIAN_SIZE", "CODE_FLAGS"]

_F64 = torch.float64
MAX_SIZE = 2_000_000          # estimated scalar operations of a recording above which compiling does not pay
MAX_JACOBIAN_SIZE = 400_000   # ... above which its KKT Jacobian is left to torch (its C would take minutes)
LARGE = 50_000                # instructions above which a function is compiled at -O1 (compile time)
#: Compile flags per function. The evaluation is called several times a solve: -O2 halves its time
#: (paper's platform: 14 against 31 us, measured once when this was chosen). The KKT Jacobian is ten times larger, -O2
#: took four times as long to compile it for 10 % less run time.
CODE_FLAGS = {"ccr_evaluation": ("-O2", "-fPIC"), "ccr_kkt": ("-O1", "-fPIC"), "ccr_markers": ("-O2", "-fPIC")}
_LARGE_FLAGS = ("-O1", "-fPIC")
_CACHE_VERSION = b"1"         # bump when the construction changes in a way the key does not see
_status: dict = {}            # description -> why the last compile_model declined, or what it built


def _casadi():
    import casadi  # imported on use: the library works without it (the torch path)
    return casadi


# -- the scalar replay of an ATen graph ---------------------------------------------------------

def _is_symbolic(x) -> bool:
    ca = _casadi()
    return isinstance(x, ca.SX) and not x.is_constant()


def _scalar(x):
    """A constant SX as a float (so that NumPy and Python fold it further)."""
    ca = _casadi()
    if isinstance(x, ca.SX) and x.is_constant():
        return float(x)
    return x


def _elementwise(f):
    vec = np.vectorize(lambda *xs: _scalar(f(*xs)), otypes=[object])

    def apply(*xs):
        return vec(*[np.asarray(x, dtype=object) if isinstance(x, np.ndarray) else x for x in xs])
    return apply


def _if_else(c, a, b):
    c = _scalar(c)
    if not _is_symbolic(c):
        return a if c else b
    return _casadi().if_else(c, a, b)


def _unary(name: str, plain):
    def f(x):
        return getattr(_casadi(), name)(x) if _is_symbolic(x) else plain(float(x))
    return _elementwise(f)


def _relu(x):
    # if_else, not fmax: its derivative at 0 is 0, as torch's relu gives.
    return _casadi().if_else(x > 0, x, 0) if _is_symbolic(x) else max(float(x), 0.0)


def _obj(x) -> np.ndarray:
    return np.asarray(x, dtype=object)


# Scalar arithmetic that keeps constants out of CasADi: a CasADi scalar operation costs some 30 us
# through its Python bindings, and most products in the recorded graphs are with constant 0 or 1
# (selection matrices, padding), which these settle in Python.
_NUMBERS = (float, int)


def _mul_scalar(x, y):
    # 0 * x is 0 here also where x would be inf or NaN at run time; such an x only arises from
    # non-finite inputs, which the model's checks refuse.
    cx, cy = type(x) in _NUMBERS, type(y) in _NUMBERS
    if cx and cy:
        return x * y
    if cx or cy:
        c, v = (x, y) if cx else (y, x)
        if c == 0:
            return 0.0
        return v if c == 1 else float(c) * v
    return x * y


def _add_scalar(x, y):
    if type(x) in _NUMBERS and x == 0:
        return y
    if type(y) in _NUMBERS and y == 0:
        return x
    return x + y


_MUL = np.frompyfunc(_mul_scalar, 2, 1)
_ADD = np.frompyfunc(_add_scalar, 2, 1)


def _floats(x) -> np.ndarray:
    """An object array whose numbers are Python floats (NumPy scalars would reach CasADi)."""
    x = _obj(x)
    return np.frompyfunc(lambda v: float(v) if isinstance(v, (int, float, np.number)) and not isinstance(v, bool)
                         else v, 1, 1)(x) if x.size else x


def _matmul(a, b) -> np.ndarray:
    """The product a @ b of object arrays (batched as np.matmul), constant zeros skipped."""
    a, b = _obj(a), _obj(b)
    vec_b = b.ndim == 1
    if a.ndim == 1:
        a = a[None]
    if vec_b:
        b = b[:, None]
    prod = _MUL(a[..., :, :, None], b[..., None, :, :])               # (..., i, k, j)
    out = _ADD.reduce(prod, axis=-2) if prod.shape[-2] else np.zeros(prod.shape[:-2] + prod.shape[-1:], object)
    return out[..., 0] if vec_b else out


def _sum_over(x, axes):
    for ax in sorted(axes, reverse=True):
        x = _ADD.reduce(x, axis=ax) if x.shape[ax] else np.zeros(x.shape[:ax] + x.shape[ax + 1:], object)
    return x


def _expand(x, sizes):
    x = _obj(x)
    lead = len(sizes) - x.ndim
    return np.broadcast_to(x, [x.shape[i - lead] if s == -1 else s for i, s in enumerate(sizes)])


def _index_along(x, dim, index):
    idx = [slice(None)] * x.ndim
    idx[dim % x.ndim] = index
    return x[tuple(idx)]


def _sum(x, dims=None, keepdim=False, dtype=None):
    x = _obj(x)
    if not x.ndim:
        return x
    dims = tuple(range(x.ndim)) if not dims else tuple(d % x.ndim for d in dims)
    out = _sum_over(x, dims)
    return np.expand_dims(out, dims) if keepdim else out


def _cumulative(op):
    def f(x, dim, dtype=None):
        x = _obj(x)
        out, acc = np.empty_like(x), None
        for k in range(x.shape[dim % x.ndim]):
            v = _index_along(x, dim, k)
            acc = v if acc is None else op(acc, v)
            _index_along(out, dim, k)[...] = acc
        return out
    return f


def _cross(a, b, dim=-1):
    a, b = np.broadcast_arrays(_obj(a), _obj(b))
    a, b = np.moveaxis(a, dim, -1), np.moveaxis(b, dim, -1)
    c = np.stack([a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1], a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
                  a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]], axis=-1)
    return np.moveaxis(c, -1, dim)


def _argmax(x, dim, keepdim=False):
    x = np.moveaxis(_obj(x), dim % np.ndim(x), -1)
    out = np.empty(x.shape[:-1], dtype=object)
    for i in np.ndindex(*x.shape[:-1]):
        best, arg = x[i][0], 0
        for k in range(1, x.shape[-1]):          # the first maximum, as torch
            larger = _scalar(x[i][k] > best)
            best, arg = _if_else(larger, x[i][k], best), _if_else(larger, k, arg)
        out[i] = arg
    return np.expand_dims(out, dim) if keepdim else out


def _gather(x, dim, index):
    x, index = _obj(x), _obj(index)
    dim %= x.ndim
    out = np.empty(index.shape, dtype=object)
    for i in np.ndindex(*index.shape):
        def at(j, i=i):
            k = list(i)
            k[dim] = j
            return x[tuple(k)]
        k = _scalar(index[i])
        if _is_symbolic(k):              # an index that depends on the input (an argmax): a selection
            out[i] = sum(_casadi().if_else(k == j, at(j), 0) for j in range(x.shape[dim]))
        else:
            out[i] = at(int(k))
    return out


def _copy_into(dst, src, non_blocking=False):
    dst[...] = np.broadcast_to(_obj(src), dst.shape)
    return dst


def _diag_embed(x, offset=0, dim1=-2, dim2=-1):
    if (offset, dim1, dim2) != (0, -2, -1):
        raise NotImplementedError("diag_embed with offsets or other dimensions")
    x = _obj(x)
    out = np.zeros(x.shape + x.shape[-1:], dtype=object)
    for k in range(x.shape[-1]):
        out[..., k, k] = x[..., k]
    return out


def _squeeze(x, dim):
    dim %= max(np.ndim(x), 1)
    return np.squeeze(x, dim) if np.shape(x)[dim] == 1 else x


def _pow(x, p):
    return x * x if p == 2 else _elementwise(lambda v: v ** p)(x)


def _full(shape_of, value):
    return np.full(np.shape(shape_of), value, dtype=object)


def _handlers() -> dict:
    aten = torch.ops.aten
    ca = _casadi()
    return {
        aten.view.default: np.reshape, aten._unsafe_view.default: np.reshape, aten.reshape.default: np.reshape,
        aten.expand.default: _expand,
        aten.select.int: _index_along,
        aten.slice.Tensor: lambda x, dim=0, start=None, end=None, step=1: _index_along(x, dim, slice(start, end, step)),
        aten.unsqueeze.default: lambda x, d: np.expand_dims(x, d % (np.ndim(x) + 1)),
        aten.squeeze.dim: _squeeze, aten.squeeze_.dim: _squeeze,
        aten.permute.default: np.transpose, aten.transpose.int: np.swapaxes, aten.flip.default: np.flip,
        aten.cat.default: lambda xs, dim=0: np.concatenate([_obj(x) for x in xs], axis=dim),
        aten.stack.default: lambda xs, dim=0: np.stack([_obj(x) for x in xs], axis=dim),
        aten.index.Tensor: lambda x, ix: x[tuple(slice(None) if i is None else np.asarray(i, dtype=np.int64)
                                                 for i in ix)],
        aten.diagonal.default: lambda x, offset=0, dim1=0, dim2=1: np.diagonal(x, offset, dim1, dim2),
        aten.diag_embed.default: _diag_embed,
        aten.gather.default: _gather, aten.argmax.default: _argmax,
        aten.copy_.default: _copy_into,
        aten.clone.default: lambda x, memory_format=None: np.array(x, dtype=object),
        aten.lift_fresh_copy.default: lambda x: np.array(x, dtype=object),
        aten.mul.Tensor: lambda a, b: _MUL(_obj(a), _obj(b)),
        aten.add.Tensor: lambda a, b, alpha=1: _ADD(_obj(a), _obj(b) if alpha == 1 else _MUL(float(alpha), _obj(b))),
        aten.sub.Tensor: lambda a, b, alpha=1: _obj(a) - (b if alpha == 1 else alpha * _obj(b)),
        aten.rsub.Scalar: lambda a, b, alpha=1: b - alpha * _obj(a),
        aten.div.Tensor: lambda a, b: _obj(a) / b, aten.neg.default: lambda a: -_obj(a),
        aten.pow.Tensor_Scalar: _pow,
        aten.bmm.default: _matmul, aten.mm.default: _matmul,
        aten.sum.dim_IntList: _sum, aten.sum.default: lambda x, dtype=None: _sum(x),
        aten.cumsum.default: _cumulative(operator.add), aten.cumprod.default: _cumulative(operator.mul),
        aten.linalg_cross.default: _cross,
        aten.linalg_vector_norm.default: lambda x, ord=2, dim=None, keepdim=False, dtype=None: (
            _unary("sqrt", math.sqrt)(_sum(_obj(x) * x, dim, keepdim)) if ord == 2 else _unsupported("norm")),
        aten.sqrt.default: _unary("sqrt", math.sqrt), aten.sin.default: _unary("sin", math.sin),
        aten.cos.default: _unary("cos", math.cos),
        aten.atan2.default: _elementwise(lambda y, x: ca.atan2(y, x) if _is_symbolic(y) or _is_symbolic(x)
                                         else math.atan2(float(y), float(x))),
        aten.relu.default: _elementwise(_relu),
        aten.clamp_min.default: lambda x, lo: _elementwise(lambda v: ca.if_else(v > lo, v, lo) if _is_symbolic(v)
                                                           else max(float(v), lo))(x),
        aten.where.self: _elementwise(_if_else),
        aten.lt.Scalar: _elementwise(operator.lt), aten.ge.Scalar: _elementwise(operator.ge),
        aten.gt.Scalar: _elementwise(operator.gt), aten.le.Scalar: _elementwise(operator.le),
        aten.bitwise_and.Tensor: _elementwise(lambda a, b: ca.logic_and(a, b) if _is_symbolic(a) or _is_symbolic(b)
                                              else bool(a and b)),
        aten.ones_like.default: lambda x, **k: _full(x, 1.0), aten.zeros_like.default: lambda x, **k: _full(x, 0.0),
        aten.full_like.default: lambda x, v, **k: _full(x, v),
        aten.new_zeros.default: lambda x, s, **k: np.zeros(s, dtype=object),
        aten.zeros.default: lambda s, **k: np.zeros(s, dtype=object),
        aten.eye.default: lambda n, **k: np.eye(n).astype(object),
    }


def _unsupported(what):
    raise NotImplementedError(what)


_IGNORED_KWARGS = ("dtype", "layout", "device", "pin_memory", "memory_format", "requires_grad")


def _replay(graph_module, inputs: list) -> np.ndarray:
    """Evaluate an ATen graph on object arrays (constants become float arrays)."""
    handlers = _handlers()
    env, feed = {}, iter(inputs)

    def load(a):
        if isinstance(a, torch.fx.Node):
            return env[a]
        if isinstance(a, (list, tuple)):
            return type(a)(load(x) for x in a)
        return a

    for node in graph_module.graph.nodes:
        if node.op == "placeholder":
            env[node] = next(feed)
        elif node.op == "get_attr":
            env[node] = _floats(getattr(graph_module, node.target).detach().numpy().astype(object))
        elif node.op == "call_function":
            f = handlers.get(node.target)
            if f is None:
                raise NotImplementedError(f"the compiled model has no rule for {node.target}")
            kwargs = {k: v for k, v in node.kwargs.items() if k not in _IGNORED_KWARGS}
            env[node] = f(*load(node.args), **load(kwargs))
        elif node.op == "output":
            return load(node.args[0])
    raise RuntimeError("the graph has no output")


def _estimated_size(graph_module) -> int:
    """Scalar operations of a recorded graph (multiply-adds of its matrix products, elements of the rest)."""
    size = 0
    for node in graph_module.graph.nodes:
        v = node.meta.get("val")
        if node.op != "call_function" or not isinstance(v, torch.Tensor):
            continue
        name = str(node.target)
        if "mm" in name:
            size += v.numel() * node.args[0].meta["val"].shape[-1]
        elif not any(k in name for k in ("view", "expand", "select", "slice", "unsqueeze", "permute", "transpose")):
            size += v.numel()
    return size


# -- the symbolic model -------------------------------------------------------------------------

def _record(model):
    """The model's statics of one input as an ATen graph: (q (1, n), u (1, n_u)) -> [f, e, A, markers]."""
    from torch.fx.experimental.proxy_tensor import make_fx

    def statics(q, u):
        st = model.state_block(q)
        parts = [model.force_block(st, u), st.e, st.A.reshape(1, -1)]
        if model.marker_names:
            parts.append(model.marker_positions(st).reshape(1, -1))
        return torch.cat(parts, dim=-1)

    q, u = torch.zeros(1, model.n, dtype=_F64), torch.zeros(1, model.n_u, dtype=_F64)
    with all_branches(), torch.no_grad():
        return make_fx(statics)(q, u)


def _cholesky_solve(M: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The solution of M x = b, M (k, k) symmetric positive definite, symbolically (a singular M: NaN or inf)."""
    ca = _casadi()
    k = len(b)
    L = np.zeros((k, k), dtype=object)
    for j in range(k):
        d = M[j, j] - sum(L[j, i] * L[j, i] for i in range(j))
        L[j, j] = ca.sqrt(d) if _is_symbolic(d) else math.sqrt(d) if d >= 0 else math.nan
        for r in range(j + 1, k):
            L[r, j] = (M[r, j] - sum(L[r, i] * L[j, i] for i in range(j))) / L[j, j]
    y = np.zeros(k, dtype=object)
    for r in range(k):
        y[r] = (b[r] - sum(L[r, i] * y[i] for i in range(r))) / L[r, r]
    x = np.zeros(k, dtype=object)
    for r in reversed(range(k)):
        x[r] = (y[r] - sum(L[i, r] * x[i] for i in range(r + 1, k))) / L[r, r]
    return x


def _symbolic(model, graph_module, jacobian: bool = True):
    """CasADi functions ``evaluation(q, u, lam) -> [E_phys; e; F(lam); lam_ls; F(lam_ls); A; markers]``,
    ``kkt(q, lam, u) -> [F; dF/d[q; lam]; dF/du]`` (F the KKT residual, Jacobians column-major) and
    ``markers(q) -> [p; dp/dq]`` (dp/dq (3M, n) row-major)."""
    ca = _casadi()
    n, nc, nu, M = model.n, model.n_c, model.n_u, len(model.marker_names)
    q, lam, u = ca.SX.sym("q", n), ca.SX.sym("lam", nc), ca.SX.sym("u", nu)
    entries = lambda v: np.array([v[i] for i in range(v.shape[0])], dtype=object)  # noqa: E731
    out = np.asarray(_replay(graph_module, [entries(q)[None], entries(u)[None]]), dtype=object).ravel()
    f, e, A = out[:n], out[n:n + nc], out[n + nc:n + nc + nc * n].reshape(nc, n)
    markers = out[n + nc + nc * n:]
    if nc:
        y = _cholesky_solve(A @ A.T, A @ f)      # (A A^T)^-1 A f; lam = -y
        lam_ls, E_phys = -y, f - A.T @ y
    else:
        lam_ls, E_phys = np.zeros(0, dtype=object), f
    sx = lambda xs: ca.vertcat(*[ca.SX(x) for x in xs]) if len(xs) else ca.SX(0, 1)  # noqa: E731
    At = sx(A.ravel()).reshape((n, nc))          # CasADi reshapes column-major: this is A^T
    kkt_of = lambda lam: ca.vertcat(-sx(f) - (ca.mtimes(At, lam) if nc else 0), sx(e))  # noqa: E731
    F = kkt_of(lam)
    evaluation = ca.Function("ccr_evaluation", [q, u, lam], [ca.vertcat(
        sx(np.concatenate([E_phys, e])), F, sx(lam_ls), kkt_of(sx(lam_ls)), sx(np.concatenate([A.ravel(), markers])))])
    x = ca.vertcat(q, lam)
    kkt = None
    if jacobian:
        kkt = ca.Function("ccr_kkt", [q, lam, u], [ca.vertcat(F, ca.vec(ca.densify(ca.jacobian(F, x))),
                                                                 ca.vec(ca.densify(ca.jacobian(F, u))))])
    # The markers depend on q alone: their function holds only the kinematics they need.
    P = sx(markers) if M else ca.SX(0, 1)
    marker_kinematics = ca.Function("ccr_markers", [q], [ca.vertcat(P, ca.vec(ca.densify(ca.jacobian(P, q)).T))])
    return evaluation, kkt, marker_kinematics


def _source_digest() -> bytes:
    """The model package's source: a change of the model invalidates its compiled kernels."""
    h = hashlib.sha256()
    for path in sorted(Path(__file__).parent.glob("*.py")):
        h.update(path.name.encode() + b"\0" + path.read_bytes())
    return h.digest()


def _flags(function) -> tuple[str, ...]:
    """The compile flags of a function: ``CODE_FLAGS``, or -O1 for a large one."""
    return _LARGE_FLAGS if function.n_instructions() > LARGE else CODE_FLAGS[function.name()]


def _build_c(function, key: bytes, cc: list[str], version: str) -> Path:
    """The compiled library of a CasADi function (generated C, cached by key)."""
    name = function.name()
    folder = cache_dir() / "exact"
    folder.mkdir(exist_ok=True)
    source = folder / f"{_stem(name, key)}.c"
    if not source.exists():
        cg = _casadi().CodeGenerator(source.name, {"with_header": False})
        cg.add(function)
        with tempfile.TemporaryDirectory(dir=folder) as tmp:     # generated aside, then renamed: atomic
            cg.generate(tmp + os.sep)
            with open(Path(tmp) / source.name, "a") as f:
                f.write(_batch_loop(function))
            os.replace(Path(tmp) / source.name, source)
    return build_library(name, source, cc, version, _flags(function), key=(_CACHE_VERSION, key))


def _batch_loop(function) -> str:
    """C source of ``<name>_batch(B, inputs, output)``: the function over B rows in one call. Its
    inputs are (B, size) row-major arrays, its output (B, size_out); the work arrays are static (a
    library's function must not run in two threads at once, as ``_CFunction`` says)."""
    name = function.name()
    n_in = function.n_in()
    sizes = ", ".join(str(function.numel_in(k)) for k in range(n_in))
    sz_arg, sz_res = max(function.sz_arg(), n_in), max(function.sz_res(), 1)
    return f"""
/* ccrlib: {name} over a batch of rows. */
static const casadi_real* {name}_batch_arg[{sz_arg}];
static casadi_real* {name}_batch_res[{sz_res}];
static casadi_int {name}_batch_iw[{max(function.sz_iw(), 1)}];
static casadi_real {name}_batch_w[{max(function.sz_w(), 1)}];
CASADI_SYMBOL_EXPORT int {name}_batch(long long B, const casadi_real* const* in, casadi_real* out) {{
  static const long long size_in[{n_in}] = {{{sizes}}};
  long long b;
  int k;
  for (k = 0; k < {sz_arg}; ++k) {name}_batch_arg[k] = 0;
  for (k = 0; k < {sz_res}; ++k) {name}_batch_res[k] = 0;
  for (b = 0; b < B; ++b) {{
    for (k = 0; k < {n_in}; ++k) {name}_batch_arg[k] = in[k] + b * size_in[k];
    {name}_batch_res[0] = out + b * {function.numel_out(0)};
    if ({name}({name}_batch_arg, {name}_batch_res, {name}_batch_iw, {name}_batch_w, 0)) return 1;
  }}
  return 0;
}}
"""


class _CFunction:
    """A generated CasADi function in a shared library, called through ``ctypes`` with buffers made
    once (CasADi's own Python call costs some 40 us of argument conversion; this, about 2 us).
    One instance must not be called from two threads at once."""

    def __init__(self, library: Path, name: str, sizes_in: tuple[int, ...], size_out: int):
        self.library = ctypes.CDLL(str(library))
        self._f = getattr(self.library, name)
        self._f.restype = ctypes.c_int
        work = getattr(self.library, f"{name}_work")
        n_arg, n_res, n_iw, n_w = (ctypes.c_longlong() for _ in range(4))
        if work(*(ctypes.byref(x) for x in (n_arg, n_res, n_iw, n_w))):
            raise RuntimeError(f"{library.name}: {name}_work failed")
        # The library's own sizes must be those the buffers are made for (a stale build would else
        # write past them).
        sparsity = {}
        for kind in ("in", "out"):
            fn = getattr(self.library, f"{name}_sparsity_{kind}")
            fn.restype = ctypes.POINTER(ctypes.c_longlong)
            sparsity[kind] = [fn(ctypes.c_longlong(i))[0] * fn(ctypes.c_longlong(i))[1]
                              for i in range(len(sizes_in) if kind == "in" else 1)]
        if sparsity["in"] != list(sizes_in) or sparsity["out"] != [size_out]:
            raise RuntimeError(f"{library.name}: sizes {sparsity} differ from {list(sizes_in)} -> {size_out}")
        self.inputs = [np.zeros(k) for k in sizes_in]
        self.output = np.zeros(size_out)
        ptr = ctypes.POINTER(ctypes.c_double)
        self._arg = (ptr * max(n_arg.value, len(sizes_in)))(*(x.ctypes.data_as(ptr) for x in self.inputs))
        self._res = (ptr * max(n_res.value, 1))(self.output.ctypes.data_as(ptr))
        self._iw = np.zeros(max(n_iw.value, 1), dtype=np.int64)
        self._w = np.zeros(max(n_w.value, 1))
        self._call = functools.partial(self._f, self._arg, self._res, self._iw.ctypes.data_as(ctypes.c_void_p),
                                       self._w.ctypes.data_as(ptr), ctypes.c_int(0))

        self._batch = getattr(self.library, f"{name}_batch")
        self._batch.restype = ctypes.c_int
        self._batch.argtypes = [ctypes.c_longlong, ctypes.c_void_p, ctypes.c_void_p]

    def __call__(self, *xs: np.ndarray) -> np.ndarray:
        for buf, x in zip(self.inputs, xs):
            buf[...] = x
        if self._call():
            raise RuntimeError("the compiled model's function failed")
        return self.output.copy()

    def batch(self, *xs: np.ndarray) -> np.ndarray:
        """The function of each row: inputs (B, size_k) -> (B, size_out), in one call."""
        xs = [np.ascontiguousarray(x, dtype=np.float64) for x in xs]
        B = len(xs[0])
        out = np.empty((B, len(self.output)))
        ptrs = (ctypes.c_void_p * len(xs))(*(x.ctypes.data for x in xs))
        if B and self._batch(B, ptrs, out.ctypes.data):
            raise RuntimeError("the compiled model's function failed")
        return out


@dataclass
class CompiledModel:
    """The compiled statics of one model, for one input at a time (float64 NumPy in and out).

    ``evaluation(q, u, lam)`` -> [E_phys (n); e (n_c); F (N) at lam; lam_ls (n_c); F (N) at lam_ls;
    A (n_c n, row-major); markers (3M)], with F the KKT residual, lam_ls the least-squares
    reactions and N = n + n_c; ``kkt(q, lam, u)`` -> F, dF/d[q; lam] (N, N), dF/du (N, n_u)
    (``kkt_fn`` None: not compiled, a description too large for it).
    ``backend``: "c" or "vm"; ``build_s``: seconds it took (about 0 from the cache).
    """

    n: int
    n_c: int
    n_u: int
    n_markers: int
    backend: str
    evaluation_fn: object
    kkt_fn: object
    markers_fn: object
    build_s: float

    def evaluation(self, q: np.ndarray, u: np.ndarray, lam: np.ndarray) -> np.ndarray:
        """The flat evaluation at q (n,), u (n_u,), lam (n_c,) (see the class)."""
        return np.asarray(self.evaluation_fn(q, u, lam)).ravel()

    def evaluation_batch(self, q: np.ndarray, u: np.ndarray, lam: np.ndarray) -> np.ndarray:
        """``evaluation`` of each row: q (B, n), u (B, n_u), lam (B, n_c) -> (B, size)."""
        return _batch(self.evaluation_fn, q, u, lam)

    def kkt_batch(self, q: np.ndarray, lam: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``kkt`` of each row: F (B, N), dF/d[q; lam] (B, N, N), dF/du (B, N, n_u)."""
        N, B = self.n + self.n_c, len(q)
        out = _batch(self.kkt_fn, q, lam, u)
        return (out[:, :N], out[:, N:N + N * N].reshape(B, N, N).transpose(0, 2, 1),
                out[:, N + N * N:].reshape(B, self.n_u, N).transpose(0, 2, 1))

    def kkt(self, q: np.ndarray, lam: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """F (N,), dF/d[q; lam] (N, N), dF/du (N, n_u)."""
        N = self.n + self.n_c
        out = np.asarray(self.kkt_fn(q, lam, u)).ravel()
        return out[:N], out[N:N + N * N].reshape(N, N, order="F"), out[N + N * N:].reshape(N, self.n_u, order="F")

    def marker_kinematics(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The markers (M, 3) [m] and d(markers)/dq (M, 3, n) at q (n,)."""
        M = self.n_markers
        out = np.asarray(self.markers_fn(q)).ravel()
        return out[:3 * M].reshape(M, 3), out[3 * M:].reshape(M, 3, self.n)

    @property
    def size(self) -> int:
        """The length of an ``evaluation``."""
        N = self.n + self.n_c
        return 3 * N + self.n_c + self.n_c * self.n + 3 * self.n_markers

    def fields(self, given_lam: bool) -> dict[str, slice]:
        """Where each field of ``ChainModel._layout`` lies in an ``evaluation``: "kkt" at the given lam
        (``given_lam``) or at the least-squares one."""
        n, nc = self.n, self.n_c
        N = n + nc
        at = np.cumsum([0, n, nc, N, nc, N, nc * n, 3 * self.n_markers])
        return {"E_phys": slice(at[0], at[1]), "e": slice(at[1], at[2]),
                "kkt": slice(at[2], at[3]) if given_lam else slice(at[4], at[5]),
                "lam": slice(at[3], at[4]), "A": slice(at[5], at[6]), "markers": slice(at[6], at[7])}


def _batch(function, *xs: np.ndarray) -> np.ndarray:
    """A function of each row of xs: the library's batch loop, or row by row (CasADi's VM)."""
    if isinstance(function, _CFunction):
        return function.batch(*xs)
    return np.stack([np.asarray(function(*row)).ravel() for row in zip(*xs)]) if len(xs[0]) else \
        np.empty((0, function.numel_out(0)))


def status(model) -> str:
    """What :func:`compile_model` did for this model's description, in one line."""
    return _status.get(model.description, "not compiled in this process")


def compile_model(model, backend: str = "auto", max_size: int | None = MAX_SIZE,
                  max_jacobian_size: int | None = MAX_JACOBIAN_SIZE) -> CompiledModel | None:
    """The compiled statics of a :class:`~ccrlib.model.chain.ChainModel`, or None (why: :func:`status`).

    ``backend``: "c" (generated C, built with the machine's compiler and cached on disk; a
    RuntimeError if that fails), "vm" (CasADi's virtual machine: no compiler), "auto" (C where a
    compiler is found, else the VM). ``max_size``: decline descriptions whose recording has more
    estimated scalar operations (None: no limit); ``max_jacobian_size``: above it, compile the
    evaluation and the markers but leave the KKT Jacobians to torch (``kkt_fn`` None). Returns
    None, too, when CasADi is not installed.
    """
    if backend not in ("auto", "c", "vm"):
        raise ValueError(f"backend must be 'auto', 'c' or 'vm', got {backend!r}")
    try:
        ca = _casadi()
    except ImportError:
        _status[model.description] = "CasADi is not installed: the torch path"
        return None
    t0 = time.perf_counter()
    key = b"\0".join([_CACHE_VERSION, repr(model.description).encode(), _source_digest(), ca.__version__.encode(),
                      torch.__version__.encode()])
    cc, problem = find_compiler() if backend != "vm" else (None, "the VM was asked for")
    if backend == "c" and cc is None:
        raise RuntimeError(f"no compiled model: {problem}")
    version = None
    if cc is not None:
        try:
            version = compiler_version(cc)
        except OSError as exc:
            if backend == "c":
                raise RuntimeError(f"the C compiler {cc[0]} does not run ({exc})") from exc
            cc, problem = None, f"the C compiler does not run ({exc})"
    functions = None
    folder = cache_dir() / "exact"
    declined = folder / f"{_stem('declined', key)}-{max_size}.txt"
    if max_size is not None and declined.exists():       # measured before: too large
        _status[model.description] = declined.read_text().strip()
        return None
    manifest = folder / f"{_stem('built', key)}.json"
    if cc is not None and manifest.exists():      # built before: nothing is recorded or generated
        try:
            built = json.loads(manifest.read_text())
            libs = {name: build_library(name, folder / f"{_stem(name, key)}.c", cc, version, tuple(flags),
                                        key=(_CACHE_VERSION, key)) for name, flags in built.items()}
            functions = _c_functions(model, libs)
        except (OSError, ValueError, RuntimeError):
            functions = None                          # a damaged cache: build again
    if functions is None:
        graph = _record(model)
        size = _estimated_size(graph)
        if max_size is not None and size > max_size:
            _status[model.description] = (f"not compiled: the recording of {model.name!r} has about {size:,} scalar "
                                          f"operations (limit {max_size:,}); building it would cost more than it "
                                          "saves: the torch path")
            folder.mkdir(exist_ok=True)
            atomic_write(declined, _status[model.description] + "\n")     # the next process need not record it
            return None
        jacobian = max_jacobian_size is None or size <= max_jacobian_size
        symbolic = [f for f in _symbolic(model, graph, jacobian) if f is not None]
        if cc is not None:
            try:
                libs = {fn.name(): _build_c(fn, key, cc, version) for fn in symbolic}
                functions = _c_functions(model, libs)
                atomic_write(manifest, json.dumps({fn.name(): list(_flags(fn)) for fn in symbolic}))
            except (OSError, RuntimeError) as exc:
                if backend == "c":
                    raise
                problem = f"the C build failed ({exc})"
        if functions is None:
            by_name = {fn.name(): fn for fn in symbolic}
            functions = [by_name["ccr_evaluation"], by_name.get("ccr_kkt"), by_name["ccr_markers"]]
    backend_used = "c" if cc is not None and problem is None else "vm"
    compiled = CompiledModel(model.n, model.n_c, model.n_u, len(model.marker_names), backend_used, *functions,
                             time.perf_counter() - t0)
    where = "generated C" if backend_used == "c" else f"CasADi's VM ({problem})"
    partial = "" if compiled.kkt_fn is not None else "; its KKT Jacobians are too large to pay and stay torch's"
    _status[model.description] = f"compiled ({where}) in {compiled.build_s:.1f} s{partial}"
    return compiled


def _c_functions(model, libraries: dict) -> list:
    """The [evaluation, kkt (or None), markers] functions of built libraries (name -> path)."""
    n, nc, nu, M = model.n, model.n_c, model.n_u, len(model.marker_names)
    N = n + nc
    kkt = libraries.get("ccr_kkt")
    return [_CFunction(libraries["ccr_evaluation"], "ccr_evaluation", (n, nu, nc), 3 * N + nc + nc * n + 3 * M),
            None if kkt is None else _CFunction(kkt, "ccr_kkt", (n, nc, nu), N + N * N + N * nu),
            _CFunction(libraries["ccr_markers"], "ccr_markers", (n,), 3 * M * (1 + n))]


def _stem(name: str, key: bytes) -> str:
    """The generated source's name: a C identifier (CasADi's code generator wants one)."""
    return f"{name}_{hashlib.sha256(key).hexdigest()[:16]}"
