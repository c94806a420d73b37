"""FeaStConv: equality with torch_geometric (outputs and all gradients), batching, padding, gradcheck, checks."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from mgt.nn.feast import FeaStConv, feast_conv, neighbour_index


def _pyg_nn():
    """torch_geometric.nn, or skip the calling test (only the comparisons with torch_geometric need it)."""
    return pytest.importorskip("torch_geometric.nn")


def _icosphere_edges():
    import trimesh

    mesh = trimesh.creation.icosphere(subdivisions=2)
    return len(mesh.vertices), np.asarray(mesh.edges_unique, dtype=np.int64)


def _pyg_batched(conv, x: torch.Tensor, edges: np.ndarray) -> torch.Tensor:
    """torch_geometric on a (B, n, C) batch: both edge directions, vertex offsets per sample.

    The edges are made unique first (torch_geometric would count a repeated edge twice, ours once).
    """
    B, n, C = x.shape
    edges = np.unique(np.sort(np.asarray(edges), axis=1), axis=0)
    both = np.concatenate([edges, edges[:, ::-1]]).T  # (2, 2E)
    ei = np.concatenate([both + b * n for b in range(B)], axis=1)
    return conv(x.reshape(B * n, C), torch.from_numpy(np.ascontiguousarray(ei))).view(B, n, -1)


def _assert_close(actual: torch.Tensor, expected: torch.Tensor, tol: float = 1e-5, what: str = "") -> None:
    """max |actual - expected| <= tol * max(1, max |expected|) (absolute for O(1) values, relative for sums)."""
    scale = max(1.0, expected.abs().max().item())
    err = (actual - expected).abs().max().item()
    assert err <= tol * scale, f"{what}: max error {err:.3e} > {tol:g} * {scale:.3g}"


def _compare_with_pyg(edges, n, B, c_in, c_out, heads, seed=0, bias=True, weight_scale=1.0, dtype=torch.float32):
    pyg_nn = _pyg_nn()
    torch.manual_seed(seed)
    ref = pyg_nn.FeaStConv(c_in, c_out, heads, bias=bias).to(dtype)
    with torch.no_grad():
        ref.u.weight.mul_(weight_scale)
    ours = FeaStConv.from_torch_geometric(ref, edges, n).to(dtype)
    x = torch.randn(B, n, c_in, dtype=dtype)
    gy = torch.randn(B, n, c_out, dtype=dtype)
    x_ref = x.clone().requires_grad_()
    x_our = x.clone().requires_grad_()
    y_ref = _pyg_batched(ref, x_ref, edges)
    y_our = ours(x_our)
    assert y_our.shape == (B, n, c_out) and y_our.dtype == dtype
    tol = 1e-5 if dtype == torch.float32 else 1e-10
    _assert_close(y_our, y_ref, tol, what="output")
    y_ref.backward(gy)
    y_our.backward(gy)
    _assert_close(x_our.grad, x_ref.grad, tol, what="grad x")
    ref_params = dict(ref.named_parameters())
    our_params = dict(ours.named_parameters())
    assert set(ref_params) == set(our_params)
    for name, p in our_params.items():
        assert p.grad is not None, name
        _assert_close(p.grad, ref_params[name].grad, tol, what=f"grad {name}")
    return ours


# ------------------------------------------------------------------ neighbour index


def test_neighbour_index_layout():
    # a path 0-1-2 plus vertex 3 tied to 1; a duplicate, a reversed duplicate and a self loop are dropped
    edges = np.array([[0, 1], [1, 2], [3, 1], [1, 0], [2, 1], [2, 2]])
    idx, mask = neighbour_index(5, edges)
    assert idx.dtype == torch.int64 and mask.dtype == torch.bool
    assert idx.shape == (5, 4)  # K = 1 + max degree (vertex 1 has 3 neighbours)
    assert idx[:, 0].tolist() == list(range(5))  # self loop first
    assert idx[1].tolist() == [1, 0, 2, 3]
    assert idx[0, :2].tolist() == [0, 1] and idx[2, :2].tolist() == [2, 1] and idx[3, :2].tolist() == [3, 1]
    assert mask.sum(1).tolist() == [2, 4, 2, 2, 1]  # vertex 4 is isolated: only itself
    assert bool((idx[~mask] == torch.arange(5).unsqueeze(1).expand(5, 4)[~mask]).all())  # padding repeats i
    idx_t, mask_t = neighbour_index(5, torch.from_numpy(edges))
    assert torch.equal(idx, idx_t) and torch.equal(mask, mask_t)


def test_neighbour_index_of_random_graphs_against_sets():
    rng = np.random.default_rng(3)
    for n in (1, 2, 7, 300):
        edges = rng.integers(0, n, (4 * n, 2))
        idx, mask = neighbour_index(n, edges)
        for i in range(n):
            out = {int(b) for a, b in edges if a == i and b != i}
            into = {int(a) for a, b in edges if b == i and a != i}
            want = sorted(out | into)
            assert idx[i][mask[i]].tolist() == [i, *want], i


@pytest.mark.parametrize("bad", [np.zeros((3, 3), np.int64), np.array([[0, 5]]), np.array([[-1, 0]]), np.zeros((2, 2))])
def test_neighbour_index_rejects_bad_edges(bad):
    with pytest.raises(ValueError, match="edges"):
        neighbour_index(5, bad)


# ------------------------------------------------------------------ equality with torch_geometric


@pytest.mark.parametrize(
    "c_in,c_out,heads,bias", [(16, 16, 8, True), (3, 5, 1, True), (7, 4, 3, False), (5, 9, 4, True)]
)
def test_matches_torch_geometric_icosphere(c_in, c_out, heads, bias):
    n, edges = _icosphere_edges()
    _compare_with_pyg(edges, n, B=3, c_in=c_in, c_out=c_out, heads=heads, bias=bias)


def test_matches_torch_geometric_random_graph_blocks():
    """A random graph with uneven degrees, with blocks of several samples and of partial vertex ranges."""
    rng = np.random.default_rng(0)
    n = 60
    edges = rng.integers(0, n, size=(150, 2))
    ours = _compare_with_pyg(edges, n, B=5, c_in=6, c_out=7, heads=3, seed=1)
    x = torch.randn(5, n, 6)
    with torch.no_grad():
        y = ours(x)
        for chunk_rows in (1, 17, 60, 130, 1000):  # vertex ranges, one sample, and 2 / 16 samples per block
            other = FeaStConv(6, 7, 3, neighbours=(ours.idx, ours.mask), chunk_rows=chunk_rows)
            other.load_state_dict(ours.state_dict())
            torch.testing.assert_close(other(x), y, rtol=1e-6, atol=1e-6)


def test_matches_torch_geometric_body_template(body):
    from mesh_ops.topology import unique_edges

    edges = unique_edges(body.faces)
    n = int(body.faces.max()) + 1
    assert n == 13348
    ours = _compare_with_pyg(edges, n, B=2, c_in=16, c_out=16, heads=8, seed=2)
    assert ours.num_neighbours == 9


def test_saturated_attention_uses_exact_softmax(monkeypatch):
    """Logit spreads beyond exp's range (u scaled by 1e4) take the exact softmax and still match torch_geometric.

    float64, because in float32 such logits carry rounding errors of ~1e-4 in either implementation.
    """
    from mgt.nn import feast

    n, edges = _icosphere_edges()
    ours = _compare_with_pyg(edges, n, B=2, c_in=8, c_out=4, heads=6, weight_scale=1e4, seed=3, dtype=torch.float64)
    monkeypatch.setitem(feast._TINY, torch.float64, 0.0)  # without the fallback the per-vertex shifts underflow
    with torch.no_grad():
        assert not torch.isfinite(ours(torch.randn(2, n, 8, dtype=torch.float64))).all()


def test_float64_matches_torch_geometric():
    n, edges = _icosphere_edges()
    _compare_with_pyg(edges, n, B=2, c_in=4, c_out=3, heads=2, dtype=torch.float64)


def test_state_dict_is_interchangeable_with_torch_geometric():
    pyg_nn = _pyg_nn()
    n, edges = _icosphere_edges()
    torch.manual_seed(0)
    ref = pyg_nn.FeaStConv(5, 6, 4)
    ours = FeaStConv(5, 6, 4, edges, n)
    assert set(ours.state_dict()) == set(ref.state_dict())
    ours.load_state_dict(ref.state_dict())  # strict
    x = torch.randn(1, n, 5)
    with torch.no_grad():
        _assert_close(ours(x), _pyg_batched(ref, x, edges))


def test_initialisation_matches_torch_geometric_distribution():
    ours = FeaStConv(64, 32, 8, np.array([[0, 1]]), 2)
    bound = 1.0 / 8.0
    assert ours.lin.weight.shape == (8 * 32, 64) and ours.u.weight.shape == (8, 64)
    assert ours.c.shape == (8,) and ours.bias.shape == (32,)
    assert ours.lin.bias is None and ours.u.bias is None
    assert ours.lin.weight.abs().max() <= bound and ours.lin.weight.abs().max() > 0.9 * bound
    assert ours.u.weight.abs().max() <= bound


# ------------------------------------------------------------------ batching, padding, gradients


def test_batch_equals_single_calls():
    n, edges = _icosphere_edges()
    torch.manual_seed(0)
    layer = FeaStConv(6, 5, 4, edges, n, chunk_rows=100)
    x = torch.randn(4, n, 6)
    with torch.no_grad():
        y = layer(x)
        for b in range(4):
            torch.testing.assert_close(layer(x[b : b + 1])[0], y[b], rtol=1e-6, atol=1e-6)


def test_padding_does_not_influence_result():
    n, edges = _icosphere_edges()
    idx, mask = neighbour_index(n, edges)
    assert (~mask).any()  # the icosphere has degree-5 vertices, so there is padding
    torch.manual_seed(0)
    a = FeaStConv(4, 3, 5, neighbours=(idx, mask))
    junk = idx.clone()
    junk[~mask] = torch.randint(0, n, (int((~mask).sum()),))  # padded slots point at arbitrary vertices
    b = FeaStConv(4, 3, 5, neighbours=(junk, mask))
    b.load_state_dict(a.state_dict())
    x = (10 * torch.randn(2, n, 4)).requires_grad_()
    gy = torch.randn(2, n, 3)
    ya = a(x)
    (gxa,) = torch.autograd.grad(ya, x, gy)
    yb = b(x)
    (gxb,) = torch.autograd.grad(yb, x, gy)
    torch.testing.assert_close(ya, yb, rtol=1e-6, atol=1e-6)
    torch.testing.assert_close(gxa, gxb, rtol=1e-6, atol=1e-6)


def test_no_grad_path_equals_autograd_path():
    n, edges = _icosphere_edges()
    torch.manual_seed(0)
    layer = FeaStConv(5, 4, 3, edges, n)
    x = torch.randn(2, n, 5)
    with torch.no_grad():
        y0 = layer(x)
    y1 = layer(x.requires_grad_())
    assert y1.requires_grad and not y0.requires_grad
    torch.testing.assert_close(y0, y1.detach(), rtol=0, atol=0)


@pytest.mark.parametrize("chunk_rows", [2, 4, 13])  # vertex ranges; 2 samples per block with a partial group
def test_gradcheck_float64(chunk_rows):
    # 6 vertices with degrees 1..3 (padding present) and a self loop in the input
    edges = np.array([[0, 1], [1, 2], [2, 0], [2, 3], [3, 4], [4, 4], [5, 3]])
    idx, mask = neighbour_index(6, edges)
    torch.manual_seed(0)
    M, C_in, C_out = 3, 4, 2
    x = torch.randn(3, 6, C_in, dtype=torch.float64, requires_grad=True)
    W = torch.randn(M * C_out, C_in, dtype=torch.float64, requires_grad=True)
    U = torch.randn(M, C_in, dtype=torch.float64, requires_grad=True)
    c = torch.randn(M, dtype=torch.float64, requires_grad=True)
    b = torch.randn(C_out, dtype=torch.float64, requires_grad=True)

    def f(x, W, U, c, b):
        return feast_conv(x, W, U, c, b, idx, mask, chunk_rows=chunk_rows)

    assert torch.autograd.gradcheck(f, (x, W, U, c, b), eps=1e-6, atol=1e-7)
    # subsets of the inputs requiring grad take the other branches of the backward pass
    assert torch.autograd.gradcheck(lambda W, b: f(x.detach(), W, U.detach(), c.detach(), b), (W, b))
    assert torch.autograd.gradcheck(lambda U: f(x.detach(), W.detach(), U, c.detach(), None), (U,))


def test_gradients_through_module_reach_every_parameter():
    n, edges = _icosphere_edges()
    layer = FeaStConv(3, 4, 2, edges, n)
    layer(torch.randn(2, n, 3)).square().sum().backward()
    for name, p in layer.named_parameters():
        assert p.grad is not None and torch.isfinite(p.grad).all() and p.grad.abs().sum() > 0, name


# ------------------------------------------------------------------ input checks


def test_rejects_wrong_input_shape():
    layer = FeaStConv(4, 3, 2, np.array([[0, 1], [1, 2]]), 3)
    for bad in (torch.randn(3, 4), torch.randn(1, 4, 4), torch.randn(1, 3, 5), torch.randn(1, 1, 3, 4)):
        with pytest.raises(ValueError, match=r"x must have shape \(B, 3, 4\)"):
            layer(bad)
    with pytest.raises(ValueError, match="x must be a floating-point"):
        layer(torch.ones(1, 3, 4, dtype=torch.int64))
    with pytest.raises(ValueError, match="x must be a torch.Tensor"):
        layer(np.zeros((1, 3, 4)))


def test_rejects_bad_construction():
    edges = np.array([[0, 1]])
    with pytest.raises(ValueError, match="n"):
        FeaStConv(2, 2, 1, edges)
    with pytest.raises(ValueError, match="exactly one"):
        FeaStConv(2, 2, 1)
    idx, mask = neighbour_index(2, edges)
    with pytest.raises(ValueError, match="rows but n"):
        FeaStConv(2, 2, 1, neighbours=(idx, mask), n=3)
    with pytest.raises(ValueError, match="neighbours"):
        FeaStConv(2, 2, 1, neighbours=(idx, mask[:, :1]))
    with pytest.raises(ValueError, match="positive"):
        FeaStConv(0, 2, 1, edges, 2)


def test_rejects_torch_geometric_layer_of_other_sizes():
    ref = _pyg_nn().FeaStConv(3, 2, 2)
    with pytest.raises(ValueError, match="in, out, heads"):
        FeaStConv(2, 2, 1, np.array([[0, 1]]), 2).load_torch_geometric(ref)


def test_functional_rejects_bad_shapes():
    idx, mask = neighbour_index(3, np.array([[0, 1], [1, 2]]))
    W, U, c, b = torch.randn(4, 5), torch.randn(2, 5), torch.randn(2), torch.randn(2)
    assert feast_conv(torch.randn(2, 3, 5), W, U, c, b, idx, mask).shape == (2, 3, 2)
    with pytest.raises(ValueError, match=r"x must have shape \(B, 3, 5\)"):
        feast_conv(torch.randn(2, 4, 5), W, U, c, b, idx, mask)
    with pytest.raises(ValueError, match="lin_weight"):
        feast_conv(torch.randn(2, 3, 5), torch.randn(5, 5), U, c, b, idx, mask)
    with pytest.raises(ValueError, match="bias"):
        feast_conv(torch.randn(2, 3, 5), W, U, c, torch.randn(3), idx, mask)
    with pytest.raises(ValueError, match="mask"):
        feast_conv(torch.randn(2, 3, 5), W, U, c, b, idx, mask[:2])
