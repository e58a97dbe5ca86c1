"""Experimental recordings of the platform: the file format, its loader and writer, and the splits.

The paper's Sec. V fine-tunes on 817 static configurations measured with a Vicon system. Those
measurements are not public. This module defines the recording format a lab writes, a loader that
validates it and expresses the markers relative to the zero-input configuration (eq. 32), the
writer, the protocol's quantities (the experimental input grid, the pairs' tendon displacements
that the motors are driven to) and the partition of a recording into training, validation and test
(whole inputs only, in the paper's proportions). It is all a lab with real recordings needs; the
synthetic hardware proxy that stands in for them here (:mod:`ccrlib.data.proxy`) writes its
recordings through :func:`write_recording` and marks them ``synthetic: true`` in the file header,
which :attr:`Recording.synthetic` reports.

Recording format (``ccr-recording/1``), CSV, one row per static measurement:

- optional header lines ``# key: value`` (``format``, ``synthetic``, ``description``, ...);
- ``input_id``: the commanded input's identifier on the experimental grid, ``G0000`` ... (the
  index into :func:`experimental_inputs`, u1 slowest); the repeats of one input share it;
- ``repeat``: 0, 1, ... per measurement of the same input;
- ``u1_N`` ... ``u4_N``: the commanded antagonistic-pair inputs [N] (u4 = 0: three actuated pairs);
- ``dl1_mm`` ... ``dl3_mm``: the actuated pairs' tendon displacements [mm] relative to the
  zero-input configuration (:func:`pair_displacements`), as sent to the motors;
- ``CR1_M1_x_mm``, ``CR1_M1_y_mm``, ``CR1_M1_z_mm``, ..., ``CR2_M4_z_mm``: the eight markers' measured
  positions [mm] in the base frame (world frame of the model: x from CR1's base to CR2's, z up).

Rows whose commanded input is zero are the zero-input measurements; their mean is the reference
of eq. (32). Extra columns (time stamps, say) are allowed and ignored.

The file is UTF-8 text, ``,``-separated, ``.`` as the decimal point; a UTF-8 byte-order mark
(Excel's "CSV UTF-8") and blank lines at the end are accepted. :func:`load_recording` says what
is wrong with anything else (another encoding or separator, a value in another unit, ...).
"""

from __future__ import annotations

import codecs
import csv
import dataclasses
import io
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from .. import paths

__all__ = ["FORMAT", "MARKER_NAMES", "RECORDING_COLUMNS", "PAPER_LEVELS", "RecordingError", "Recording",
           "pair_displacements", "experimental_inputs", "input_identifier", "load_recording", "write_recording",
           "group_split", "split_sizes", "PAPER_SPLIT"]

#: The format version that :func:`write_recording` writes and :func:`load_recording` reads.
FORMAT = "ccr-recording/1"
MARKER_NAMES = tuple(f"CR{a}_M{m}" for a in (1, 2) for m in range(1, 5))
_U_COLS = tuple(f"u{k}_N" for k in range(1, 5))
_DL_COLS = tuple(f"dl{k}_mm" for k in range(1, 4))
_MARKER_COLS = tuple(f"{name}_{c}_mm" for name in MARKER_NAMES for c in "xyz")
RECORDING_COLUMNS = ("input_id", "repeat", *_U_COLS, *_DL_COLS, *_MARKER_COLS)
#: The paper's input levels [N] on each actuated pair (Sec. V): u1..u3 in {-5, ..., 5}.
PAPER_LEVELS = tuple(float(v) for v in range(-5, 6))


class RecordingError(ValueError):
    """A recording file that does not follow the format; the message names the line and column."""


# -- quantities of the protocol ------------------------------------------------------------------
def pair_displacements(model, q: torch.Tensor, q_zero: torch.Tensor) -> torch.Tensor:
    """Tendon displacement of each antagonistic pair relative to the zero-input configuration [m].

    Delta l_k = -((l_+ - l_+^0) - (l_- - l_-^0)) / 2 for pair k, l_+ the 0 (or 90) deg tendon that a
    positive u_k pulls and l_- its antagonist: positive when the motor reels the 0/90 deg tendon in.
    One servo spool drives both tendons of a pair, so the half-difference is what it displaces.

    For any description: input k's l_+ is its tendon of sign +1, l_- its tendon of sign -1 (each
    input must drive one of each).

    Args:
        q: configurations (..., n); q_zero: the zero-input configuration (n,).

    Returns:
        (..., n_u) [m], pairs in the order of u (CR1 0/180, CR1 90/270, CR2 0/180, CR2 90/270).
    """
    plus, minus = _antagonistic_pairs(model)
    d = model.tendon_lengths(q) - model.tendon_lengths(q_zero)          # (..., T)
    return -(d[..., plus] - d[..., minus]) / 2


