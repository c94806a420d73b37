"""The mask as network input (silhouette field, ``ModelConfig.mask_input``) and the Laplacian loss term."""

import numpy as np
import pytest
import torch
import trimesh

from mesh_ops import encode
from mgt.model import MGTNet, ModelConfig
from mgt.nn.silhouette import SILHOUETTE_CHANNELS, signed_distance, silhouette_field
from mgt.training.train import (
    LossConfig,
    TrainConfig,
    apply_laplacian,
    compute_loss,
    uniform_laplacian,
    unit_face_normals,
)


def test_signed_distance_of_a_square_by_hand():
    m = np.zeros((11, 11))
    m[3:8, 3:8] = 1  # a 5 x 5 square, centre (5, 5)
    d = signed_distance(m)
    assert d[5, 5] == pytest.approx(2.5)  # 3 pixels to the nearest background pixel, boundary half-way
    assert d[3, 5] == pytest.approx(0.5)  # an edge pixel of the square
    assert d[2, 5] == pytest.approx(-0.5)  # the background pixel just above it
    assert d[0, 5] == pytest.approx(-2.5)
    assert d[0, 0] == pytest.approx(0.5 - np.hypot(3, 3), abs=1e-4)  # diagonal to the corner pixel (3, 3)
    assert (d[m > 0] > 0).all() and (d[m == 0] < 0).all()


def test_signed_distance_without_a_boundary():
    assert (signed_distance(np.ones((4, 6))) > 7).all()
    assert (signed_distance(np.zeros((4, 6))) < -7).all()
    with pytest.raises(ValueError, match="expected"):
        signed_distance(np.zeros((2, 3, 4)))


def test_silhouette_field_channels_and_direction():
    yy, xx = np.mgrid[0:64, 0:64]
    disc = ((xx - 32) ** 2 + (yy - 32) ** 2 <= 15**2).astype(np.float32)
    f = silhouette_field(torch.from_numpy(disc)[None, None])
    assert f.shape == (1, SILHOUETTE_CHANNELS, 64, 64) and f.dtype == torch.float32
    assert f[:, :2].abs().max() <= 1
    fine, coarse, gu, gv = f[0, :, 32, 55].tolist()  # 8 px right of the rim, outside
    assert fine == pytest.approx(np.tanh(-7.5 / 8), abs=0.05) and coarse == pytest.approx(np.tanh(-7.5 / 32), abs=0.02)
    assert gu == pytest.approx(-1, abs=0.01) and abs(gv) < 0.01  # the distance grows toward the disc: -u
    fine, _, gu, gv = f[0, :, 20, 32].tolist()  # inside, above the centre: the nearest rim is up
    assert fine > 0 and abs(gu) < 0.01 and gv == pytest.approx(1, abs=0.01)
    with pytest.raises(ValueError, match=r"\(B, 1, H, W\)"):
        silhouette_field(torch.zeros(1, 2, 8, 8))


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    m = trimesh.creation.icosphere(3)
    return m.vertices * [0.3, 0.3, 0.9], m.faces, tmp_path_factory.mktemp("cache")


def _inputs(v, f, b=2, size=48):
    g = torch.Generator().manual_seed(0)
    targets = np.stack([v * (1 + 0.1 * k) for k in range(b)])
    K = torch.tensor([[60.0, 0, size / 2], [0, 60.0, size / 2], [0, 0, 1]]).expand(b, 3, 3).contiguous()
    return dict(image=torch.rand(b, 3, size, size, generator=g),
                body_dr=torch.from_numpy(encode(v, f, targets)).float(), K=K,
                cam_t=torch.tensor([0.0, 0.0, 3.0]).expand(b, 3).contiguous(),
                centroid=torch.from_numpy(targets.mean(1)).float())


def test_mask_model_reads_the_mask(small):
    v, f, cache = small
    torch.manual_seed(0)
    model = MGTNet(ModelConfig(mask_input=True, out_init_scale=1.0), v, f, cache_dir=cache).eval()
    assert model.afen.in_channels == 4
    assert model.blocks[0].enc[0].in_channels == 9 + 9 + SILHOUETTE_CHANNELS
    inp = _inputs(v, f)
    with pytest.raises(ValueError, match="reads the person mask"):
        model(**inp)
    with pytest.raises(ValueError, match=r"mask: expected \(2, 1, 48, 48\)"):
        model(**inp, mask=torch.ones(2, 1, 24, 24))
    with pytest.raises(ValueError, match="NaN"):
        model(**inp, mask=torch.full((2, 1, 48, 48), float("nan")))
    small_mask = torch.zeros(2, 1, 48, 48)
    small_mask[..., 18:30, 18:30] = 1
    big_mask = torch.zeros(2, 1, 48, 48)
    big_mask[..., 6:42, 6:42] = 1
    with torch.no_grad():
        a = model(**inp, mask=small_mask)["vertices"][-1]
        b = model(**inp, mask=big_mask)["vertices"][-1]
    assert torch.isfinite(a).all() and (a - b).abs().max() > 1e-4
    plain = MGTNet(ModelConfig(), v, f, cache_dir=cache).eval()  # a model without mask input ignores it
    with torch.no_grad():
        assert torch.equal(plain(**inp)["vertices"][-1], plain(**inp, mask=small_mask)["vertices"][-1])


