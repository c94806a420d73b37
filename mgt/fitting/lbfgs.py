"""L-BFGS with a strong-Wolfe line search, for the fits' small parameter sets.

The method of Nocedal & Wright (Numerical Optimization, 2nd ed.): the two-loop recursion over the last
``history`` curvature pairs (Alg. 7.4) with the initial Hessian scale ``s.y / y.y`` (eq. 7.20); pairs with
``s.y <= 1e-10`` are skipped. The line search brackets a step satisfying the strong Wolfe conditions
(c1 = 1e-4, c2 = 0.9; Alg. 3.5) and zooms into it (Alg. 3.6) by safeguarded cubic interpolation, as in
Schmidt's minFunc; the first step of a run is ``min(1, 1 / |g|_1)``, later ones 1. These are the choices of
``torch.optim.LBFGS(line_search_fn="strong_wolfe")``, so both take the same steps
(``tests/test_lbfgs.py`` compares them); ours is a function of a closure with no optimizer object, which keeps
the start-up of a photo reconstruction free of what ``torch.optim`` imports on first use (``torch._dynamo``,
0.7 s).

Every call starts with an empty memory (the fits restart it whenever their loss changes).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import torch

C1, C2 = 1e-4, 0.9  # sufficient decrease, curvature (strong Wolfe)
LINE_TOL = 1e-9  # the line search stops when its bracket is this short (times the step's largest entry)


def _cubic_min(t1: float, f1: float, g1: float, t2: float, f2: float, g2: float,
               lo: float | None = None, hi: float | None = None) -> float:
    """Minimiser of the cubic through (t1, f1) and (t2, f2) with slopes g1, g2, clipped to [lo, hi] (default: the
    interval between t1 and t2); the interval's midpoint where the cubic has no minimum."""
    if lo is None:
        lo, hi = min(t1, t2), max(t1, t2)
    if t1 == t2:
        return (lo + hi) / 2.0
    d1 = g1 + g2 - 3.0 * (f1 - f2) / (t1 - t2)
    disc = d1 * d1 - g1 * g2
    if disc < 0:
        return (lo + hi) / 2.0
    d2 = math.sqrt(disc)
    den = (g2 - g1 + 2.0 * d2) if t1 <= t2 else (g1 - g2 + 2.0 * d2)
    if den == 0.0:  # a degenerate cubic (no curvature to use)
        return (lo + hi) / 2.0
    if t1 <= t2:
        t = t2 - (t2 - t1) * ((g2 + d2 - d1) / den)
    else:
        t = t1 - (t1 - t2) * ((g1 + d2 - d1) / den)
    return min(max(t, lo), hi) if math.isfinite(t) else (lo + hi) / 2.0


class _Point:
    """One evaluated step along the search direction: step t, loss f, flat gradient g, slope g.d."""

    __slots__ = ("t", "f", "g", "slope")

    def __init__(self, t: float, f: float, g: torch.Tensor, slope: float):
        self.t, self.f, self.g, self.slope = t, f, g, slope


def _wolfe_search(evaluate: Callable[[float], tuple[float, torch.Tensor]], start: _Point, d: torch.Tensor, t: float,
                  extra: int) -> tuple[_Point, int]:
    """A step along ``d`` from ``start`` (t = 0) meeting the strong Wolfe conditions, trying ``t`` first and then
    at most ``extra`` more steps. Returns the best point found and the evaluations used."""
    f0, s0 = start.f, start.slope
    d_max = float(d.abs().max())

    def at(step: float) -> _Point:
        f, g = evaluate(step)
        return _Point(step, f, g, float(g.dot(d)))

    prev, cur = start, at(t)
    more = 0  # evaluations after the first
    bracket = None  # [a, b]: an interval known to hold an acceptable step
    # bracketing phase: grow the step until it overshoots (loss up, or slope turns non-negative) or is acceptable
    while more < extra:
        if cur.f > f0 + C1 * cur.t * s0 or (more > 1 and cur.f >= prev.f):
            bracket = [prev, cur]
            break
        if abs(cur.slope) <= -C2 * s0:
            return cur, more + 1
        if cur.slope >= 0:
            bracket = [prev, cur]
            break
        nxt = _cubic_min(prev.t, prev.f, prev.slope, cur.t, cur.f, cur.slope,
                         lo=cur.t + 0.01 * (cur.t - prev.t), hi=cur.t * 10.0)
        prev, cur = cur, at(nxt)
        more += 1
    if bracket is None:  # out of evaluations while still growing: the better of the start and the last step
        return (start if start.f <= cur.f else cur), more + 1
    # zoom phase: shrink the bracket by cubic steps, kept away from its ends
    low = 0 if bracket[0].f <= bracket[1].f else 1
    stuck = False
    while more < extra:
        a, b = bracket
        if abs(b.t - a.t) * d_max < LINE_TOL:
            break
        step = _cubic_min(a.t, a.f, a.slope, b.t, b.f, b.slope)
        left, right = min(a.t, b.t), max(a.t, b.t)
        margin = 0.1 * (right - left)
        if min(right - step, step - left) < margin:
            if stuck or step >= right or step <= left:
                step = right - margin if abs(step - right) < abs(step - left) else left + margin
                stuck = False
            else:
                stuck = True
        else:
            stuck = False
        p = at(step)
        more += 1
        if p.f > f0 + C1 * p.t * s0 or p.f >= bracket[low].f:
            bracket[1 - low] = p
            low = 0 if bracket[0].f <= bracket[1].f else 1
        else:
            if abs(p.slope) <= -C2 * s0:
                return p, more + 1
            if p.slope * (bracket[1 - low].t - bracket[low].t) >= 0:
                bracket[1 - low] = bracket[low]
            bracket[low] = p
    return bracket[low], more + 1