def _antagonistic_pairs(model) -> tuple[list[int], list[int]]:
    """Per input, the index of its sign +1 tendon and of its sign -1 tendon."""
    tendons = model.description.tendons
    plus, minus = [], []
    for name in model.input_names:
        p = [j for j, t in enumerate(tendons) if t.input == name and t.sign > 0]
        m = [j for j, t in enumerate(tendons) if t.input == name and t.sign < 0]
        if len(p) != 1 or len(m) != 1:
            raise ValueError(f"pair_displacements needs one tendon of each sign per input; input {name!r} drives "
                             f"{len(p)} of sign +1 and {len(m)} of sign -1")
        plus += p
        minus += m
    return plus, minus


def experimental_inputs(levels=PAPER_LEVELS) -> torch.Tensor:
    """The experimental grid: u1..u3 on ``levels``, u4 = 0. (len(levels)^3, 4) [N].

    Three actuated pairs: this study's reading of the paper's Sec. V, whose 1331 = 11^3 pretraining
    configurations and 55 208-parameter network both imply a 3-dimensional input.
    """
    from .datasets import input_grid

    return input_grid(levels, actuated=(0, 1, 2))


def input_identifier(index: int) -> str:
    """The recording's ``input_id`` of grid input ``index``: ``G0000``, ``G0001``, ..."""
    return f"G{int(index):04d}"


# -- recordings ----------------------------------------------------------------------------------
@dataclass
class Recording:
    """Static measurements of the platform, in SI units, with the zero-input reference (eq. 32).

    Arrays (N rows): input_id (N,) str; grid_index (N,) int; repeat (N,) int; u (N, 4) [N];
    dl (N, 3) [m]; markers (N, 8, 3) [m]. reference (8, 3) [m]: mean marker positions of the
    zero-input rows. meta: the header's ``key: value`` lines.
    """

    input_id: np.ndarray
    grid_index: np.ndarray
    repeat: np.ndarray
    u: np.ndarray
    dl: np.ndarray
    markers: np.ndarray
    reference: np.ndarray
    meta: dict = field(default_factory=dict)
    source: str = ""

    def __len__(self) -> int:
        return len(self.u)

    @property
    def dp(self) -> np.ndarray:
        """Marker displacements relative to the zero-input configuration, eq. (32). (N, 8, 3) [m]."""
        return self.markers - self.reference

    @property
    def synthetic(self) -> bool:
        """True when the file says it was written by a simulator (the hardware proxy)."""
        return str(self.meta.get("synthetic", "false")).strip().lower() in ("true", "1", "yes")

    def subset(self, rows) -> "Recording":
        """The rows ``rows`` (index array), with the same reference and meta."""
        rows = np.asarray(rows)
        return dataclasses.replace(self, input_id=self.input_id[rows], grid_index=self.grid_index[rows],
                                   repeat=self.repeat[rows], u=self.u[rows], dl=self.dl[rows],
                                   markers=self.markers[rows])


def _fail(line: int | None, column: str | None, message: str, source: str):
    where = ", ".join(x for x in (f"line {line}" if line else "", f"column {column!r}" if column else "") if x)
    raise RecordingError(f"{source}: {where + ': ' if where else ''}{message}")


