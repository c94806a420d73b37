"""Temporal smoothing of per-frame predictions (e.g. (n, 3) vertices of a video): the One Euro filter.

The One Euro filter (Casiez, Roussel and Vogel, "1 Euro Filter: A Simple Speed-based Low-pass Filter for Noisy
Input in Interactive Systems", CHI 2012) is a first-order low-pass filter whose cutoff frequency grows with the
signal's speed: slow motion is smoothed strongly (little jitter), fast motion lightly (little lag). For a sample
``x`` at time ``t``, with ``Te = t - t_prev`` and ``alpha(fc) = 1 / (1 + tau / Te)``, ``tau = 1 / (2 pi fc)``::

    dx     = (x - x_hat_prev) / Te
    dx_hat = alpha(d_cutoff) * dx + (1 - alpha(d_cutoff)) * dx_hat_prev
    fc     = min_cutoff + beta * |dx_hat|                      (per element)
    x_hat  = alpha(fc) * x + (1 - alpha(fc)) * x_hat_prev

The first sample passes through unchanged (``x_hat = x``, ``dx_hat = 0``). Every element of the array is filtered
independently; all arithmetic is float64. ``OneEuroFilter`` is the streaming form (one frame per call, with a
``state_dict`` to resume an interrupted job exactly); ``one_euro`` filters a whole (F, ...) sequence.

``gaussian_smooth`` is the offline alternative for a finished clip: a zero-phase (non-causal, so no lag) Gaussian
low-pass along time, ``y_k = sum_j g_j x_{k+j} / sum_j g_j`` with ``g_j = exp(-j^2 / (2 sigma^2))``, ``|j| <= 4
sigma``; the ends are extended by point reflection (``x_{-j} = 2 x_0 - x_j``), which keeps a constant velocity
(a straight line stays exactly straight, so there is no bend of the trajectory at the clip's ends).

``constant_size`` gives one person one size over a clip: each frame's size is measured on the rigid cores of the
body's parts (``rigid_cores``: vertices skinned to one bone only; ``part_size``: their RMS distance to their own
part's centroid, which no pose changes), and the frame is scaled about its centroid to the clip's median size.
(Scaling about the camera centre instead would keep every vertex on its ray, so the outline in the image, but moves
the depth by the size's error, about 9 cm at 3 m for 3 %: on 4 validation clips that raised the acceleration error
by a third and the vertex error by 7 mm, while the centroid's costs 0.006 of silhouette IoU, docs/experiments.md.)
"""

from __future__ import annotations

import math

import numpy as np

from mesh_ops.checks import check_finite, to_numpy

__all__ = ["OneEuroFilter", "constant_size", "gaussian_smooth", "one_euro", "part_size", "rigid_cores"]

_PARAMS = ("min_cutoff", "beta", "d_cutoff", "fps")


