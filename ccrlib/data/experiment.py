"""Experimental recordings of the platform: the file format, its loader, and a synthetic hardware proxy.

The paper's Sec. V fine-tunes on 817 static configurations measured with a Vicon system. Those
measurements are not public. This module defines the recording format a lab writes, a loader that
validates it and expresses the markers relative to the zero-input configuration (eq. 32), and a
**hardware proxy** (:class:`HardwareProxy`): a synthetic "physical platform" that differs from the
nominal model the way a real one does, driven and measured by the paper's protocol. Everything the
proxy writes is marked ``synthetic: true`` in the file header, and :attr:`Recording.synthetic` says so.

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
import hashlib
import io
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from .. import paths

__all__ = ["MARKER_NAMES", "RECORDING_COLUMNS", "RecordingError", "Recording", "pair_displacements",
           "experimental_inputs", "input_identifier", "load_recording", "write_recording", "group_split",
           "split_sizes", "PAPER_SPLIT",
           "HardwareProxy", "proxy_model", "proxy_path", "record_proxy", "load_or_record_proxy"]

_F64 = torch.float64
FORMAT = "ccr-recording/1"
MARKER_NAMES = tuple(f"CR{a}_M{m}" for a in (1, 2) for m in range(1, 5))
_U_COLS = tuple(f"u{k}_N" for k in range(1, 5))
_DL_COLS = tuple(f"dl{k}_mm" for k in range(1, 4))
_MARKER_COLS = tuple(f"{name}_{c}_mm" for name in MARKER_NAMES for c in "xyz")
RECORDING_COLUMNS = ("input_id", "repeat", *_U_COLS, *_DL_COLS, *_MARKER_COLS)
PAPER_LEVELS = tuple(float(v) for v in range(-5, 6))


class RecordingError(ValueError):
    """A recording file that does not follow the format; the message names the line and column."""


# -- quantities of the protocol ------------------------------------------------------------------
def pair_displacements(model, q: torch.Tensor, q_zero: torch.Tensor) -> torch.Tensor:
    """Tendon displacement of each antagonistic pair relative to the zero-input configuration [m].

    Delta l_k = -((l_+ - l_+^0) - (l_- - l_-^0)) / 2 for pair k, l_+ the 0 (or 90) deg tendon that a
    positive u_k pulls and l_- its antagonist: positive when the motor reels the 0/90 deg tendon in.
    One servo spool drives both tendons of a pair, so the half-difference is what it displaces.

    Args:
        q: configurations (..., n); q_zero: the zero-input configuration (n,).
    Returns:
        (..., 4) [m], pairs in the order of u (CR1 0/180, CR1 90/270, CR2 0/180, CR2 90/270).
    """
    d = model.tendon_lengths(q) - model.tendon_lengths(q_zero)          # (..., 2, 4)
    return (-(d[..., :2] - d[..., 2:]) / 2).reshape(*d.shape[:-2], 4)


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


# -- the hardware proxy ----------------------------------------------------------------------------
@dataclass(frozen=True)
class HardwareProxy:
    """A synthetic physical platform: the nominal model with the mismatches of a real one.

    Every number is a choice of this study (the paper gives none); each says why a real platform
    would differ from the nominal model (the defaults of ``PlatformParameters``) by about that much.

    Material and geometry (the "real" rods):
        resolved_arm_order, resolved_object_order: the real rods are continua; the proxy resolves
            their strains with cubic (arms) and quadratic (object) Legendre bases, which is within
            0.02 mm of the converged model, where the nominal 16-coordinate model is about 0.7 mm
            off in marker displacement (notebook 01).
        arm_stiffness_factor: effective bending stiffness of the arms relative to E = 207 GPa: spring
            steel's modulus varies by a few percent, and the glued spacer disks stiffen short stretches.
        arm_density_factor: the effective density 39317 kg/m^3 lumps markers, glue and disks; a
            weighing error of a few percent.
        object_youngs_modulus [Pa]: Nitinol's modulus depends on its phase (about 40-75 GPa); the
            nominal model takes 50 GPa.
        tendon_offset [m]: radial tendon offset; the spacer disks' holes are drilled to about 0.1 mm.
        base_separation [m]: the base plates are mounted to about a millimetre.
    Actuation (the paper's protocol: the motors are driven to the tendon displacements that the
    nominal model computes for the commanded u):
        tendon_compliance [m/N]: series compliance of tendon, crimps and spool, per pair: part of
            each commanded stroke stretches the tendon instead of bending the arm, so the tension
            comes out lower than the nominal u. A Kevlar thread half a metre long is about 15x
            more compliant still; at this platform's tendon strokes (at most about 23 micrometres
            for 5 N) that would leave almost no tension, so the proxy takes a moderate value, with
            which roughly a third (out-of-plane pairs) to a half (in-plane pairs) of the tension
            is lost.
        friction_deadband [N]: Coulomb friction of the tendons in the spacer-disk holes; the first
            ~0.2 N of tension moves nothing.
        stroke_repeatability [m]: standard deviation of the realised stroke between repeats (servo
            positioning), per pair.
    Measurement (Vicon):
        marker_offset [m]: the reflective spheres sit on the spacer disks, off the backbone axis, in
            a random direction of the cross-section per marker; the model's markers are on the axis.
        marker_station_error [m]: standard deviation of the markers' stations along the backbone.
        frame_rotation_deg, frame_translation [m]: registration error of the Vicon frame defined by
            three base-plate markers.
        marker_noise [m]: standard deviation of each coordinate of each measurement.
    Protocol:
        n_rows: valid measurements (the paper's 817); n_zero: measurements of the zero input (the
            reference of eq. 32); n_repeated: inputs measured twice; seed: every random draw.
    """

    resolved_arm_order: int = 3
    resolved_object_order: int = 2
    arm_stiffness_factor: float = 0.93
    arm_density_factor: float = 1.04
    object_youngs_modulus: float = 45e9
    tendon_offset: float = 1.9e-3
    base_separation: float = 0.6305
    tendon_compliance: float = 2.0e-6
    friction_deadband: float = 0.2
    stroke_repeatability: float = 0.2e-6
    marker_offset: float = 5e-3
    marker_station_error: float = 3e-3
    frame_rotation_deg: float = 0.3
    frame_translation: float = 0.5e-3
    marker_noise: float = 0.05e-3
    n_rows: int = 817
    n_zero: int = 5
    n_repeated: int = 110
    seed: int = 0

    def mismatch_table(self, nominal) -> list[dict]:
        """Rows (quantity, nominal, proxy, kind) for the notebook's table of mismatches."""
        p = nominal.params
        return [
            {"kind": "model", "quantity": "strain resolution (arm / object Legendre order)",
             "nominal": f"{p.arm_order} / {p.object_order}",
             "proxy": f"{self.resolved_arm_order} / {self.resolved_object_order}"},
            {"kind": "material", "quantity": "arm Young's modulus [GPa]", "nominal": f"{p.arm_youngs_modulus / 1e9:g}",
             "proxy": f"{self.arm_stiffness_factor * p.arm_youngs_modulus / 1e9:.4g}"},
            {"kind": "material", "quantity": "arm effective density [kg/m^3]", "nominal": f"{p.arm_density:g}",
             "proxy": f"{self.arm_density_factor * p.arm_density:.6g}"},
            {"kind": "material", "quantity": "object Young's modulus [GPa]",
             "nominal": f"{p.object_youngs_modulus / 1e9:g}", "proxy": f"{self.object_youngs_modulus / 1e9:g}"},
            {"kind": "geometry", "quantity": "tendon offset [mm]", "nominal": f"{1e3 * p.tendon_offset:g}",
             "proxy": f"{1e3 * self.tendon_offset:g}"},
            {"kind": "geometry", "quantity": "base separation [mm]", "nominal": f"{1e3 * p.base_separation:g}",
             "proxy": f"{1e3 * self.base_separation:g}"},
            {"kind": "actuation", "quantity": "tendon series compliance [um/N]", "nominal": "0",
             "proxy": f"{1e6 * self.tendon_compliance:g}"},
            {"kind": "actuation", "quantity": "friction deadband [N]", "nominal": "0",
             "proxy": f"{self.friction_deadband:g}"},
            {"kind": "actuation", "quantity": "stroke repeatability [um]", "nominal": "0",
             "proxy": f"{1e6 * self.stroke_repeatability:g}"},
            {"kind": "measurement", "quantity": "marker offset from the axis [mm]", "nominal": "0",
             "proxy": f"{1e3 * self.marker_offset:g}"},
            {"kind": "measurement", "quantity": "marker station error (std) [mm]", "nominal": "0",
             "proxy": f"{1e3 * self.marker_station_error:g}"},
            {"kind": "measurement", "quantity": "Vicon frame rotation [deg] / translation [mm]", "nominal": "0 / 0",
             "proxy": f"{self.frame_rotation_deg:g} / {1e3 * self.frame_translation:g}"},
            {"kind": "measurement", "quantity": "marker noise (std per axis) [mm]", "nominal": "0",
             "proxy": f"{1e3 * self.marker_noise:g}"},
            {"kind": "protocol", "quantity": "measurements (zero input / inputs measured twice)", "nominal": "-",
             "proxy": f"{self.n_rows} ({self.n_zero} / {self.n_repeated})"},
        ]

    def digest(self, nominal, levels) -> str:
        from .datasets import code_version

        blob = json.dumps({"proxy": dataclasses.asdict(self), "nominal": dataclasses.asdict(nominal.params),
                           "levels": list(levels), "code": code_version(), "module": _source_hash()},
                          sort_keys=True, default=str)
        return hashlib.sha256(blob.encode()).hexdigest()[:12]