def test_mask_input_must_be_a_bool():
    with pytest.raises(ValueError, match="mask_input"):
        ModelConfig(mask_input="yes")


def test_uniform_laplacian_of_a_tetrahedron_by_hand():
    v = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])
    f = np.array([[0, 1, 2], [0, 1, 3], [0, 2, 3], [1, 2, 3]])
    lap = uniform_laplacian(4, f)
    got = apply_laplacian(lap, torch.from_numpy(v).float()[None])[0].numpy()
    want = v - (v.sum(0) - v) / 3  # every vertex neighbours the other three
    np.testing.assert_allclose(got, want, atol=1e-6)


def test_laplacian_term_is_zero_at_the_target_and_grows_with_roughness():
    m = trimesh.creation.icosphere(2)
    v, f = torch.from_numpy(m.vertices).float()[None], m.faces
    lap = uniform_laplacian(len(m.vertices), f)
    cfg = TrainConfig(loss=LossConfig(dr_weight=0.0, vertex_weight=0.0, laplacian_weight=1.0, normal_weight=0.0))
    batch = {"gt_vertices": v, "dr_gt": torch.zeros(1, len(m.vertices), 9)}
    shifted = {"vertices": [v + 0.05], "dr": [torch.zeros(1, len(m.vertices), 9)]}  # a translation: no detail lost
    loss, parts = compute_loss(shifted, batch, cfg, "dr", lap)
    assert parts["lap_0"] == pytest.approx(0.0, abs=1e-6)
    rough = v + 0.002 * torch.randn(v.shape, generator=torch.Generator().manual_seed(0))
    _, parts = compute_loss({"vertices": [rough], "dr": shifted["dr"]}, batch, cfg, "dr", lap)
    assert parts["lap_0"] > 0.01  # cm^2
    with pytest.raises(ValueError, match="laplacian"):
        compute_loss(shifted, batch, cfg, "dr")


def test_unit_face_normals_by_hand():
    v = torch.tensor([[[0.0, 0, 0], [2, 0, 0], [0, 3, 0], [0, 0, 1]]])
    f = torch.tensor([[0, 1, 2], [0, 3, 1], [0, 1, 1]])  # +z, +y (right-handed order), degenerate
    n = unit_face_normals(v, f)[0]
    np.testing.assert_allclose(n.numpy(), [[0, 0, 1], [0, 1, 0], [0, 0, 0]], atol=1e-6)


def test_normal_term_ignores_rigid_shifts_and_penalises_roughness():
    m = trimesh.creation.icosphere(2)
    v, f = torch.from_numpy(m.vertices).float()[None], torch.from_numpy(m.faces).long()
    cfg = TrainConfig(loss=LossConfig(dr_weight=0.0, vertex_weight=0.0, normal_weight=1.0))
    batch = {"gt_vertices": v, "dr_gt": torch.zeros(1, len(m.vertices), 9)}
    dr = [torch.zeros(1, len(m.vertices), 9)]
    _, parts = compute_loss({"vertices": [v + 0.05, 1.5 * v], "dr": dr * 2}, batch, cfg, "dr", faces=f)
    assert parts["normal_0"] == pytest.approx(0.0, abs=1e-6) and parts["normal_1"] == pytest.approx(0.0, abs=1e-6)
    rough = v + 0.01 * torch.randn(v.shape, generator=torch.Generator().manual_seed(0))
    _, parts = compute_loss({"vertices": [rough], "dr": dr}, batch, cfg, "dr", faces=f)
    angle = np.degrees(np.arccos(1 - parts["normal_0"]))  # noise 1 cm on 19 cm edges: several degrees
    assert 2 < angle < 30
    turned = {"vertices": [v * torch.tensor([-1.0, -1.0, 1.0])], "dr": dr}  # 180 deg about z
    _, parts = compute_loss(turned, batch, cfg, "dr", faces=f)
    assert parts["normal_0"] == pytest.approx(4 / 3, abs=0.03)  # 1 - cos = 2 (nx^2 + ny^2), mean 2/3 on a sphere
    with pytest.raises(ValueError, match="faces"):
        compute_loss(turned, batch, cfg, "dr")
