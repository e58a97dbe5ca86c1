"""Simulated datasets: input grids, generation by equilibrium solves, cached storage (paper, Sec. IV-A).

A dataset is determined by a :class:`DatasetConfig` (model parameters and discretization, input grid,
solver and tolerances) and by the code that computes it; the SHA-256 of both names its file
``data/<name>-<hash>.npz``. Files are written atomically (:func:`ccrlib.paths.atomic_write`: a
per-process temporary file in the same folder, then ``os.replace``, with the umask's permissions),
carry their configuration and a checksum of every array, and are checked on load. Two processes
generating the same dataset at once both succeed; the last rename wins (the arrays are equal).
"""

from __future__ import annotations

import dataclasses
import glob
import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from .. import paths

__all__ = ["DatasetConfig", "Dataset", "input_grid", "simulation_config", "experimental_config", "split_indices",
           "benchmark_inputs",
           "load_or_generate", "generate_dataset", "load_dataset", "code_version", "DatasetError", "ARRAYS",
           "array_checksums"]

ACCEPT_TOL = 1e-5            # the paper's acceptance threshold on ||E_phys|| and ||e|| (Sec. IV-A)
# Sources that determine a dataset, relative to the package: the model, the solvers, the shipped
# platform descriptions and this module.
_MODEL_SOURCES = ("model/*.py", "solve/*.py", "platforms/*.toml", "data/datasets.py")
#: The arrays a dataset file holds, each with one row per input of the grid (see :class:`Dataset`).
ARRAYS = ("u", "q", "lam", "converged", "E_phys_norm", "e_norm", "iterations", "markers", "tendon_lengths")


class DatasetError(RuntimeError):
    """A dataset file that is corrupted or does not match the configuration asked for."""


def code_version() -> str:
    """SHA-256 (first 16 hex digits) of the library sources that determine a dataset."""
    h = hashlib.sha256()
    package = Path(__file__).resolve().parents[1]
    for pattern in _MODEL_SOURCES:
        for path in sorted(package.glob(pattern)):
            h.update(path.relative_to(package).as_posix().encode())
            h.update(path.read_bytes())
    return h.hexdigest()[:16]


@dataclass(frozen=True)
class DatasetConfig:
    """Everything that determines a simulated dataset.

    Attributes:
        name: a label for the file name ("sim11x4", "exp11x3").
        levels: input values of each actuated pair [N].
        actuated: which of the four inputs vary on the grid (the others stay 0).
        model: overrides of :class:`ccrlib.PlatformParameters` (empty: the paper's model).
        solver_tol: Newton tolerance on ||E_phys|| and ||e||.
        accept_tol: acceptance threshold on both norms (the paper's 1e-5).
    """

    name: str
    levels: tuple[float, ...] = tuple(float(v) for v in range(-5, 6))
    actuated: tuple[int, ...] = (0, 1, 2, 3)
    model: tuple[tuple[str, object], ...] = ()
    solver_tol: float = 1e-10
    accept_tol: float = ACCEPT_TOL
    solver: str = "solve_equilibrium (Newton on the KKT system, tangent-predictor continuation)"

    def to_dict(self) -> dict:
        """The configuration as plain JSON-able data (the model overrides as a dict)."""
        d = dataclasses.asdict(self)
        d["model"] = dict(self.model)
        return d

    def digest(self) -> str:
        """Hash of the configuration and of the code version: the cache key."""
        blob = json.dumps({"config": self.to_dict(), "code": code_version()}, sort_keys=True, default=str)
        return hashlib.sha256(blob.encode()).hexdigest()[:12]

    def path(self) -> Path:
        """The cache file of this configuration: ``<data>/<name>-<digest>.npz``."""
        return paths.data_dir() / f"{self.name}-{self.digest()}.npz"


_PAPER_LEVELS = tuple(float(v) for v in range(-5, 6))


def _model_overrides(model: dict) -> tuple:
    """The platform overrides as the parameters store them (checked, plain int / float / tuple),
    sorted: the same model gives the same digest whatever numeric types it was given in."""
    from ..model.platform import PlatformParameters

    params = PlatformParameters(**model)
    return tuple(sorted((k, getattr(params, k)) for k in model))


def simulation_config(levels=_PAPER_LEVELS, **model) -> DatasetConfig:
    """The simulation study's grid: u_k on ``levels`` independently; the paper's 11^4 = 14 641 inputs."""
    name = "sim11x4" if tuple(levels) == _PAPER_LEVELS else f"sim{len(levels)}x4"
    return DatasetConfig(name, levels=tuple(float(v) for v in levels), model=_model_overrides(model))


