import math

import numpy as np
import pytest

from mgt.inference.temporal import OneEuroFilter, one_euro


def test_first_frame_passes_through_unchanged(rng):
    x = rng.standard_normal((10, 3)).astype(np.float32)
    filt = OneEuroFilter(min_cutoff=0.1, beta=5.0)
    y = filt(x)
    assert y.dtype == np.float32 and y.shape == x.shape
    np.testing.assert_array_equal(y, x)
    assert y is not x and filt.n_frames == 1
    x[:] = 0  # the filter keeps its own copy
    np.testing.assert_array_equal(filt.state_dict()["x"], y)


def test_constant_signal_stays_constant(rng):
    x = rng.standard_normal((7, 3))
    filt = OneEuroFilter(min_cutoff=0.5, beta=2.0, d_cutoff=3.0, fps=60)
    for _ in range(50):
        np.testing.assert_array_equal(filt(x), x)
    np.testing.assert_array_equal(one_euro(np.stack([x] * 20), beta=1.0), np.stack([x] * 20))


def test_hand_computed_three_samples():
    # x = 0, 1, 3 at 10 fps (Te = 0.1 s); min_cutoff = 1, beta = 0.5, d_cutoff = 2.
    # alpha(fc) = 1 / (1 + tau / Te), tau = 1 / (2 pi fc)
    # alpha_d = 1 / (1 + 1 / (2 pi 2 0.1))                       = 0.5568627241441778
    # frame 1: x_hat = 0, dx_hat = 0 (passes through)
    # frame 2: dx = (1 - 0) / 0.1 = 10;  dx_hat = alpha_d * 10   = 5.568627241441778
    #          fc = 1 + 0.5 * 5.568627...                        = 3.784313620720889
    #          alpha = 1 / (1 + 1 / (2 pi 3.784313... 0.1))      = 0.7039453171275503
    #          x_hat = alpha * 1 + (1 - alpha) * 0               = 0.7039453171275503
    # frame 3: dx = (3 - 0.70394...) / 0.1                       = 22.9605468287245
    #          dx_hat = alpha_d * 22.96... + (1 - alpha_d) * 5.56... = 15.253538960912518
    #          fc = 1 + 0.5 * 15.2535...                         = 8.62676948045626
    #          alpha = 1 / (1 + 1 / (2 pi 8.6267... 0.1))        = 0.8442454727903224
    #          x_hat = alpha * 3 + (1 - alpha) * 0.70394...      = 2.6423790884216354
    alpha_d = 1 / (1 + 1 / (2 * math.pi * 2 * 0.1))
    assert alpha_d == pytest.approx(0.5568627241441778, rel=1e-15)
    expected = [0.0, 0.7039453171275503, 2.6423790884216354]
    params = {"min_cutoff": 1.0, "beta": 0.5, "d_cutoff": 2.0}

    filt = OneEuroFilter(fps=10.0, **params)
    got = [float(filt(np.array(v))) for v in (0.0, 1.0, 3.0)]
    np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(one_euro(np.array([0.0, 1.0, 3.0]), fps=10.0, **params), expected, rtol=1e-12)

    # the same with explicit timestamps (fps unused), and with a negative signal (|dx_hat| in the cutoff)
    filt = OneEuroFilter(fps=99.0, **params)
    got = [float(filt(np.array(v), t=t)) for v, t in ((0.0, 5.0), (1.0, 5.1), (3.0, 5.2))]
    np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-15)
    neg = one_euro(-np.array([[0.0], [1.0], [3.0]]), fps=10.0, **params)
    np.testing.assert_allclose(neg[:, 0], -np.array(expected), rtol=1e-12)


def test_irregular_timestamps():
    # a doubled period gives alpha = 1 / (1 + tau / (2 Te)); beta = 0 makes it a plain low-pass filter
    times = np.array([0.0, 0.1, 0.3])
    got = one_euro(np.array([0.0, 1.0, 1.0]), min_cutoff=1.0, times=times)
    tau = 1 / (2 * math.pi)
    a1 = 1 / (1 + tau / 0.1)
    a2 = 1 / (1 + tau / 0.2)
    np.testing.assert_allclose(got, [0.0, a1, a1 + a2 * (1 - a1)], rtol=1e-12)


