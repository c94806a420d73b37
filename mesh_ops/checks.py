"""Input validation for public entry points: the one set of array, mesh, tensor and scalar checks.

Every function raises ``ValueError`` with a message that names the argument and what is wrong, so that
bad input never surfaces as a traceback from deep inside numpy, scipy or torch.

* arrays: ``to_numpy``, ``to_float_array``, ``check_array`` (float64, shape, finite), ``check_points``
  (``(..., n, 3)``), ``check_real`` (dtype), ``check_finite`` (values);
* meshes: ``check_faces`` (``(m, 3)`` indices in range), ``check_mesh`` (vertices and faces together);
* torch tensors: ``check_tensor`` (type, shape, dtype, finite);
* scalars: ``positive_int``, ``positive_float``.
"""

from __future__ import annotations

import math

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


def check_real(arr: np.ndarray, name: str, allow_bool: bool = False) -> None:
    """Raise unless ``arr`` holds real numbers (integers or floats; booleans only with ``allow_bool``)."""
    ok = np.issubdtype(arr.dtype, np.number) and not np.issubdtype(arr.dtype, np.complexfloating)
    if not (ok or (allow_bool and arr.dtype == np.bool_)):
        raise ValueError(f"{name}: expected real numbers, got dtype {arr.dtype}")


def _shape_str(shape: tuple) -> str:
    """``(3, None, 'B')`` -> ``"(3, *, B)"``."""
    inner = ", ".join("*" if s is None else str(s) for s in shape)
    return f"({inner},)" if len(shape) == 1 else f"({inner})"


def _shape_ok(got: tuple, want: tuple) -> bool:
    """Whether shape ``got`` matches ``want`` (int entries must be equal; None or a str label match any size)."""
    if len(got) != len(want):
        return False
    return all(not isinstance(w, (int, np.integer)) or g == w for g, w in zip(got, want, strict=True))


def check_array(x, name: str, shape: tuple | None = None) -> np.ndarray:
    """A finite float64 copy of ``x`` (real numbers, booleans or numeric strings), optionally of a given ``shape``.

    Args:
        x: array-like or torch tensor.
        name: the argument's name, used in the error messages.
        shape: expected shape; an int entry must match exactly, None (or a str label) matches any size.
    Returns:
        float64 numpy array (always a new array).
    """
    arr = to_numpy(x, name)
    if arr.dtype.kind not in "US":  # strings of numbers ("1.5") are parsed by to_float_array
        check_real(arr, name, allow_bool=True)
    if shape is not None and not _shape_ok(arr.shape, tuple(shape)):
        raise ValueError(f"{name}: expected shape {_shape_str(tuple(shape))}, got {tuple(arr.shape)}")
    arr = to_float_array(arr, name)
    check_finite(arr, name)
    return arr


def check_points(x, name: str, n: int | None = None, batched: bool = True) -> np.ndarray:
    """Validate a float array of points with shape ``(..., n, 3)`` (or ``(n, 3)`` if not batched).

    Returns:
        float64 array of the same shape (``x`` itself when it already is a float64 numpy array).
    """
    arr = to_numpy(x, name)
    check_real(arr, name)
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