def _source_hash() -> str:
    return hashlib.sha256(Path(__file__).read_bytes()).hexdigest()[:16]


def proxy_model(proxy: HardwareProxy, nominal, stations=None):
    """The proxy's "real" rods: the nominal parameters with the proxy's material and geometry.

    ``stations`` (optional, 8 values [m]) are the markers' actual stations, CR1's four then CR2's;
    they are added to the integration grid of both arms, which only refines the integration.
    """
    from ..model.platform import make_platform

    p = dataclasses.asdict(nominal.params)
    p.update(arm_order=proxy.resolved_arm_order, object_order=proxy.resolved_object_order,
             arm_youngs_modulus=proxy.arm_stiffness_factor * nominal.params.arm_youngs_modulus,
             arm_density=proxy.arm_density_factor * nominal.params.arm_density,
             object_youngs_modulus=proxy.object_youngs_modulus, tendon_offset=proxy.tendon_offset,
             base_separation=proxy.base_separation)
    if stations is not None:
        p["marker_stations"] = tuple(float(x) for x in stations)
    return make_platform(**p)


def _rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    axis = axis / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K


def _deadband(t: torch.Tensor, width: float) -> torch.Tensor:
    return torch.sign(t) * torch.clamp(t.abs() - width, min=0.0)


def _measurement_rows(proxy: HardwareProxy, n_grid: int, zero_index: int, rng) -> tuple[np.ndarray, np.ndarray]:
    """Grid index and repeat number of every measurement, in a random recording order."""
    n_distinct = proxy.n_rows - proxy.n_zero - proxy.n_repeated       # non-zero inputs measured
    if n_distinct < proxy.n_repeated or n_distinct > n_grid - 1 or proxy.n_zero < 1:
        raise ValueError(f"{proxy.n_rows} measurements with {proxy.n_zero} zero-input and {proxy.n_repeated} "
                         f"repeated cannot be drawn from a grid of {n_grid} inputs")
    others = np.setdiff1d(np.arange(n_grid), [zero_index])
    chosen = rng.choice(others, size=n_distinct, replace=False)
    twice = rng.choice(chosen, size=proxy.n_repeated, replace=False)
    index = np.concatenate([np.full(proxy.n_zero, zero_index), chosen, twice])
    repeat = np.concatenate([np.arange(proxy.n_zero), np.zeros(n_distinct, int), np.ones(proxy.n_repeated, int)])
    order = rng.permutation(len(index))
    return index[order], repeat[order]