def lbfgs(closure: Callable[[], torch.Tensor], params: Sequence[torch.Tensor], max_iter: int,
          max_eval: int | None = None, history: int = 100, tol_grad: float = 1e-7,
          tol_change: float = 1e-9) -> dict:
    """Minimise ``closure()`` over the leaf tensors ``params`` in place.

    Args:
        closure: zeroes the gradients, evaluates the loss (a scalar tensor), calls ``backward()`` and returns the
            loss; called with gradients enabled.
        params: the unknowns (leaf tensors with ``requires_grad``); a missing gradient counts as zero.
        max_iter: iterations (one line search each); max_eval: loss evaluations (default ``1.25 * max_iter``).
        history: curvature pairs kept; tol_grad: stop when no gradient entry exceeds it; tol_change: stop when
            the loss, or every entry of a step, changes less than this.
    Returns:
        ``{"loss": the first evaluation's loss (float), "evaluations": int, "iterations": int}``; ``params`` hold
        the last accepted point.
    """
    params = list(params)
    if max_eval is None:
        max_eval = max_iter * 5 // 4

    def flat_grad() -> torch.Tensor:
        return torch.cat([(p.grad if p.grad is not None else torch.zeros_like(p)).reshape(-1) for p in params])

    def evaluate() -> tuple[float, torch.Tensor]:
        with torch.enable_grad():
            loss = float(closure().detach())
        return loss, flat_grad()

    sizes = [p.numel() for p in params]
    starts = [sum(sizes[:i]) for i in range(len(params))]

    def move(base: list[torch.Tensor], d: torch.Tensor, t: float) -> None:
        """params = base + t d."""
        with torch.no_grad():
            for p, x, lo, size in zip(params, base, starts, sizes, strict=True):
                p.copy_(x).add_(d[lo:lo + size].view_as(p), alpha=t)

    loss, g = evaluate()
    first, evals, iters = loss, 1, 0
    if float(g.abs().max()) <= tol_grad:
        return {"loss": first, "evaluations": evals, "iterations": 0}
    s_hist: list[torch.Tensor] = []
    y_hist: list[torch.Tensor] = []
    rho: list[float] = []
    scale = 1.0
    d = t = g_prev = None
    while iters < max_iter:
        iters += 1
        if iters == 1:
            d = -g
        else:
            y, s = g - g_prev, d * t
            ys = float(y.dot(s))
            if ys > 1e-10:
                if len(s_hist) == history:
                    s_hist.pop(0), y_hist.pop(0), rho.pop(0)
                s_hist.append(s), y_hist.append(y), rho.append(1.0 / ys)
                scale = ys / float(y.dot(y))
            q = -g
            alpha = [0.0] * len(s_hist)
            for i in range(len(s_hist) - 1, -1, -1):
                alpha[i] = float(s_hist[i].dot(q)) * rho[i]
                q = q - alpha[i] * y_hist[i]
            d = q * scale
            for i in range(len(s_hist)):
                beta = float(y_hist[i].dot(d)) * rho[i]
                d = d + (alpha[i] - beta) * s_hist[i]
        g_prev, loss_prev = g, loss
        t = min(1.0, 1.0 / float(g.abs().sum())) if iters == 1 else 1.0
        slope = float(g.dot(d))
        if slope > -tol_change:  # not a descent direction
            break
        base = [p.detach().clone() for p in params]

        def along(step: float, base=base, d=d) -> tuple[float, torch.Tensor]:
            move(base, d, step)  # every trial step starts from base; the accepted one is set after the search
            return evaluate()

        best, used = _wolfe_search(along, _Point(0.0, loss, g, slope), d, t, max_eval - evals)
        t, loss, g = best.t, best.f, best.g
        move(base, d, t)
        evals += used
        if evals >= max_eval or iters == max_iter:
            break
        if float(g.abs().max()) <= tol_grad or float((d * t).abs().max()) <= tol_change:
            break
        if abs(loss - loss_prev) < tol_change:
            break
    return {"loss": first, "evaluations": evals, "iterations": iters}