def check_faces(faces, n_vertices: int, name: str = "faces", *, allow_degenerate: bool = False,
                integer_dtype: bool = False) -> np.ndarray:
    """Validate a triangle index array ``(m, 3)`` against ``n_vertices``.

    Args:
        faces: (m, 3) indices, m >= 1; integral floats are accepted unless ``integer_dtype``.
        n_vertices: indices must lie in ``[0, n_vertices)``.
        name: the argument's name, used in the error messages.
        allow_degenerate: accept faces that repeat a vertex index (rejected by default).
        integer_dtype: require an integer dtype (reject float arrays even when their values are integral).
    Returns:
        int64 C-contiguous array ``(m, 3)`` (a new array).
    """
    if faces is None:
        raise ValueError(f"{name}: required (an (m, 3) integer array)")
    arr = to_numpy(faces, name)
    if arr.ndim != 2 or arr.shape[1] != 3 or arr.shape[0] == 0:
        raise ValueError(f"{name}: expected a non-empty (m, 3) triangle array, got shape {tuple(arr.shape)}")
    if integer_dtype and not np.issubdtype(arr.dtype, np.integer):
        raise ValueError(f"{name}: expected an integer array, got dtype {arr.dtype}")
    if np.issubdtype(arr.dtype, np.floating):
        if not np.all(np.isfinite(arr)) or np.any(arr != np.round(arr)):
            raise ValueError(f"{name}: indices must be integers")
    elif not np.issubdtype(arr.dtype, np.integer):
        raise ValueError(f"{name}: expected integer indices, got dtype {arr.dtype}")
    arr = arr.astype(np.int64)
    lo, hi = int(arr.min()), int(arr.max())
    if lo < 0 or hi >= n_vertices:
        raise ValueError(f"{name}: indices must lie in [0, {n_vertices - 1}], found range [{lo}, {hi}]")
    if not allow_degenerate:
        repeated = (arr[:, 0] == arr[:, 1]) | (arr[:, 1] == arr[:, 2]) | (arr[:, 0] == arr[:, 2])
        if repeated.any():
            raise ValueError(f"{name}: face {int(np.flatnonzero(repeated)[0])} repeats a vertex index")
    return arr


def check_mesh(vertices, faces, v_name: str = "vertices", f_name: str = "faces", *, min_vertices: int = 1,
               allow_degenerate: bool = False, integer_dtype: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Validate a triangle mesh: ``vertices`` (n, 3) finite real numbers, ``faces`` (m, 3) indexing them.

    Args:
        vertices, faces: the mesh (numpy arrays, tensors or nested lists).
        v_name, f_name: the arguments' names, used in the error messages.
        min_vertices: the smallest accepted n.
        allow_degenerate, integer_dtype: see ``check_faces``.
    Returns:
        V (n, 3) float64 C-contiguous (``vertices`` itself when it already is one), F (m, 3) int64.
    """
    v = check_points(vertices, v_name, batched=False)
    if len(v) < min_vertices:
        raise ValueError(f"{v_name}: expected at least {min_vertices} vertices, got shape {tuple(v.shape)}")
    f = check_faces(faces, len(v), f_name, allow_degenerate=allow_degenerate, integer_dtype=integer_dtype)
    return np.ascontiguousarray(v), f


def check_tensor(t, name: str, shape: tuple, *, floating: bool = False, finite: bool = False) -> None:
    """Raise ``ValueError`` unless ``t`` is a torch tensor of the given shape (and dtype, values).

    Messages read ``"{name} must ..."`` (the convention of the ``nn`` layers).

    Args:
        t: the value to check.
        name: the argument's name.
        shape: expected shape; an int entry must match exactly, None or a str label (e.g. ``"B"``, shown in the
            message) matches any size.
        floating: require a floating-point dtype.
        finite: require every entry to be finite (one device synchronisation).
    """
    import torch

    if not isinstance(t, torch.Tensor):
        raise ValueError(f"{name} must be a torch.Tensor, got {type(t).__name__}")
    if not _shape_ok(tuple(t.shape), tuple(shape)):
        raise ValueError(f"{name} must have shape {_shape_str(tuple(shape))}, got {tuple(t.shape)}")
    if floating and not t.is_floating_point():
        raise ValueError(f"{name} must be a floating-point tensor, got {t.dtype}")
    if finite and not bool(torch.isfinite(t).all()):
        raise ValueError(f"{name} must be finite (it contains NaN or inf)")


def positive_int(x, name: str) -> int:
    """``x`` as an int; raises unless it is an integer (not a bool) >= 1."""
    if isinstance(x, bool) or not isinstance(x, (int, np.integer)) or int(x) < 1:
        raise ValueError(f"{name}: expected a positive integer, got {x!r}")
    return int(x)


def positive_float(x, name: str) -> float:
    """``x`` as a float; raises unless it is a finite number > 0."""
    try:
        val = float(x)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{name}: expected a positive number, got {x!r}") from e
    if not (math.isfinite(val) and val > 0):
        raise ValueError(f"{name}: expected a positive finite number, got {x!r}")
    return val