def record_proxy(proxy: HardwareProxy, nominal, levels=PAPER_LEVELS, path=None, progress: bool = False,
                 max_iter: int = 60, stroke_tol: float = 1e-11) -> Path:
    """Run the paper's protocol on the hardware proxy and write the recording (marked synthetic).

    1. Draw the measurements: ``n_zero`` of the zero input, the other inputs from the grid, some twice.
    2. For each commanded u, solve the nominal model and compute the pairs' tendon displacements
       (:func:`pair_displacements`): what the motors are driven to, and what the file records.
    3. On the proxy, find per measurement the pair tensions T for which the realised stroke
       (commanded + repeatability noise) equals the tendon's geometric displacement of the proxy's
       equilibrium under the friction-reduced tension plus the tendon's stretch, compliance x T.
       Solved by a fixed-point iteration with the proxy's zero-input stroke sensitivity, to
       ``stroke_tol`` [m].
    4. Measure: marker spheres off the axis at perturbed stations, in a misregistered Vicon frame,
       with noise.

    Returns the written path (``data/proxy-<hash>.csv`` unless ``path`` is given).
    """
    from .datasets import code_version
    from ..solve.equilibrium import solve_equilibrium

    rng = np.random.default_rng(proxy.seed)
    grid = experimental_inputs(levels)
    zero_index = int(np.flatnonzero((grid == 0).all(dim=1).numpy())[0])
    index, repeat = _measurement_rows(proxy, len(grid), zero_index, rng)
    u_cmd = grid[index]
    n_rows = len(index)

    # 2. The commands, from the nominal model.
    distinct, inverse = np.unique(index, return_inverse=True)
    nom = solve_equilibrium(nominal, grid[distinct], progress=progress, warn=False)
    nom0 = solve_equilibrium(nominal, torch.zeros(4, dtype=_F64), warn=False)
    if not (bool(nom.converged.all()) and bool(nom0.converged)):
        raise RuntimeError("record_proxy: the nominal model did not converge for every commanded input")
    with torch.no_grad():
        dl_cmd = pair_displacements(nominal, nom.q, nom0.q)[:, :3][inverse]           # (R, 3) [m]

    # 3. The proxy's response: strokes -> tensions -> equilibria.
    L = nominal.params.arm_length
    stations = np.clip(np.tile(nominal.params.marker_stations, 2) + rng.normal(0.0, proxy.marker_station_error, size=8),
                       0.05 * L, L)                                   # a sphere cannot sit beyond the tip
    model = proxy_model(proxy, nominal, stations)
    real0 = solve_equilibrium(model, torch.zeros(4, dtype=_F64), warn=False)
    stroke = dl_cmd + torch.as_tensor(rng.normal(0.0, proxy.stroke_repeatability, size=(n_rows, 3)))
    with torch.no_grad():
        # Stroke per newton of tension at zero input, from a +-1 N central difference per pair.
        unit = torch.cat([torch.eye(3, dtype=_F64), torch.zeros(3, 1, dtype=_F64)], dim=1)
        probe = solve_equilibrium(model, torch.cat([unit, -unit]), q0=real0, warn=False)
        d = pair_displacements(model, probe.q, real0.q)[:, :3]
        G_geo = (d[:3] - d[3:]).T / 2                                           # d(geometric stroke)/dT
        G = G_geo + proxy.tendon_compliance * torch.eye(3, dtype=_F64)
        T = torch.linalg.solve(G, stroke.T).T
        sol = real0
        for it in range(max_iter):
            u_eff = torch.cat([_deadband(T, proxy.friction_deadband), torch.zeros(n_rows, 1, dtype=_F64)], dim=1)
            sol = solve_equilibrium(model, u_eff, q0=sol if it else real0, warn=False)
            achieved = pair_displacements(model, sol.q, real0.q)[:, :3] + proxy.tendon_compliance * T
            miss = stroke - achieved
            if float(miss.abs().max()) < stroke_tol:
                break
            # Newton-like step: a pair inside the friction deadband has only the tendon's stretch as slope.
            # (Without compliance, the geometric slope is the only one there is.)
            moving = ((T.abs() > proxy.friction_deadband) | (proxy.tendon_compliance == 0)).to(_F64)
            slope = G_geo * moving[:, None, :] + proxy.tendon_compliance * torch.eye(3, dtype=_F64)
            T = T + torch.linalg.solve(slope, miss[..., None])[..., 0]
        else:
            raise RuntimeError(f"record_proxy: the stroke balance missed by up to {float(miss.abs().max()):.2e} m "
                               f"after {max_iter} iterations; nothing was written")
        if not bool(sol.converged.all()):
            raise RuntimeError(f"record_proxy: {int((~sol.converged).sum())} proxy equilibria did not converge")

        # 4. The measurement.
        markers = _marker_spheres(model, sol.q, stations, proxy, rng)
    axis = rng.normal(size=3)
    R = _rotation(axis, math.radians(proxy.frame_rotation_deg))
    t = rng.normal(size=3)
    t = proxy.frame_translation * t / np.linalg.norm(t)
    measured = markers @ R.T + t + rng.normal(0.0, proxy.marker_noise, size=markers.shape)

    meta = {"synthetic": "true",
            "description": "SYNTHETIC recording of the ccrlib hardware proxy (not measured data): "
                           "the nominal model with documented mismatches, driven by the paper's protocol",
            "generator": "ccrlib.data.experiment.record_proxy", "proxy": json.dumps(dataclasses.asdict(proxy)),
            "code_version": code_version(), "levels": json.dumps(list(levels)),
            "stroke_balance_max_miss_m": f"{float(miss.abs().max()):.3e}",
            "max_tension_N": f"{float(T.abs().max()):.4f}"}
    if path is None:
        path = proxy_path(proxy, nominal, levels)
    return write_recording(path, index, repeat, u_cmd.numpy(), dl_cmd.numpy(), measured, meta)