def experimental_config(levels=_PAPER_LEVELS, **model) -> DatasetConfig:
    """The experimental section's pretraining grid: u1..u3 on ``levels``, u4 = 0; the paper's 1331."""
    name = "exp11x3" if tuple(levels) == _PAPER_LEVELS else f"exp{len(levels)}x3"
    return DatasetConfig(name, levels=tuple(float(v) for v in levels), actuated=(0, 1, 2),
                         model=_model_overrides(model))


def input_grid(levels, actuated=(0, 1, 2, 3)) -> torch.Tensor:
    """All combinations of ``levels`` on the actuated inputs, lexicographic (first input slowest).

    Returns (len(levels)^len(actuated), 4) [N], float64.
    """
    levels = torch.as_tensor(levels, dtype=torch.float64)
    combos = torch.cartesian_prod(*[levels] * len(actuated)).reshape(-1, len(actuated))
    u = torch.zeros(len(combos), 4, dtype=torch.float64)
    u[:, list(actuated)] = combos
    return u


@dataclass
class Dataset:
    """A generated dataset: arrays (numpy) and the configuration that produced them.

    Arrays: u (N, 4) [N]; q (N, n); lam (N, n_c); converged (N,) bool; E_phys_norm, e_norm (N,);
    iterations (N,); markers (N, 8, 3) [m]; tendon_lengths (N, 8) [m] (CR1 0/90/180/270 deg, then
    CR2's); accepted (N,) bool = converged and both norms below accept_tol.
    """

    config: DatasetConfig
    arrays: dict[str, np.ndarray]
    meta: dict = field(default_factory=dict)

    def __getattr__(self, name):
        arrays = self.__dict__.get("arrays", {})
        if name in arrays:
            return arrays[name]
        raise AttributeError(name)

    @property
    def accepted(self) -> np.ndarray:
        """(N,) bool: converged and both residual norms below ``accept_tol``."""
        a = self.arrays
        tol = self.config.accept_tol
        return a["converged"] & (a["E_phys_norm"] < tol) & (a["e_norm"] < tol)

    def __len__(self) -> int:
        return len(self.arrays["u"])


def array_checksums(arrays: dict[str, np.ndarray]) -> dict[str, str]:
    """SHA-256 (hex) of each array's bytes (C order), by name: the ``checksums`` of a dataset's meta,
    which :func:`load_dataset` compares with the arrays it reads."""
    return {k: hashlib.sha256(np.ascontiguousarray(v).tobytes()).hexdigest() for k, v in arrays.items()}


def generate_dataset(config: DatasetConfig, progress: bool = True) -> Dataset:
    """Solve the equilibria of every input of ``config``'s grid and collect what the study needs."""
    import time

    from ..model.platform import make_platform
    from ..solve.equilibrium import solve_equilibrium

    model = make_platform(**dict(config.model))
    u = input_grid(config.levels, config.actuated)
    t0 = time.perf_counter()
    sol = solve_equilibrium(model, u, tol=config.solver_tol, progress=progress, warn=False)
    wall = time.perf_counter() - t0
    with torch.no_grad():
        arrays = {
            "u": u.numpy(), "q": sol.q.numpy(), "lam": sol.lam.numpy(), "converged": sol.converged.numpy(),
            "E_phys_norm": sol.E_phys_norm.numpy(), "e_norm": sol.e_norm.numpy(),
            "iterations": sol.iterations.numpy(), "markers": model.markers(sol.q).numpy(),
            "tendon_lengths": model.tendon_lengths(sol.q).numpy(),
        }
    meta = {"config": config.to_dict(), "digest": config.digest(), "code_version": code_version(),
            "torch": torch.__version__, "n": model.n, "n_c": model.n_c, "generation_seconds": wall,
            "checksums": array_checksums(arrays)}
    return Dataset(config, arrays, meta)


def save_dataset(ds: Dataset) -> Path:
    """Write ``ds`` atomically to its cache path; an interrupted write leaves no file behind."""
    return paths.atomic_write(ds.config.path(),
                              lambda fh: np.savez(fh, meta=np.array(json.dumps(ds.meta)), **ds.arrays))


