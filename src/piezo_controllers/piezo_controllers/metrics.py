"""Metrics of spec section 7. Inputs in metres; the ``*_nm`` helpers report nanometres.

Every metric that takes a time axis leaves out a settling window at the start
(``settling`` seconds, default 0.5 s) and the caller reports that window with the figure.
"""
from __future__ import annotations

import numpy as np

DEFAULT_SETTLING_S = 0.5


def settled(t: np.ndarray, settling: float = DEFAULT_SETTLING_S) -> np.ndarray:
    """Boolean mask of the samples at or after ``settling`` [s]."""
    return np.asarray(t) >= settling - 1e-12


def rms(e: np.ndarray) -> float:
    """Root mean square of ``e`` over all elements (for (n, 2): of the error vector norm,
    i.e. sqrt(mean(e_x^2 + e_y^2)))."""
    e = np.asarray(e, dtype=np.float64)
    if e.size == 0:
        raise ValueError('rms of an empty error signal')
    if e.ndim == 2:
        return float(np.sqrt(np.mean(np.sum(e * e, axis=1))))
    return float(np.sqrt(np.mean(e * e)))


def max_abs(e: np.ndarray) -> float:
    """Largest error magnitude (vector norm per sample for (n, 2))."""
    e = np.asarray(e, dtype=np.float64)
    if e.size == 0:
        raise ValueError('max of an empty error signal')
    if e.ndim == 2:
        return float(np.max(np.linalg.norm(e, axis=1)))
    return float(np.max(np.abs(e)))


def contour_error_circle(points: np.ndarray, radius: float,
                         centre=(0.0, 0.0)) -> np.ndarray:
    """Distance of each measured point (n, 2) from a circle along its normal: | |p-c| - R |."""
    p = np.asarray(points, dtype=np.float64) - np.asarray(centre, dtype=np.float64)
    return np.abs(np.hypot(p[:, 0], p[:, 1]) - radius)


def contour_error_path(points: np.ndarray, path: np.ndarray) -> np.ndarray:
    """Distance of each point (n, 2) from a desired polyline path (m, 2): the length of the
    normal from the point to the nearest segment (exact for any sampled path)."""
    from scipy.spatial import cKDTree

    points = np.asarray(points, dtype=np.float64)
    path = np.asarray(path, dtype=np.float64)
    if len(path) < 2:
        raise ValueError('a path needs at least two points')
    tree = cKDTree(path)
    _, idx = tree.query(points)
    best = np.full(len(points), np.inf)
    for shift in (-1, 0):
        i0 = np.clip(idx + shift, 0, len(path) - 2)
        a, b = path[i0], path[i0 + 1]
        ab = b - a
        denom = np.maximum(np.sum(ab * ab, axis=1), 1e-300)
        s = np.clip(np.sum((points - a) * ab, axis=1) / denom, 0.0, 1.0)
        d = np.linalg.norm(points - (a + s[:, None] * ab), axis=1)
        best = np.minimum(best, d)
    return best


def loop_area(x: np.ndarray, y: np.ndarray) -> float:
    """Area enclosed by the closed curve (x, y) by the shoelace formula (units of x * y)."""
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    return float(0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def percent_reduction(baseline: float, value: float) -> float:
    """Percent by which ``value`` is below ``baseline`` (positive = better)."""
    if baseline == 0.0:
        return 0.0
    return 100.0 * (baseline - value) / baseline


def nm(value_m: float) -> float:
    """Metres to nanometres."""
    return float(value_m) * 1e9