def _marker_spheres(model, q: torch.Tensor, stations: np.ndarray, proxy: HardwareProxy, rng) -> np.ndarray:
    """Positions of the marker spheres (R, 8, 3) [m]: marker k at its own station ``stations[k]``
    [m] on its arm (CR1's four, then CR2's), ``marker_offset`` off the axis in a random direction of
    the cross-section. ``model`` must have the eight stations as marker stations."""
    g = model.poses(q)                                                     # (R, 3, S, 4, 4)
    L = model.params.arm_length
    out = np.zeros((len(q), 8, 3))
    angles = rng.uniform(0, 2 * math.pi, size=8)
    for k in range(8):
        arm = k // 4
        gk = g[:, arm, model.stack.station(arm, stations[k] / L)]          # (R, 4, 4)
        r_local = proxy.marker_offset * torch.tensor([0.0, math.cos(angles[k]), math.sin(angles[k])], dtype=_F64)
        out[:, k] = (gk[:, :3, 3] + gk[:, :3, :3] @ r_local).numpy()
    return out


def proxy_path(proxy: HardwareProxy, nominal, levels=PAPER_LEVELS) -> Path:
    """The cache file of the proxy's recording: ``data/proxy<levels>x3-<hash>.csv``."""
    return paths.data_dir() / f"proxy{len(levels)}x3-{proxy.digest(nominal, levels)}.csv"


def load_or_record_proxy(proxy: HardwareProxy, nominal, levels=PAPER_LEVELS,
                         progress: bool = False) -> tuple[Recording, bool]:
    """The proxy's recording, from its cache file if present, read back through :func:`load_recording`.

    Returns (recording, reused). The cache file name holds a hash of the proxy, the nominal model,
    the grid and the code, so any change records afresh. Two processes recording the same proxy at
    once both succeed (the recording is deterministic; the last rename wins): partial files of a
    live writer are left to it (:func:`ccrlib.paths.remove_stale_partials`).
    """
    path = proxy_path(proxy, nominal, levels)
    paths.remove_stale_partials(path)
    reused = path.exists()
    if not reused:
        record_proxy(proxy, nominal, levels, path=path, progress=progress)
    return load_recording(path, levels), reused
