"""The project's L-BFGS (mgt.fitting.lbfgs) against torch.optim.LBFGS with the strong-Wolfe line search."""

import math

import pytest
import torch

from mgt.fitting.lbfgs import _cubic_min, lbfgs


def _rosenbrock(x):
    return ((1 - x[..., :-1]) ** 2 + 100 * (x[..., 1:] - x[..., :-1] ** 2) ** 2).sum()


def _problems():
    torch.manual_seed(0)
    a = torch.randn(12, 12, dtype=torch.float64)
    spd = a @ a.T + 0.1 * torch.eye(12, dtype=torch.float64)
    b = torch.randn(12, dtype=torch.float64)
    yield "quadratic", (lambda x: 0.5 * x @ spd @ x - b @ x), torch.zeros(12, dtype=torch.float64)
    yield "rosenbrock", _rosenbrock, torch.tensor([-1.2, 1.0, -0.5, 0.8], dtype=torch.float64)
    w = torch.randn(30, 5, dtype=torch.float64)
    yield "robust", (lambda x: torch.sqrt(1 + (w @ x - 1) ** 2).sum() + 0.01 * (x ** 4).sum()), torch.ones(5,
                                                                                                    dtype=torch.float64)


def _run_torch(fn, x0, max_iter, history, max_eval=None):
    x = x0.clone().requires_grad_(True)
    opt = torch.optim.LBFGS([x], lr=1.0, max_iter=max_iter, max_eval=max_eval, history_size=history,
                            tolerance_grad=1e-12, tolerance_change=1e-14, line_search_fn="strong_wolfe")
    calls = []

    def closure():
        opt.zero_grad()
        loss = fn(x)
        loss.backward()
        calls.append(float(loss.detach()))
        return loss

    opt.step(closure)
    return x.detach(), calls


def _run_ours(fn, x0, max_iter, history, max_eval=None):
    x = x0.clone().requires_grad_(True)
    calls = []

    def closure():
        x.grad = None
        loss = fn(x)
        loss.backward()
        calls.append(float(loss.detach()))
        return loss

    info = lbfgs(closure, [x], max_iter=max_iter, max_eval=max_eval, history=history, tol_grad=1e-12,
                 tol_change=1e-14)
    assert info["evaluations"] == len(calls)
    return x.detach(), calls


@pytest.mark.parametrize("max_iter,history,max_eval", [(5, 3, None), (40, 5, None), (200, 20, None), (30, 10, 12)])
def test_same_steps_as_torch_lbfgs(max_iter, history, max_eval):
    for name, fn, x0 in _problems():
        x_ref, calls_ref = _run_torch(fn, x0, max_iter, history, max_eval)
        x, calls = _run_ours(fn, x0, max_iter, history, max_eval)
        assert len(calls) == len(calls_ref), name
        # the same evaluations; round-off (float steps against torch's 0-d tensors) grows along Rosenbrock's valley
        assert calls == pytest.approx(calls_ref, rel=1e-6, abs=1e-12), name
        assert torch.allclose(x, x_ref, rtol=1e-6, atol=1e-8), name


def test_minimises_rosenbrock_and_keeps_several_tensors_in_step():
    a = torch.tensor([-1.2, 1.0], dtype=torch.float64, requires_grad=True)
    b = torch.tensor([0.5], dtype=torch.float64, requires_grad=True)
    unused = torch.zeros(2, dtype=torch.float64, requires_grad=True)  # no gradient: counts as zero, stays put

    def closure():
        for t in (a, b, unused):
            t.grad = None
        loss = _rosenbrock(torch.cat([a, b]))
        loss.backward()
        return loss

    info = lbfgs(closure, [a, b, unused], max_iter=500, max_eval=1000, history=10, tol_grad=1e-10, tol_change=1e-14)
    assert torch.allclose(torch.cat([a, b]).detach(), torch.ones(3, dtype=torch.float64), atol=1e-6)
    assert torch.equal(unused.detach(), torch.zeros(2, dtype=torch.float64))
    assert info["loss"] == pytest.approx(float(_rosenbrock(torch.tensor([-1.2, 1.0, 0.5], dtype=torch.float64))))


def test_stops_at_once_at_a_stationary_point():
    x = torch.ones(3, dtype=torch.float64, requires_grad=True)
    calls = []

    def closure():
        x.grad = None
        loss = ((x - 1) ** 2).sum()
        loss.backward()
        calls.append(1)
        return loss

    info = lbfgs(closure, [x], max_iter=10)
    assert info == {"loss": 0.0, "evaluations": 1, "iterations": 0}


def test_cubic_min_of_a_cubic_and_its_fallbacks():
    # f(t) = (t - 1)^2 (t + 2): f(0) = 2, f'(0) = -3, f(2) = 4, f'(2) = 9; local minimum at t = 1
    assert _cubic_min(0.0, 2.0, -3.0, 2.0, 4.0, 9.0) == pytest.approx(1.0)
    assert _cubic_min(2.0, 4.0, 9.0, 0.0, 2.0, -3.0) == pytest.approx(1.0)  # either order
    assert _cubic_min(0.0, 2.0, -3.0, 2.0, 4.0, 9.0, lo=1.5, hi=3.0) == 1.5  # clipped to the bounds
    # no real minimiser (slopes 1 and 1, a rise of 2/3: d1 = 0, d1^2 - g1 g2 < 0): the midpoint of the bounds
    assert _cubic_min(0.0, 0.0, 1.0, 1.0, 2.0 / 3.0, 1.0, lo=0.0, hi=4.0) == 2.0
    # degenerate (a vanishing denominator, equal steps): the midpoint, never an exception or NaN
    assert _cubic_min(0.0, 0.0, 1.0, 1.0, 1.0, 1.0, lo=0.0, hi=4.0) == 2.0
    assert _cubic_min(1.0, 0.0, 1.0, 1.0, 0.0, 1.0, lo=0.5, hi=1.5) == 1.0
    assert math.isfinite(_cubic_min(0.0, 0.0, 0.0, 1.0, 0.0, 0.0))