def load_recording(path, levels=PAPER_LEVELS) -> Recording:
    """Read and validate a recording (format in the module docstring); markers relative to u = 0.

    Args:
        path: the CSV file.
        levels: the experimental grid's input levels [N], which the ``input_id`` values index.

    Returns:
        a :class:`Recording` in SI units.

    Raises:
        RecordingError naming the line and column of the first problem: a missing or duplicated
        column, a column in the wrong unit, a non-numeric or missing value (a missing marker),
        an unknown input identifier, commanded inputs that do not match it, a duplicated
        (input_id, repeat), no zero-input measurement, another format version in the header,
        the zero input's tendon displacements not zero, repeats of one input with different
        commanded displacements, values whose size says they are in another unit (tendon
        displacements above 5 mm, or all below 1e-3 mm while the markers move by millimetres:
        metres under ``dl*_mm``), text that is not UTF-8 (the line of the first bad byte), a
        ``;`` or tab separator, or a blank line between measurements. A UTF-8 byte-order mark
        and blank lines at the end are accepted.
    """
    path = Path(path)
    src = str(path)
    text = _read_text(path.read_bytes(), src)
    meta, body, first_line = {}, [], None
    for number, line in enumerate(text.splitlines(), start=1):
        if first_line is None and line.startswith("#"):
            key, _, value = line[1:].partition(":")
            if key.strip():
                meta[key.strip()] = value.strip()
            if key.strip() == "format" and value.strip() != FORMAT:
                _fail(number, None, f"format {value.strip()!r}; this loader reads {FORMAT!r}", src)
            continue
        if first_line is None:
            if not line.strip():
                continue
            first_line = number
        body.append(line)
    if first_line is None:
        _fail(None, None, "no header row (the file is empty)", src)
    while not body[-1].strip():           # blank lines at the end (editors and spreadsheets add them)
        body.pop()
    rows = list(csv.reader(io.StringIO("\n".join(body))))
    header = [h.strip() for h in rows[0]]
    if "input_id" not in header:
        for sep, name in ((";", "';'"), ("\t", "a tab")):
            if "input_id" in (h.strip().strip('"') for h in body[0].split(sep)):
                _fail(first_line, None, f"the file seems to use {name} as separator; expected ',' "
                      "(and '.' as the decimal point)", src)
    seen = {}
    for pos, name in enumerate(header):
        if name in seen:
            _fail(first_line, name, f"duplicated column (positions {seen[name] + 1} and {pos + 1})", src)
        seen[name] = pos
    for name in RECORDING_COLUMNS:
        if name not in seen:
            stem = name.rsplit("_", 1)[0] + "_"
            near = [h for h in header if h.startswith(stem)] if name not in ("input_id", "repeat") else []
            hint = f" (found {near}: {name.rsplit('_', 1)[1]} expected)" if near else ""
            _fail(first_line, name, f"missing column{hint}", src)
    grid = experimental_inputs(levels).numpy()
    n_rows = len(rows) - 1
    ids, index, repeat = [], np.zeros(n_rows, dtype=int), np.zeros(n_rows, dtype=int)
    values = np.zeros((n_rows, len(_U_COLS) + len(_DL_COLS) + len(_MARKER_COLS)))
    numeric = _U_COLS + _DL_COLS + _MARKER_COLS
    first_of: dict[tuple[str, int], int] = {}
    for r, row in enumerate(rows[1:]):
        line = first_line + 1 + r
        if not body[r + 1].strip():
            _fail(line, None, "a blank line among the measurements (only blank lines at the end are allowed)", src)
        if len(row) != len(header):
            sep = next((f" (the line seems to use {name} as separator; expected ',')" for c, name in
                        ((";", "';'"), ("\t", "a tab")) if len(body[r + 1].split(c)) == len(header)), "")
            _fail(line, None, f"{len(row)} fields, the header has {len(header)}{sep}", src)
        iid = row[seen["input_id"]].strip()
        if not (len(iid) == 5 and iid[0] == "G" and iid[1:].isascii() and iid[1:].isdigit()
                and int(iid[1:]) < len(grid)):
            _fail(line, "input_id", f"unknown input identifier {iid!r} (the grid has G0000 to "
                  f"{input_identifier(len(grid) - 1)})", src)
        rep = row[seen["repeat"]].strip()
        if not (rep.isascii() and rep.isdigit()):
            _fail(line, "repeat", f"{rep!r} is not a non-negative integer", src)
        key = (iid, int(rep))
        if key in first_of:
            _fail(line, "repeat", f"duplicate measurement {iid} repeat {rep} (also on line {first_of[key]})", src)
        first_of[key] = line
        for c, name in enumerate(numeric):
            raw = row[seen[name]].strip()
            try:
                v = float(raw)
            except ValueError:
                v = None
            if v is None or not math.isfinite(v):
                if name in _MARKER_COLS and (raw == "" or raw.lower() in ("nan", "na", "none")):
                    _fail(line, name, f"missing marker {name.rsplit('_', 2)[0]} (empty or NaN value)", src)
                _fail(line, name, f"{raw!r} is not a finite number", src)
            values[r, c] = v
        ids.append(iid)
        index[r], repeat[r] = int(iid[1:]), int(rep)
        u_row = values[r, :4]
        if not np.allclose(u_row, grid[index[r]], atol=1e-9):
            _fail(line, "u1_N", f"commanded inputs {u_row.tolist()} do not match {iid} = {grid[index[r]].tolist()}",
                  src)
    if n_rows == 0:
        _fail(first_line, None, "no measurements after the header", src)
    u = grid[index]                       # the commanded inputs, exactly (checked against the file above)
    dl = 1e-3 * values[:, 4:7]
    markers = 1e-3 * values[:, 7:].reshape(-1, 8, 3)
    zero = np.all(u == 0, axis=1)
    if not zero.any():
        _fail(None, None, "no zero-input measurement (all u = 0): eq. (32) needs the zero-input markers", src)
    _check_plausible(index, dl, markers, zero, first_line, src)
    return Recording(np.array(ids), index, repeat, u, dl, markers, markers[zero].mean(axis=0), meta, src)


