"""Numpy helpers shared by the APF parts: array aliases, row-wise vector maths, row codes."""

from __future__ import annotations

from typing import TypeVar

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]
Arr = TypeVar("Arr", FloatArray, IntArray, BoolArray)

EPS = 1e-9
_GOLDEN_ANGLE_RAD = 2.399963229728653  # spreads coincident pairs deterministically by id
NO_TARGET = -1
SPREAD_BELOW_M = 1e-6  # points nearer than this are coincident: unit_or_spread spreads them
_NO_COL = np.iinfo(np.int64).max

# The small helpers below call ndarray methods directly: at the planner's array sizes the
# Python-level wrappers of np.take / np.flatnonzero / np.stack cost as much as the work.


def take_rows(v: FloatArray, rows: IntArray) -> FloatArray:
    """Rows of a 2-D array: take is several times faster than fancy indexing here."""
    out: FloatArray = v.take(rows, axis=0)
    return out


def any_true(a: FloatArray | IntArray | BoolArray) -> bool:
    """True if any element is nonzero: ndarray.any's answer at a fifth of its cost per call."""
    return bool(np.count_nonzero(a))


def true_rows(mask: BoolArray) -> IntArray:
    """Indices where a 1-D boolean array is true."""
    out: IntArray = mask.nonzero()[0]
    return out


def join(parts: list[Arr]) -> Arr:
    """The parts end to end: the one part itself (no copy) when there is only one."""
    if len(parts) == 1:
        return parts[0]
    out: Arr = np.concatenate(parts)
    return out


def stack_xy(x: FloatArray, y: FloatArray) -> FloatArray:
    """Stack two (M,) arrays into an (M, 2) array of rows (x, y)."""
    out: FloatArray = np.empty((x.shape[0], 2))
    out[:, 0] = x
    out[:, 1] = y
    return out


def scale_rows(v: FloatArray, s: FloatArray) -> FloatArray:
    """Each row of an (M, 2) array times its (M,) factor: v * s[:, None], column by column.

    numpy broadcasts (M, 1) against (M, 2) several times slower than two (M,) products; the
    values are the same.
    """
    out: FloatArray = np.empty((v.shape[0], 2))
    np.multiply(v[:, 0], s, out=out[:, 0])
    np.multiply(v[:, 1], s, out=out[:, 1])
    return out


def div_rows(v: FloatArray, s: FloatArray) -> FloatArray:
    """Each row of an (M, 2) array over its (M,) divisor: v / s[:, None], column by column."""
    out: FloatArray = np.empty((v.shape[0], 2))
    np.divide(v[:, 0], s, out=out[:, 0])
    np.divide(v[:, 1], s, out=out[:, 1])
    return out


def where_rows(mask: BoolArray, x: FloatArray | float, y: FloatArray | float) -> FloatArray:
    """Rows of x where ``mask`` else of y (either may be a scalar): np.where(mask[:, None], x, y)."""
    # The mask spelled out to (M, 2): broadcasting an (M, 1) one is several times slower.
    wide = np.empty((mask.shape[0], 2), dtype=bool)
    wide[:, 0] = mask
    wide[:, 1] = mask
    out: FloatArray = np.where(wide, x, y)
    return out


def row_dot(u: FloatArray, v: FloatArray) -> FloatArray:
    """Row-wise dot product of two (M, 2) arrays (several times faster than einsum here)."""
    # One product of the whole arrays, then the columns' sum: the same values as the
    # column-by-column products, with one strided pass fewer.
    prod = u * v
    out: FloatArray = prod[:, 0] + prod[:, 1]
    return out


def row_norm(v: FloatArray) -> FloatArray:
    """Row-wise Euclidean length of an (M, 2) array (any other shape: along the last axis)."""
    if v.ndim == 2 and v.shape[1] == 2:
        out: FloatArray = row_dot(v, v)
        np.sqrt(out, out=out)
    else:
        out = np.sqrt(np.einsum("...i,...i->...", v, v))
    return out


def rotate_rows(v: FloatArray, ang: FloatArray) -> FloatArray:
    """Each row of an (M, 2) array rotated anticlockwise by its angle (rad)."""
    c, s = np.cos(ang), np.sin(ang)
    return stack_xy(c * v[:, 0] - s * v[:, 1], s * v[:, 0] + c * v[:, 1])


def cap_norm(f: FloatArray, cap: float) -> FloatArray:
    n = row_norm(f)
    return scale_rows(f, np.where(n > cap, cap / np.maximum(n, EPS), 1.0))


def argmax_per_row(
    rows: IntArray, cols: IntArray, w: FloatArray, n: int
) -> tuple[IntArray, FloatArray]:
    """For each row 0..n-1 the col of its largest positive w (ties: the lowest col; else -1)."""
    top = np.zeros(n)
    keep = true_rows(w > 0.0)
    if not keep.size:
        return np.full(n, NO_TARGET, dtype=np.int64), top
    rows, cols, w = rows.take(keep), cols.take(keep), w.take(keep)
    np.maximum.at(top, rows, w)
    win = true_rows(w >= top.take(rows))
    # Among equal maxima pick the lowest col: deterministic whatever the pair order.
    choice = np.full(n, _NO_COL, dtype=np.int64)
    np.minimum.at(choice, rows.take(win), cols.take(win))
    best: IntArray = np.where(choice == _NO_COL, NO_TARGET, choice)
    return best, top


def unit_or_spread(
    delta: FloatArray, dist: FloatArray, ids: IntArray | tuple[IntArray, IntArray]
) -> FloatArray:
    """delta / dist, or for coincident points a direction fixed by the id (deterministic).

    ``ids`` may be a pair of id arrays: the lower of the two is used (a UAV pair's spread).
    """
    unit = div_rows(delta, np.maximum(dist, EPS))
    tiny = dist < SPREAD_BELOW_M
    if any_true(tiny):
        tid = np.minimum(ids[0][tiny], ids[1][tiny]) if isinstance(ids, tuple) else ids[tiny]
        ang = tid.astype(np.float64) * _GOLDEN_ANGLE_RAD
        unit[tiny] = np.stack([np.cos(ang), np.sin(ang)], axis=-1)
    return unit