def test_reduces_noise_on_a_constant_signal(rng):
    clean = rng.standard_normal((50, 3))
    noisy = clean + 0.01 * rng.standard_normal((300, 50, 3))
    out = one_euro(noisy, min_cutoff=1.0, beta=0.0, fps=30.0)
    warm = 30
    var_in = np.var(noisy[warm:] - clean)
    var_out = np.var(out[warm:] - clean)
    # an exponential average with alpha ~ 0.17 keeps alpha / (2 - alpha) ~ 9.5% of white-noise variance
    assert var_out < 0.2 * var_in
    # a moderate beta still smooths noise this small
    assert np.var(one_euro(noisy, min_cutoff=1.0, beta=0.1)[warm:] - clean) < 0.5 * var_in


def test_large_beta_tracks_a_ramp_with_less_lag():
    fps = 30.0
    t = np.arange(90) / fps
    ramp = np.stack([2.0 * t, -1.0 * t, 0.5 * t + 3.0], axis=1)[:, None, :]  # (F, 1, 3)
    lag = {}
    for beta in (0.0, 10.0):
        out = one_euro(ramp, min_cutoff=1.0, beta=beta, fps=fps)
        lag[beta] = np.abs(out - ramp)[45:].mean()
    # beta = 0: the steady-state lag of a first-order low-pass is tau * slope (tau = 0.16 s) for every element
    assert lag[0.0] == pytest.approx(1 / (2 * math.pi) * (2.0 + 1.0 + 0.5) / 3, rel=0.02)
    assert lag[10.0] < 0.2 * lag[0.0]


def test_state_dict_resume_is_exact(tmp_path, rng):
    frames = np.cumsum(rng.standard_normal((40, 6, 3)), axis=0).astype(np.float32)
    times = np.cumsum(rng.uniform(0.05, 0.1, 40))  # explicit t always after a None step (+1/fps)
    params = {"min_cutoff": 0.7, "beta": 0.3, "d_cutoff": 1.5, "fps": 25.0}

    full = OneEuroFilter(**params)
    expected = [full(x, t=t if k % 3 else None) for k, (x, t) in enumerate(zip(frames, times, strict=True))]

    first = OneEuroFilter(**params)
    got = [first(x, t=t if k % 3 else None) for k, (x, t) in enumerate(zip(frames[:17], times[:17], strict=True))]
    np.savez(tmp_path / "state.npz", **first.state_dict())
    del first

    resumed = OneEuroFilter()  # default parameters: the state brings its own
    with np.load(tmp_path / "state.npz") as archive:
        resumed.load_state_dict(dict(archive))
    assert (resumed.min_cutoff, resumed.beta, resumed.d_cutoff, resumed.fps) == (0.7, 0.3, 1.5, 25.0)
    assert resumed.n_frames == 17
    for k in range(17, 40):
        got.append(resumed(frames[k], t=times[k] if k % 3 else None))
    for a, b in zip(got, expected, strict=True):
        assert a.dtype == np.float32
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(resumed.state_dict()["x"], full.state_dict()["x"])
    assert resumed.state_dict()["t"] == full.state_dict()["t"]


def test_state_dict_of_a_fresh_filter_and_reset(rng):
    filt = OneEuroFilter(beta=0.2)
    state = filt.state_dict()
    assert state["n_frames"] == 0 and math.isnan(state["t"]) and state["x"].size == 0
    other = OneEuroFilter()
    other(np.ones(3))
    other.load_state_dict(state)  # back to "no frame seen", with beta = 0.2
    assert other.n_frames == 0 and other.beta == 0.2
    x = rng.standard_normal((4, 2))
    np.testing.assert_array_equal(other(x), x)
    other.reset()
    np.testing.assert_array_equal(other(np.arange(5.0)), np.arange(5.0))  # a new shape after reset()

    s = other.state_dict()
    s["x"][:] = 123.0  # state_dict returns copies
    assert other.state_dict()["x"][0] == 0.0


