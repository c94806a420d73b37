"""Input validation for public entry points.

Every function raises ``ValueError`` with a message that names the argument and what is wrong, so that
bad input never surfaces as a traceback from deep inside numpy, scipy or torch.
"""

from __future__ import annotations

import numpy as np


def to_numpy(x, name: str) -> np.ndarray:
    """Return ``x`` as a numpy array (torch tensors are detached and moved to the CPU).

    Raises:
        ValueError: if ``x`` cannot be read as a numeric array.
    """
    if hasattr(x, "detach") and hasattr(x, "cpu"):
        x = x.detach().cpu().numpy()
    try:
        arr = np.asarray(x)
    except Exception as exc:  # noqa: BLE001 - re-raised with the argument's name
        raise ValueError(f"{name}: cannot be read as an array ({exc})") from exc
    if arr.dtype == object:
        raise ValueError(f"{name}: ragged or non-numeric input (dtype object)")
    return arr


def to_float_array(x, name: str) -> np.ndarray:
    """``x`` as a float64 numpy array; raises ``ValueError`` naming ``name`` if it is not numeric."""
    arr = to_numpy(x, name)
    try:
        return arr.astype(np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: cannot read as a float array ({exc})") from exc


def check_points(x, name: str, n: int | None = None, batched: bool = True) -> np.ndarray:
    """Validate a float array of points with shape ``(..., n, 3)`` (or ``(n, 3)`` if not batched).

    Returns:
        float64 array of the same shape.
    """
    arr = to_numpy(x, name)
    if not np.issubdtype(arr.dtype, np.number) or np.issubdtype(arr.dtype, np.complexfloating):
        raise ValueError(f"{name}: expected real numbers, got dtype {arr.dtype}")
    if arr.ndim < 2 or arr.shape[-1] != 3 or (not batched and arr.ndim != 2):
        want = "(..., n, 3)" if batched else "(n, 3)"
        raise ValueError(f"{name}: expected shape {want}, got {tuple(arr.shape)}")
    if n is not None and arr.shape[-2] != n:
        raise ValueError(f"{name}: expected {n} vertices, got {arr.shape[-2]} (shape {tuple(arr.shape)})")
    arr = arr.astype(np.float64, copy=False)
    check_finite(arr, name)
    return arr


def check_finite(arr: np.ndarray, name: str) -> None:
    """Raise if ``arr`` holds NaN or infinite values, naming the first bad index."""
    bad = ~np.isfinite(arr)
    if bad.any():
        first = tuple(int(i) for i in np.argwhere(bad)[0])
        raise ValueError(f"{name}: contains NaN or inf (first at index {first})")


def check_faces(faces, n_vertices: int, name: str = "faces") -> np.ndarray:
    """Validate a triangle index array ``(m, 3)`` against ``n_vertices``.

    Returns:
        int64 array ``(m, 3)``.
    """
    arr = to_numpy(faces, name)
    if arr.ndim != 2 or arr.shape[1] != 3 or arr.shape[0] == 0:
        raise ValueError(f"{name}: expected a non-empty (m, 3) triangle array, got shape {tuple(arr.shape)}")
    if np.issubdtype(arr.dtype, np.floating):
        if not np.all(np.isfinite(arr)) or np.any(arr != np.round(arr)):
            raise ValueError(f"{name}: indices must be integers")
    elif not np.issubdtype(arr.dtype, np.integer):
        raise ValueError(f"{name}: expected integer indices, got dtype {arr.dtype}")
    arr = arr.astype(np.int64)
    lo, hi = int(arr.min()), int(arr.max())
    if lo < 0 or hi >= n_vertices:
        raise ValueError(f"{name}: indices must lie in [0, {n_vertices - 1}], found range [{lo}, {hi}]")
    repeated = (arr[:, 0] == arr[:, 1]) | (arr[:, 1] == arr[:, 2]) | (arr[:, 0] == arr[:, 2])
    if repeated.any():
        raise ValueError(f"{name}: face {int(np.flatnonzero(repeated)[0])} repeats a vertex index")
    return arr