def load_dataset(config: DatasetConfig, path: Path | None = None) -> Dataset:
    """Load the dataset of ``config``, checking that the file matches it and is intact.

    Raises :class:`DatasetError` for a missing array, a checksum mismatch or a file written for
    another configuration or code version; ``FileNotFoundError`` when there is no file.
    """
    path = config.path() if path is None else Path(path)
    try:
        with np.load(path, allow_pickle=False) as f:
            meta = json.loads(str(f["meta"]))
            arrays = {k: f[k] for k in ARRAYS}
    except FileNotFoundError:
        raise
    except Exception as exc:  # truncated zip, missing key, bad JSON
        raise DatasetError(f"{path}: unreadable or incomplete dataset file ({exc})") from exc
    if meta.get("digest") != config.digest():
        raise DatasetError(f"{path}: written for configuration {meta.get('digest')}, asked for {config.digest()} "
                           f"({config.name}); regenerate it")
    if array_checksums(arrays) != meta.get("checksums"):
        raise DatasetError(f"{path}: checksum mismatch, the file is corrupted; delete it and regenerate")
    return Dataset(config, arrays, meta)


def load_or_generate(config: DatasetConfig, progress: bool = True) -> tuple[Dataset, bool]:
    """The cached dataset of ``config`` if its file exists, else a newly generated one (saved).

    Returns (dataset, reused). A cached file that is corrupted or does not match raises
    :class:`DatasetError` naming it (delete it to regenerate); it is never served. Stale partial
    files of interrupted runs are removed first; those of a live process (another generation of
    the same dataset, still writing) are left to it (:func:`ccrlib.paths.remove_stale_partials`).
    """
    path = config.path()
    paths.remove_stale_partials(path)
    # Versions before atomic_write named partial files ``<stem>.<random>.partial``; nothing that
    # writes ``path`` now uses such a name (an older version has another digest, so another path).
    for legacy in path.parent.glob(glob.escape(path.stem) + ".*.partial"):
        if not legacy.name.startswith(path.name + "."):
            legacy.unlink(missing_ok=True)
    if path.exists():
        return load_dataset(config), True
    ds = generate_dataset(config, progress=progress)
    save_dataset(ds)
    return ds, False


def split_indices(n: int, fractions=(0.70, 0.15, 0.15), seed: int = 0) -> dict[str, np.ndarray]:
    """A deterministic random partition of range(n) into train / validation / test (sorted indices).

    The simulation study's full-data PINN (notebook 04) trains on "train", selects on "validation",
    and is evaluated on "test", from which the solver benchmark's 30 inputs are also drawn.
    """
    if not (len(fractions) == 3 and abs(sum(fractions) - 1) < 1e-12 and min(fractions) > 0):
        raise ValueError(f"fractions must be three positive numbers summing to 1, got {fractions}")
    perm = np.random.default_rng(seed).permutation(n)
    n_train = int(round(fractions[0] * n))
    n_val = int(round(fractions[1] * n))
    parts = perm[:n_train], perm[n_train:n_train + n_val], perm[n_train + n_val:]
    return {k: np.sort(p) for k, p in zip(("train", "validation", "test"), parts)}


def benchmark_inputs(per_kind: int = 10, seed: int = 0) -> dict[str, np.ndarray]:
    """The 30 solver-benchmark configurations (Sec. IV-C), deterministic, from the 11^4 test split.

    Returns {"index": indices into the 11^4 grid (30,), "u": inputs (30, 4), "kind": labels (30,)}:
    ``per_kind`` high-input-norm cases (the largest ||u||_2 of the test split), ``per_kind``
    boundary cases (some |u_k| = 5 N, the others spread over the rest of the range) and
    ``per_kind`` interior cases (all |u_k| <= 3 N), each picked evenly along the test split.
    """
    u = input_grid(tuple(float(v) for v in range(-5, 6))).numpy()
    test = split_indices(len(u), seed=seed)["test"]
    norm = np.linalg.norm(u[test], axis=1)
    high = test[np.argsort(-norm, kind="stable")[:per_kind]]
    rest = np.setdiff1d(test, high)
    boundary_pool = rest[np.abs(u[rest]).max(axis=1) == 5]
    interior_pool = rest[np.abs(u[rest]).max(axis=1) <= 3]

    def spread(pool):
        return pool[np.linspace(0, len(pool) - 1, per_kind).round().astype(int)]

    index = np.concatenate([spread(interior_pool), high, spread(boundary_pool)])
    kind = np.array(["interior"] * per_kind + ["high norm"] * per_kind + ["boundary"] * per_kind)
    return {"index": index, "u": u[index], "kind": kind}