def test_dtypes():
    assert one_euro(np.arange(12, dtype=np.int32).reshape(4, 3)).dtype == np.float64
    assert one_euro(np.zeros((3, 2), dtype=np.float16)).dtype == np.float16
    assert OneEuroFilter()([1, 2, 3]).dtype == np.float64


@pytest.mark.parametrize("name", ["min_cutoff", "d_cutoff", "fps"])
@pytest.mark.parametrize("value", [0.0, -1.0, float("nan"), float("inf"), "1", None, True])
def test_bad_params_raise(name, value):
    with pytest.raises(ValueError, match=name):
        OneEuroFilter(**{name: value})
    with pytest.raises(ValueError, match=name):
        one_euro(np.zeros((2, 3)), **{name: value})


@pytest.mark.parametrize("value", [-0.1, float("nan"), float("inf"), "0"])
def test_bad_beta_raises(value):
    with pytest.raises(ValueError, match="beta"):
        OneEuroFilter(beta=value)
    OneEuroFilter(beta=0)  # zero is allowed


def test_bad_frames_raise_and_leave_the_state_unchanged(rng):
    frames = rng.standard_normal((6, 5, 3))
    ref = OneEuroFilter(beta=1.0)
    expected = [ref(x) for x in frames]

    filt = OneEuroFilter(beta=1.0)
    got = [filt(frames[0]), filt(frames[1], t=1 / 30)]
    with pytest.raises(ValueError, match="shape"):
        filt(np.zeros((4, 3)))
    with pytest.raises(ValueError, match="x.*NaN"):
        filt(np.where(np.eye(5, 3) == 1, np.nan, frames[2]))
    with pytest.raises(ValueError, match="dtype"):
        filt(frames[2].astype(complex))
    with pytest.raises(ValueError, match="increase"):
        filt(frames[2], t=1 / 30)
    with pytest.raises(ValueError, match="t:"):
        filt(frames[2], t=float("nan"))
    got += [filt(x) for x in frames[2:]]
    for a, b in zip(got, expected, strict=True):
        np.testing.assert_array_equal(a, b)

    with pytest.raises(ValueError, match="frames"):
        one_euro(np.zeros((0, 3)))
    with pytest.raises(ValueError, match=r"frames\[1\].*NaN"):
        one_euro(np.array([0.0, np.nan]))
    with pytest.raises(ValueError, match="times"):
        one_euro(np.zeros((3, 2)), times=[0.0, 0.1])
    with pytest.raises(ValueError, match=r"times\[2\]"):
        one_euro(np.zeros((3, 2)), times=[0.0, 0.1, 0.1])


def test_bad_state_raises_and_leaves_the_filter_unchanged():
    filt = OneEuroFilter(beta=0.5)
    filt(np.zeros(3))
    good = filt.state_dict()
    for key, value, match in [
        ("x", None, "missing"),
        ("beta", -1.0, "beta"),
        ("fps", np.array([1.0, 2.0]), "fps"),
        ("n_frames", -2, "n_frames"),
        ("n_frames", 1.5, "n_frames"),
        ("dx", np.zeros(4), "shape"),
        ("x", np.full(3, np.inf), "x"),
        ("t", float("nan"), "t"),
    ]:
        state = dict(good)
        if value is None:
            del state[key]
        else:
            state[key] = value
        with pytest.raises(ValueError, match=match):
            filt.load_state_dict(state)
        assert filt.beta == 0.5 and filt.n_frames == 1


# ---------------------------------------------------------------------------------------------- gaussian_smooth
def test_gaussian_keeps_straight_lines_exactly_and_is_zero_phase(rng):
    """A constant-velocity trajectory passes unchanged (point-reflected ends); a time-reversed clip gives the
    time-reversed result (no lag either way)."""
    from mgt.inference.temporal import gaussian_smooth

    t = np.arange(15.0)
    line = t[:, None, None] * rng.standard_normal((1, 4, 3)) + rng.standard_normal((1, 4, 3))
    np.testing.assert_allclose(gaussian_smooth(line, 2.0), line, atol=1e-12)
    x = rng.standard_normal((15, 4, 3))
    np.testing.assert_allclose(gaussian_smooth(x[::-1], 1.5)[::-1], gaussian_smooth(x, 1.5), atol=1e-12)