def _read_text(raw: bytes, src: str) -> str:
    """The file's bytes as text: UTF-8, with or without Excel's byte-order mark."""
    if raw.startswith(codecs.BOM_UTF8):
        raw = raw[len(codecs.BOM_UTF8):]
    if raw.startswith((codecs.BOM_UTF16_LE, codecs.BOM_UTF16_BE)):
        _fail(1, None, "the file is UTF-16 text (Excel's \"Unicode Text\"); the loader reads UTF-8 "
              "(in Excel: save as \"CSV UTF-8\")", src)
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        before = raw[:exc.start].decode("utf-8").splitlines(keepends=True)
        line = len(before) + (1 if not before or before[-1].endswith(("\n", "\r")) else 0)
        column = len(before[-1]) + 1 if before and line == len(before) else 1
        _fail(line, None, f"byte 0x{raw[exc.start]:02x} (character {column}) is not UTF-8; the loader reads "
              "UTF-8 text (in Excel: save as \"CSV UTF-8\")", src)


# Tendon displacements in metres under the ``dl*_mm`` headers (1000 times too small) are told
# from true millimetres by the markers: on this platform a marker at station s moves at most about
# s / r_t ~ 0.4 m / 1.8 mm ~ 220 times its arm's pair displacement (bending: stroke = r_t theta,
# marker displacement ~ s theta). The hardware proxy's paper-grid recording has strokes up to
# 0.023 mm for markers moving up to 1.65 mm (median 0.89 mm per input), a ratio of 72; the same file
# in metres has strokes below 3e-5 "mm". So markers that typically move by more than
# _DL_CHECK_MARKER_MOVE need strokes of at least 0.5 mm / 220 = 2.3e-3 mm somewhere in the file,
# and a file whose strokes all stay below _DL_MIN_MAX_STROKE (1e-3 mm) is in another unit. Where
# the markers barely move (small inputs, inside the friction deadband), nothing is concluded.
_DL_MIN_MAX_STROKE = 1e-6                   # [m]: 1e-3 mm
_DL_CHECK_MARKER_MOVE = 0.5e-3              # [m]: median over the moved inputs of the largest marker move


def _check_plausible(index, dl, markers, zero, first_line: int, src: str) -> None:
    """Catch values in the wrong unit under the right header, and broken invariants of the format:
    the zero input's tendon displacements are 0 and every repeat of an input has the same
    (commanded) displacements."""
    def line(row) -> int:
        return first_line + 1 + int(row)

    big = np.flatnonzero(np.abs(dl).max(axis=1) > 5e-3)
    if len(big):
        _fail(line(big[0]), "dl1_mm", f"a tendon displacement of {1e3 * np.abs(dl[big[0]]).max():g} mm: "
              "more than 5 mm, is the file in micrometres?", src)
    moved = np.flatnonzero(~zero)
    if len(moved):
        move = np.linalg.norm(markers[moved] - markers[zero].mean(axis=0), axis=-1).max(axis=1)   # (M,) [m]
        stroke = np.abs(dl[moved]).max()
        if np.median(move) > _DL_CHECK_MARKER_MOVE and stroke < _DL_MIN_MAX_STROKE:
            _fail(line(moved[np.argmax(move)]), "dl1_mm",
                  f"tendon displacements of at most {1e3 * stroke:.3g} mm while the markers move by "
                  f"{1e3 * np.median(move):.3g} mm (median over the non-zero inputs): a marker moves at most about "
                  "220 times its arm's stroke on this platform, so the strokes cannot be that small; "
                  "are the dl columns in metres? (mm expected)", src)
    off = np.flatnonzero(zero & (np.abs(dl).max(axis=1) > 1e-9))
    if len(off):
        _fail(line(off[0]), "dl1_mm", "the zero input's tendon displacements must be 0 (they are relative to it)", src)
    for g in np.unique(index):
        rows = np.flatnonzero(index == g)
        differ = rows[np.abs(dl[rows] - dl[rows[0]]).max(axis=1) > 1e-9]
        if len(differ):
            _fail(line(differ[0]), "dl1_mm", f"repeats of {input_identifier(g)} have different commanded tendon "
                  f"displacements (first on line {line(rows[0])})", src)
    extent = np.abs(markers).max()
    if extent > 2.0 or extent < 5e-3:
        _fail(None, _MARKER_COLS[0], f"marker positions up to {1e3 * extent:g} mm: the platform spans about 630 mm; "
              "is the file in metres or micrometres?", src)


