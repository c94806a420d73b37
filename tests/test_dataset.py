import numpy as np
import pytest
from shapes import bend, closed_tube, twist

from mesh_ops import DRDecoder, encode
from mgt.data.dataset import (
    Augment,
    GroundTruthBodyInput,
    colour_jitter,
    crop_and_scale,
    degrade,
    jitter_mask,
    to_tensors,
)


def _sample(h=64, w=80):
    u, v = np.meshgrid(np.arange(w), np.arange(h))
    image = np.stack([u * 3 % 256, v * 3 % 256, (u + v) % 256], axis=2).astype(np.uint8)
    K = np.array([[100.0, 0.0, 40.0], [0.0, 100.0, 30.0], [0.0, 0.0, 1.0]])
    mask = np.zeros((h, w), np.uint8)
    mask[20:40, 30:50] = 1
    return {"image": image, "mask": mask, "K": K}


def test_crop_and_scale_keeps_projections_exact():
    s = _sample()
    rng = np.random.default_rng(3)
    out = crop_and_scale(s, rng, crop_scale=0.5, shift=0.05)
    # a 3D point projects to pixel p with K and to p' with K'; the image content moved the same way
    points = np.array([[0.05, 0.02, 1.0], [-0.1, 0.08, 1.5], [0.0, 0.0, 2.0]])
    for x in points:
        p = s["K"] @ x
        p = p[:2] / p[2]
        q = out["K"] @ x
        q = q[:2] / q[2]
        a = out["K"] @ np.linalg.inv(s["K"])
        np.testing.assert_allclose(a[:2] @ np.array([*p, 1.0]), q, atol=1e-9)
    # content check: the red channel encodes 3u; at output pixel q it must equal 3 u(q) of the input
    a = out["K"] @ np.linalg.inv(s["K"])
    inv = np.linalg.inv(a)
    for j, i in [(10, 12), (40, 30), (60, 50)]:
        u_in = (inv @ np.array([j, i, 1.0]))[0]
        assert abs(float(out["image"][i, j, 0]) - 3 * u_in) < 2.0
    # the mask moved with the image
    assert out["mask"].sum() > s["mask"].sum()


def test_colour_jitter_changes_only_colours_and_is_seeded():
    s = _sample()
    aug = Augment(brightness=0.3, contrast=0.3, saturation=0.3, hue=0.2)
    a = colour_jitter(s, np.random.default_rng(1), aug)
    b = colour_jitter(s, np.random.default_rng(1), aug)
    np.testing.assert_array_equal(a["image"], b["image"])
    assert not np.array_equal(a["image"], s["image"])
    assert a["K"] is s["K"] and a["mask"] is s["mask"]


def test_to_tensors_layout():
    s = _sample()
    s["normal"] = np.full((64, 80, 3), 127, np.int8)
    t = to_tensors(s, index=5)
    assert t["image"].shape == (3, 64, 80) and float(t["image"].max()) <= 1.0
    assert t["mask"].shape == (1, 64, 80) and t["normal"].max() == 1.0 and int(t["index"]) == 5


def test_degrade_blur_noise_jpeg_change_only_the_image_and_are_seeded():
    s = _sample()
    a = degrade(s, np.random.default_rng(2), blur=2.0, noise=0.05, jpeg=30)
    b = degrade(s, np.random.default_rng(2), blur=2.0, noise=0.05, jpeg=30)
    np.testing.assert_array_equal(a["image"], b["image"])
    assert a["image"].dtype == np.uint8 and a["image"].shape == s["image"].shape
    assert a["mask"] is s["mask"] and a["K"] is s["K"]
    assert np.abs(a["image"].astype(int) - s["image"]).mean() > 1.0
    # all off: the image is untouched
    np.testing.assert_array_equal(degrade(s, np.random.default_rng(2), 0.0, 0.0, 0)["image"], s["image"])


def test_blur_alone_matches_a_gaussian_of_a_hand_computed_step():
    # a vertical step edge blurred with sigma s has the value 255 * Phi(x / s) across it
    from math import erf, sqrt

    img = np.zeros((40, 40, 3), np.uint8)
    img[:, 20:] = 255
    rng = np.random.default_rng(0)
    sigma = rng.uniform(0.0, 3.0)  # the draw degrade() will make first with the same seed
    out = degrade({"image": img}, np.random.default_rng(0), blur=3.0, noise=0.0, jpeg=0)["image"]
    for col in (18, 19, 20, 21):
        x = col - 19.5  # the edge lies between pixel centres 19 and 20
        assert abs(float(out[20, col, 0]) - 255 * 0.5 * (1 + erf(x / (sigma * sqrt(2))))) < 4.0


def test_mask_jitter_erodes_or_dilates_within_the_bound():
    s = _sample()
    area = int(s["mask"].sum())
    seen = set()
    for seed in range(20):
        out = jitter_mask(s, np.random.default_rng(seed), 2.0)
        m = out["mask"]
        assert m.dtype == s["mask"].dtype and set(np.unique(m)) <= {0, 1}
        # a 20 x 20 square changed by a disc of radius <= 2 stays within the 16 x 16 .. 24 x 24 squares
        assert 16 * 16 <= int(m.sum()) <= 24 * 24
        if int(m.sum()) != area:
            seen.add(np.sign(int(m.sum()) - area))
        assert out["image"] is s["image"]
    assert seen == {-1, 1}


@pytest.mark.parametrize("bad", [{"blur": -1.0}, {"noise": float("nan")}, {"jpeg": 99}, {"jpeg": 2.5},
                                 {"mask_jitter": True}])
def test_augment_refuses_bad_settings(bad):
    with pytest.raises(ValueError, match="augment"):
        Augment(**bad)


def test_ground_truth_body_input_swaps_the_input_body_only():
    ref, faces = closed_tube(rings=21, around=8)
    est = twist(ref, 0.4)
    body = bend(ref, 0.6) + np.array([0.1, -0.2, 0.3])
    sample = {"dr_est": encode(ref, faces, est).astype(np.float32), "est_body_vertices": est.astype(np.float32),
              "gt_body_vertices": body.astype(np.float32), "image": np.zeros((4, 4, 3), np.uint8)}
    out = GroundTruthBodyInput(1.0, ref, faces)(sample, np.random.default_rng(0))
    np.testing.assert_allclose(out["est_body_vertices"], body, atol=1e-6)
    # the new input DR rebuilds the GT body at its centroid, and only the two input fields changed
    rebuilt = DRDecoder(ref, faces).decode(out["dr_est"].astype(np.float64), translation=body.mean(0))
    np.testing.assert_allclose(rebuilt, body, atol=1e-4)
    assert out["image"] is sample["image"] and out["gt_body_vertices"] is sample["gt_body_vertices"]
    assert GroundTruthBodyInput(0.0, ref, faces)(sample, np.random.default_rng(0)) is sample
    swapped = [GroundTruthBodyInput(0.3, ref, faces)(sample, np.random.default_rng(k)) is not sample
               for k in range(200)]
    assert 40 <= sum(swapped) <= 80  # about 30 % of the draws
    for bad in (-0.1, 1.5, True, "0.5"):
        with pytest.raises(ValueError, match="gt_body_prob must be a number in"):
            GroundTruthBodyInput(bad, ref, faces)