def test_gaussian_hand_computed_middle_sample_and_blocks(rng):
    from mgt.inference.temporal import gaussian_smooth

    x = np.zeros((17, 1))
    x[8] = 1.0  # an impulse far from the ends: the output is the normalised kernel itself (radius 4 sigma)
    g = np.exp(-0.5 * (np.arange(-4, 5) / 1.0) ** 2)
    np.testing.assert_allclose(gaussian_smooth(x, 1.0)[:, 0], np.r_[np.zeros(4), g / g.sum(), np.zeros(4)],
                               atol=1e-12)
    big = rng.standard_normal((12, 50, 3)).astype(np.float32)
    whole = gaussian_smooth(big, 1.3)
    out = np.empty_like(big)
    gaussian_smooth(big, 1.3, out=out, block_bytes=64)  # a few elements per block: the same result
    np.testing.assert_array_equal(out, whole)
    assert whole.dtype == np.float32 and np.array_equal(gaussian_smooth(big, 0.0), big)
    assert np.array_equal(gaussian_smooth(big[:1], 3.0), big[:1])


def test_gaussian_cuts_acceleration_of_noise_and_checks_inputs(rng):
    from mgt.inference.temporal import gaussian_smooth

    x = rng.standard_normal((60, 30, 3))
    y = gaussian_smooth(x, 1.5)
    assert np.diff(y, 2, axis=0).std() < 0.1 * np.diff(x, 2, axis=0).std()
    with pytest.raises(ValueError, match="sigma"):
        gaussian_smooth(x, -1.0)
    with pytest.raises(ValueError, match="frames"):
        gaussian_smooth(np.zeros((0, 3)), 1.0)
    bad = x.copy()
    bad[5, 2, 1] = np.nan
    with pytest.raises(ValueError, match="frames"):
        gaussian_smooth(bad, 1.0)
    with pytest.raises(ValueError, match="out: expected shape"):
        gaussian_smooth(x, 1.0, out=np.zeros((3, 3)))


# ---------------------------------------------------------------------------------------------- constant_size
def test_constant_size_gives_every_frame_the_median_size(rng):
    """Three 'parts' (point clusters) scaled by 0.9, 1.0, 1.2 in three frames and moved: every frame comes back with
    the median size (1.0's), its centroid where it was, its shape (up to scale) unchanged."""
    from mgt.inference.temporal import constant_size, part_size, rigid_cores

    base = rng.standard_normal((30, 3))
    parts = [np.arange(0, 10), np.arange(10, 20), np.arange(20, 30)]
    frames = np.stack([base * s + off for s, off in ((0.9, 1.0), (1.0, -2.0), (1.2, 0.5))])
    sizes = [part_size(f, parts) for f in frames]
    np.testing.assert_allclose(np.array(sizes) / sizes[1], [0.9, 1.0, 1.2])
    out = np.empty_like(frames)
    rep = constant_size(frames, parts, out=out)
    np.testing.assert_allclose([part_size(f, parts) for f in out], sizes[1])
    np.testing.assert_allclose(out.mean(1), frames.mean(1), atol=1e-12)
    np.testing.assert_allclose(out[2] - out[2].mean(0), (base - base.mean(0)) * 1.0, atol=1e-12)
    assert rep["scale_min"] == pytest.approx(1 / 1.2) and rep["scale_max"] == pytest.approx(1 / 0.9)
    constant_size(frames, parts)  # in place
    np.testing.assert_allclose(frames, out)
    w = np.zeros((5, 3))
    w[:4, 0], w[4, 1] = 1.0, 0.5  # 4 vertices rigid on bone 0, one blended vertex
    assert [p.tolist() for p in rigid_cores(w, min_vertices=2)] == [[0, 1, 2, 3]]
    with pytest.raises(ValueError, match="no rigid part"):
        constant_size(frames, [])
    with pytest.raises(ValueError, match="centres: expected shape"):
        constant_size(frames, parts, centres=np.zeros((2, 3)))
    with pytest.raises(ValueError, match="without a measurable size"):
        constant_size(np.zeros((2, 30, 3)), parts)