def _positive(value, name: str, allow_zero: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{name}: expected a number, got {value!r}")
    value = float(value)
    if not math.isfinite(value) or value < 0.0 or (value == 0.0 and not allow_zero):
        want = "non-negative" if allow_zero else "positive"
        raise ValueError(f"{name}: expected a {want} finite number, got {value!r}")
    return value


def _is_real(dtype: np.dtype) -> bool:
    return np.issubdtype(dtype, np.number) and not np.issubdtype(dtype, np.complexfloating)


def _alpha(te: float, cutoff):
    """Smoothing factor of a first-order low-pass with cutoff ``cutoff`` (Hz, scalar or array) at period ``te``."""
    tau = 1.0 / (2.0 * math.pi * cutoff)
    return 1.0 / (1.0 + tau / te)


class OneEuroFilter:
    """Streaming One Euro filter for a sequence of same-shape arrays (e.g. (n, 3) vertices per frame).

    Args:
        min_cutoff: minimum cutoff frequency in Hz (> 0): lower means smoother but laggier slow motion.
        beta: speed coefficient (>= 0): higher means less lag on fast motion (0: a plain low-pass filter).
        d_cutoff: cutoff frequency in Hz (> 0) of the low-pass on the derivative.
        fps: frame rate (> 0) used for the sampling period when ``__call__`` gets no timestamp.

    ``beta`` multiplies a speed in units per second, so it depends on the units of the signal (metres vs
    millimetres). The filter is fixed to the shape of its first frame until ``reset()``.
    """

    def __init__(self, min_cutoff: float = 1.0, beta: float = 0.0, d_cutoff: float = 1.0, fps: float = 30.0):
        self.min_cutoff = _positive(min_cutoff, "min_cutoff")
        self.beta = _positive(beta, "beta", allow_zero=True)
        self.d_cutoff = _positive(d_cutoff, "d_cutoff")
        self.fps = _positive(fps, "fps")
        self.reset()

    def reset(self) -> None:
        """Forget the history: the next frame passes through unchanged and may have any shape."""
        self._x: np.ndarray | None = None  # previous filtered value, float64
        self._dx: np.ndarray | None = None  # previous filtered derivative, float64
        self._t: float = math.nan  # previous timestamp (s)
        self._count = 0

    @property
    def n_frames(self) -> int:
        """Number of frames filtered since construction or the last ``reset()``."""
        return self._count

    def __call__(self, x, t: float | None = None) -> np.ndarray:
        """Filter the next frame.

        Args:
            x: array of the same shape as every earlier frame since the last ``reset()``, finite.
            t: timestamp in seconds, strictly increasing; ``None`` means one period ``1 / fps`` after the
                previous frame (the first frame defaults to t = 0).

        Returns:
            The filtered frame, same shape as ``x``; the dtype of ``x`` if it is floating, else float64.
            The filter state is unchanged if a ``ValueError`` is raised.
        """
        arr = to_numpy(x, "x")
        if not _is_real(arr.dtype):
            raise ValueError(f"x: expected real numbers, got dtype {arr.dtype}")
        out_dtype = arr.dtype if np.issubdtype(arr.dtype, np.floating) else np.dtype(np.float64)
        value = arr.astype(np.float64)  # always a copy: the caller may modify x afterwards
        check_finite(value, "x")
        if t is not None:
            if isinstance(t, bool) or not isinstance(t, (int, float, np.integer, np.floating)) or not math.isfinite(t):
                raise ValueError(f"t: expected a finite timestamp in seconds, got {t!r}")
            t = float(t)

        if self._x is None:
            self._x, self._dx = value, np.zeros_like(value)
            self._t = 0.0 if t is None else t
            self._count = 1
            return value.astype(out_dtype)

        if value.shape != self._x.shape:
            raise ValueError(f"x: shape {tuple(value.shape)} differs from the filter's shape {tuple(self._x.shape)} "
                             "(call reset() to filter a new sequence)")
        if t is None:
            te = 1.0 / self.fps
            t = self._t + te
        else:
            te = t - self._t
            if not te > 0.0:
                raise ValueError(f"t: timestamps must increase, got {t!r} after {self._t!r}")
        dx = (value - self._x) / te
        a_d = _alpha(te, self.d_cutoff)
        # a * x + (1 - a) * prev, written as prev + a * (x - prev): the same value, and exactly prev for x == prev
        dx_hat = self._dx + a_d * (dx - self._dx)
        cutoff = self.min_cutoff + self.beta * np.abs(dx_hat)
        a = _alpha(te, cutoff)
        x_hat = self._x + a * (value - self._x)
        self._x, self._dx, self._t = x_hat, dx_hat, t
        self._count += 1
        return x_hat.astype(out_dtype)

    def state_dict(self) -> dict:
        """The parameters and the filter state, as floats, an int and numpy arrays (fit for ``np.savez``).

        Keys: ``min_cutoff``, ``beta``, ``d_cutoff``, ``fps``, ``t`` (float; NaN before the first frame),
        ``n_frames`` (int), ``x`` and ``dx`` (float64 arrays of the frame shape; shape (0,) before the first frame).
        The arrays are copies.
        """
        empty = np.zeros(0, dtype=np.float64)
        return {
            "min_cutoff": self.min_cutoff,
            "beta": self.beta,
            "d_cutoff": self.d_cutoff,
            "fps": self.fps,
            "t": self._t,
            "n_frames": self._count,
            "x": empty if self._x is None else self._x.copy(),
            "dx": empty if self._dx is None else self._dx.copy(),
        }

    def load_state_dict(self, state) -> None:
        """Restore parameters and state from ``state_dict()`` (also from a loaded ``np.savez`` archive).

        Raises:
            ValueError: naming the key if ``state`` lacks one or holds an invalid value; the filter is unchanged.
        """
        keys = (*_PARAMS, "t", "n_frames", "x", "dx")
        missing = [k for k in keys if k not in state]
        if missing:
            raise ValueError(f"state: missing key(s) {missing}")

        def scalar(key: str):
            v = np.asarray(state[key])
            if v.shape != () or not _is_real(v.dtype):
                raise ValueError(f"state[{key!r}]: expected a real scalar, got {state[key]!r}")
            return v.item()

        params = {k: scalar(k) for k in _PARAMS}
        min_cutoff = _positive(params["min_cutoff"], "state['min_cutoff']")
        beta = _positive(params["beta"], "state['beta']", allow_zero=True)
        d_cutoff = _positive(params["d_cutoff"], "state['d_cutoff']")
        fps = _positive(params["fps"], "state['fps']")
        count = scalar("n_frames")
        if isinstance(count, float) and count.is_integer():
            count = int(count)
        if not isinstance(count, int) or count < 0:
            raise ValueError(f"state['n_frames']: expected a non-negative integer, got {state['n_frames']!r}")
        t = float(scalar("t"))
        x = to_numpy(state["x"], "state['x']").astype(np.float64)
        dx = to_numpy(state["dx"], "state['dx']").astype(np.float64)
        if count:
            if x.shape != dx.shape:
                raise ValueError(f"state: 'x' has shape {tuple(x.shape)} but 'dx' has {tuple(dx.shape)}")
            check_finite(x, "state['x']")
            check_finite(dx, "state['dx']")
            if not math.isfinite(t):
                raise ValueError(f"state['t']: expected a finite timestamp, got {t!r}")
        self.min_cutoff, self.beta, self.d_cutoff, self.fps = min_cutoff, beta, d_cutoff, fps
        self.reset()
        if count:
            self._x, self._dx, self._t, self._count = x, dx, t, count


def one_euro(frames, *, min_cutoff: float = 1.0, beta: float = 0.0, d_cutoff: float = 1.0, fps: float = 30.0,
             times=None) -> np.ndarray:
    """One Euro filter a whole sequence: ``frames`` (F, ...) -> filtered (F, ...).

    Args:
        frames: (F, ...) array, F >= 1, finite; frame ``k`` is ``frames[k]`` (read one at a time, so a
            ``numpy.memmap`` works).
        min_cutoff, beta, d_cutoff, fps: as for ``OneEuroFilter``.
        times: optional (F,) strictly increasing timestamps in seconds; default ``k / fps``.

    Returns:
        A new array of the shape of ``frames``; the dtype of ``frames`` if it is floating, else float64.
    """
    arr = to_numpy(frames, "frames")
    if arr.ndim < 1 or arr.shape[0] == 0:
        raise ValueError(f"frames: expected an (F, ...) array with F >= 1, got shape {tuple(arr.shape)}")
    if times is not None:
        times = to_numpy(times, "times")
        if times.shape != (arr.shape[0],):
            raise ValueError(f"times: expected shape ({arr.shape[0]},), got {tuple(times.shape)}")
        if not _is_real(times.dtype):
            raise ValueError(f"times: expected real numbers, got dtype {times.dtype}")
        times = times.astype(np.float64)
        check_finite(times, "times")
        steps = np.diff(times)
        if np.any(steps <= 0.0):
            bad = int(np.argmax(steps <= 0.0)) + 1
            raise ValueError(f"times: must be strictly increasing, but times[{bad}] <= times[{bad - 1}]")
    filt = OneEuroFilter(min_cutoff=min_cutoff, beta=beta, d_cutoff=d_cutoff, fps=fps)
    out_dtype = arr.dtype if np.issubdtype(arr.dtype, np.floating) else np.dtype(np.float64)
    out = np.empty(arr.shape, dtype=out_dtype)
    for k in range(arr.shape[0]):
        try:
            out[k] = filt(arr[k], None if times is None else float(times[k]))
        except ValueError as exc:
            raise ValueError(f"frames[{k}]: {exc}") from exc
    return out


def gaussian_smooth(frames, sigma: float, out=None, block_bytes: int = 1 << 26) -> np.ndarray:
    """Zero-phase Gaussian smoothing of a sequence along its first axis (see the module docstring).

    Args:
        frames: (F, ...) array, F >= 1, finite (a ``numpy.memmap`` works: it is read in blocks of elements).
        sigma: the Gaussian's standard deviation in frames (>= 0; 0 returns a copy).
        out: optional array of ``frames``' shape to write into (e.g. a memory map); default a new array.
        block_bytes: float64 working memory per block of elements (flat memory in the clip's length x size).
    Returns:
        ``out`` (or a new array; the dtype of ``frames`` if it is floating, else float64).
    """
    arr = frames if isinstance(frames, np.ndarray) else to_numpy(frames, "frames")
    if arr.ndim < 1 or arr.shape[0] == 0:
        raise ValueError(f"frames: expected an (F, ...) array with F >= 1, got shape {tuple(arr.shape)}")
    if not _is_real(arr.dtype):
        raise ValueError(f"frames: expected real numbers, got dtype {arr.dtype}")
    sigma = _positive(sigma, "sigma", allow_zero=True)
    if out is None:
        out = np.empty(arr.shape, dtype=arr.dtype if np.issubdtype(arr.dtype, np.floating) else np.float64)
    elif out.shape != arr.shape:
        raise ValueError(f"out: expected shape {tuple(arr.shape)}, got {tuple(out.shape)}")
    n = arr.shape[0]
    radius = min(int(math.ceil(4.0 * sigma)), n - 1) if sigma > 0 else 0
    g = np.exp(-0.5 * (np.arange(-radius, radius + 1) / max(sigma, 1e-12)) ** 2)
    g /= g.sum()
    flat_in = arr.reshape(n, -1)
    flat_out = out.reshape(n, -1)
    step = max(1, int(block_bytes) // (8 * (n + 2 * radius)))
    for c in range(0, flat_in.shape[1], step):
        x = np.asarray(flat_in[:, c:c + step], dtype=np.float64)
        check_finite(x, "frames")
        if radius:
            head = 2.0 * x[:1] - x[radius:0:-1]  # point reflection about the first / last frame
            tail = 2.0 * x[-1:] - x[-2:-radius - 2:-1]
            xp = np.concatenate([head, x, tail])
            y = np.zeros_like(x)
            for j in range(2 * radius + 1):
                y += g[j] * xp[j:j + n]
        else:
            y = x
        flat_out[:, c:c + step] = y
    return out


def rigid_cores(skinning_weights: np.ndarray, threshold: float = 0.97, min_vertices: int = 30) -> list[np.ndarray]:
    """Vertex indices of the rigid cores of a body's parts: per bone, the vertices it skins with a weight above
    ``threshold``; bones with fewer than ``min_vertices`` of them are left out. ``skinning_weights``: (n, bones)."""
    w = np.asarray(skinning_weights)
    if w.ndim != 2:
        raise ValueError(f"skinning_weights: expected (n, bones), got shape {w.shape}")
    dom, rigid = w.argmax(1), w.max(1) > threshold
    parts = [np.flatnonzero(rigid & (dom == b)) for b in range(w.shape[1])]
    return [p for p in parts if len(p) >= min_vertices]


def part_size(vertices: np.ndarray, parts: list[np.ndarray]) -> float:
    """The pose-independent size of one frame's (n, 3) ``vertices``: the RMS distance of the ``parts``' vertices to
    their own part's centroid (the vertices' units)."""
    v = np.asarray(vertices, dtype=np.float64)
    total, count = 0.0, 0
    for p in parts:
        x = v[p]
        total += float(((x - x.mean(0)) ** 2).sum())
        count += len(p)
    return math.sqrt(total / max(count, 1))


def constant_size(frames, parts: list[np.ndarray], centres: np.ndarray | None = None, out=None) -> dict:
    """Scale every frame of ``frames`` (F, n, 3) about its centre (``centres`` (F, 3); default each frame's vertex
    centroid) to the clip's median ``part_size`` (see the module docstring); frame by frame, so a ``numpy.memmap``
    works, into ``out`` (default: in place). Returns {"size_m", "scale_min", "scale_max"} (the factors applied)."""
    if centres is not None:
        centres = np.asarray(centres, dtype=np.float64)
        if centres.shape != (len(frames), 3):
            raise ValueError(f"centres: expected shape ({len(frames)}, 3), got {centres.shape}")
    if not parts:
        raise ValueError("parts: no rigid part to measure the size on")
    out = frames if out is None else out
    sizes = np.array([part_size(frames[k], parts) for k in range(len(frames))])
    if not (np.isfinite(sizes).all() and (sizes > 0).all()):
        raise ValueError("frames: a frame without a measurable size (collapsed or non-finite vertices)")
    target = float(np.median(sizes))
    factors = target / sizes
    for k in range(len(frames)):
        v = np.asarray(frames[k], dtype=np.float64)
        c = v.mean(0) if centres is None else centres[k]
        out[k] = c + (v - c) * factors[k]
    return {"size_m": target, "scale_min": float(factors.min()), "scale_max": float(factors.max())}