def write_recording(path, input_index, repeat, u, dl, markers, meta: dict) -> Path:
    """Write a recording atomically (:func:`ccrlib.paths.atomic_write`), as UTF-8.

    Args:
        input_index (N,) grid indices; repeat (N,); u (N, 4) [N]; dl (N, 3) [m]; markers (N, 8, 3) [m];
        meta: header lines (``format`` is added).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    out = io.StringIO()
    for key, value in {"format": FORMAT, **meta}.items():
        out.write(f"# {key}: {value}\n")
    w = csv.writer(out, lineterminator="\n")
    w.writerow(RECORDING_COLUMNS)
    markers = np.asarray(markers).reshape(len(u), 24)
    for k in range(len(u)):
        w.writerow([input_identifier(input_index[k]), int(repeat[k]), *[f"{v:.6g}" for v in u[k]],
                    *[f"{1e3 * v:.12f}" for v in dl[k]], *[f"{1e3 * v:.6f}" for v in markers[k]]])
    return paths.atomic_write(path, out.getvalue())             # UTF-8, the umask's permissions


PAPER_SPLIT = (571, 122, 124)       # the paper's partition of its 817 recordings (Sec. V-D)


def split_sizes(n: int, like=PAPER_SPLIT) -> tuple[int, int, int]:
    """(train, validation, test) row counts for ``n`` rows in the proportions of ``like``."""
    total = sum(like)
    val, test = round(n * like[1] / total), round(n * like[2] / total)
    return n - val - test, val, test


def group_split(groups, sizes, seed: int = 0, keep_in_first=None) -> dict[str, np.ndarray]:
    """Partition rows into train / validation / test of exactly ``sizes`` rows, whole groups only.

    Repeated measurements of one input share a group and so always land in one partition (Sec. V-D).
    Groups are taken in a seeded random order; validation and test are filled first, each with the
    groups that still fit, and the rest is training.

    Args:
        groups: (N,) group label of each row (the input identifier); a row per group for no groups.
        sizes: (n_train, n_validation, n_test), summing to N.
        keep_in_first: optional group label always kept in training (the zero-input reference).

    Returns:
        {"train", "validation", "test"}: sorted row indices.

    Raises:
        ValueError when the sizes do not sum to N or cannot be met with whole groups.
    """
    groups = np.asarray(groups)
    if sum(sizes) != len(groups) or min(sizes) < 0:
        raise ValueError(f"sizes {tuple(sizes)} must be non-negative and sum to the {len(groups)} rows")
    labels, inverse, counts = np.unique(groups, return_inverse=True, return_counts=True)
    order = np.random.default_rng(seed).permutation(len(labels))
    free = np.ones(len(labels), dtype=bool)
    if keep_in_first is not None:
        free[labels == keep_in_first] = False
    assigned = {}
    for part, target in (("test", sizes[2]), ("validation", sizes[1])):
        chosen, total = [], 0
        for g in order:
            if free[g] and total + counts[g] <= target:
                chosen.append(g)
                total += counts[g]
                free[g] = False
            if total == target:
                break
        if total != target:
            raise ValueError(f"cannot fill the {part} partition with exactly {target} rows from whole groups")
        assigned[part] = np.isin(inverse, chosen)
    train = ~(assigned["test"] | assigned["validation"])
    return {"train": np.flatnonzero(train), "validation": np.flatnonzero(assigned["validation"]),
            "test": np.flatnonzero(assigned["test"])}
