import json

import numpy as np
import pytest
import torch
from scipy.spatial import cKDTree

from mesh_ops.normals import face_normals
from mesh_ops.topology import adjacency, unique_edges
from mgt.body.labels import LABEL_NAMES, SURFACE_LABELS
from mgt.data.clothing import (
    GARMENTS,
    ClothingConfig,
    default_garment_params,
    outfit_offsets,
    sample_outfit,
)

CFG = ClothingConfig()
SKIRTISH = (SURFACE_LABELS["skirt"], SURFACE_LABELS["dress"])


def _rest(body, phenotype):
    p = body.default_params(1)
    p.phenotype = torch.as_tensor(phenotype, dtype=torch.float64).reshape(1, -1)
    v, j = body.pose_with_joints(p)
    return v[0].numpy(), j[0].numpy()


def _bounds(labels):
    return np.array([CFG.bounds[LABEL_NAMES[int(k)]] for k in labels])


@pytest.fixture(scope="module")
def dressed(body):
    """20 random outfits on 5 phenotypes: (phenotype, outfit, rest vertices, offsets, labels)."""
    rng = np.random.default_rng(2024)
    out = []
    for i in range(5):
        pheno = rng.uniform(0.0, 1.0, size=len(body.phenotype_labels)) if i else np.full(6, 0.5)
        rest, _ = _rest(body, pheno)
        for _ in range(4):
            outfit = sample_outfit(rng, CFG)
            offsets, labels = outfit_offsets(body, torch.tensor(pheno), outfit, CFG)
            out.append((pheno, outfit, rest, offsets, labels))
    return out


def test_sample_outfit_is_coherent_json_and_covers_every_garment():
    rng = np.random.default_rng(0)
    seen = set()
    sleeves, lengths = set(), set()
    for _ in range(200):
        o = sample_outfit(rng, CFG)
        assert json.loads(json.dumps(o)) == o
        g = o["garments"]
        seen.update(g)
        assert set(o) == {"garments", "folds", *g}
        if "dress" in g:
            assert not {"top", "jacket", "trousers", "shorts", "skirt"} & set(g)
        else:
            assert "top" in g and sum(b in g for b in ("trousers", "shorts", "skirt")) == 1
        if "jacket" in g:
            assert "top" in g and o["jacket"]["thickness"] >= o["top"]["thickness"]
        for k in ("top", "dress"):
            if k in o:
                sleeves.add(o[k]["sleeve"])
        for k in ("trousers", "shorts", "skirt", "dress"):
            if k in o:
                lengths.add(o[k]["length"])
        assert CFG.fold_amplitude[0] <= o["folds"]["amplitude"] <= CFG.fold_amplitude[1]
    assert seen == set(GARMENTS)
    assert sleeves == {"none", "short", "elbow", "long"}
    assert lengths == {"shorts", "knee", "capri", "full", "mini", "midi", "maxi"}


def test_outfit_offsets_are_deterministic(body):
    o = sample_outfit(np.random.default_rng(5), CFG)
    pheno = torch.tensor([0.3, 0.6, 0.4, 0.7, 0.5, 0.5], dtype=torch.float64)
    a, la = outfit_offsets(body, pheno, o, CFG)
    b, lb = outfit_offsets(body, pheno.numpy(), json.loads(json.dumps(o)), CFG)
    from mgt.data.clothing import geometry

    geometry._GEOM_CACHE.clear()  # recomputed from scratch: still identical
    c, lc = outfit_offsets(body, pheno, o, CFG)
    assert a.shape == (body.n_vertices, 3) and a.dtype == np.float64
    assert la.shape == (body.n_vertices,) and la.dtype == np.int8
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(a, c)
    np.testing.assert_array_equal(la, lb)
    np.testing.assert_array_equal(la, lc)
    o2 = json.loads(json.dumps(o))
    o2["folds"]["seed"] += 1
    d, _ = outfit_offsets(body, pheno, o2, CFG)
    assert np.abs(d - a).max() > 1e-4  # the fold seed matters


def test_offsets_never_exceed_their_labels_bound(dressed):
    for _, outfit, _, offsets, labels in dressed:
        assert np.isfinite(offsets).all()
        length = np.linalg.norm(offsets, axis=1)
        excess = length - _bounds(labels)
        assert excess.max() <= 1e-12, (outfit["garments"], excess.max())
        for k in np.unique(labels):
            assert LABEL_NAMES[int(k)] == "skin" or LABEL_NAMES[int(k)] in outfit["garments"]


def test_labels_match_offsets(body, dressed):
    n = body.n_vertices
    adj = adjacency(n, unique_edges(body.faces))
    w = body.skinning_weights()
    hand_bones = [i for i, b in enumerate(body.bone_labels) if b.split(".")[0].rstrip("0123456789-")
                  in ("finger", "metacarpal", "thumb")]
    deep_hand = w[:, hand_bones].sum(1) > 0.9
    template = body.template_vertices
    head = body.regions()["head"]
    # The face (eyes, nose, mouth; Anny faces -Y): never hair, never displaced.
    face = head & (template[:, 1] < -0.06) & (np.abs(template[:, 0]) < 0.05)
    face &= (template[:, 2] > 0.59) & (template[:, 2] < 0.68)
    assert deep_hand.sum() > 1000 and face.sum() > 300
    for _, outfit, rest, offsets, labels in dressed:
        length = np.linalg.norm(offsets, axis=1)
        skin = labels == SURFACE_LABELS["skin"]
        assert (length[skin] <= CFG.bounds["skin"] + 1e-12).all()
        # Skin more than 8 cm (or 8 edges) away from every garment is not moved at all.
        dist, _ = cKDTree(rest[~skin]).query(rest[skin])
        assert (length[skin][dist > 0.08] == 0.0).all(), outfit["garments"]
        near = ~skin
        for _ in range(8):
            near = near | (adj @ near.astype(np.float64) > 0)
        assert (length[~near] == 0.0).all(), outfit["garments"]
        assert skin[deep_hand].all() and (length[deep_hand] <= CFG.bounds["skin"]).all()
        assert skin[face].all() and (length[face] == 0.0).all(), outfit["garments"]
        # Every listed garment shows up on a good number of vertices and is displaced there (a top under a jacket
        # may only show at the neckline or below short jacket sleeves).
        for g in outfit["garments"]:
            if g == "top" and "jacket" in outfit["garments"]:
                continue
            on = labels == SURFACE_LABELS[g]
            assert on.sum() > 50, (g, outfit["garments"])
            assert np.median(length[on]) > 0.003, g


def test_borders_are_smooth_outside_skirts(body, dressed):
    e = unique_edges(body.faces)
    for _, outfit, _, offsets, labels in dressed:
        length = np.linalg.norm(offsets, axis=1)
        skirtish = np.isin(labels, SKIRTISH)
        keep = ~(skirtish[e[:, 0]] | skirtish[e[:, 1]])
        step = np.abs(length[e[:, 0]] - length[e[:, 1]])[keep]
        assert step.max() < 0.01, (outfit["garments"], step.max())


def test_few_faces_flip(body, dressed):
    worst = 0.0
    for _, _outfit, rest, offsets, _ in dressed:
        n0 = face_normals(rest, body.faces)
        n1 = face_normals(rest + offsets, body.faces)
        flipped = float(((n0 * n1).sum(1) <= 0).mean())
        worst = max(worst, flipped)
    assert worst < 0.01, worst


def _coverage(vertices, faces, z, axis, n=180):
    """Share of horizontal rays at height z, shot from 1 m out toward the axis, that hit the mesh before it."""
    import trimesh
    from trimesh.ray.ray_pyembree import RayMeshIntersector

    rmi = RayMeshIntersector(trimesh.Trimesh(vertices, faces, process=False))
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    d = np.stack([np.cos(a), np.sin(a), np.zeros(n)], 1)
    origins = np.stack([axis[0] + d[:, 0], axis[1] + d[:, 1], np.full(n, z)], 1)
    loc, ray, _ = rmi.intersects_location(origins, -d, multiple_hits=False)
    hit = np.zeros(n, dtype=bool)
    hit[ray[np.linalg.norm(loc - origins[ray], axis=1) < 1.0]] = True
    return hit.mean()


@pytest.mark.parametrize("pheno", [[0.5] * 6, [0.0, 0.2, 0.9, 0.1, 0.9, 0.5], [1.0, 0.9, 0.1, 1.0, 0.1, 0.5]])
def test_skirts_close_the_gap_between_the_legs(body, pheno):
    rest, joints = _rest(body, pheno)
    bi = body.bone_labels.index
    hips = joints[[bi("upperleg01.L"), bi("upperleg01.R")]]
    knees = joints[[bi("lowerleg01.L"), bi("lowerleg01.R")]]
    axis = hips.mean(0)[:2]
    z = 0.5 * (hips[:, 2].mean() + knees[:, 2].mean())  # mid-thigh
    bare = _coverage(rest, body.faces, z, axis)
    assert bare < 0.9  # rays pass between the bare legs
    for garment, flare in (("skirt", 0.05), ("skirt", 0.45), ("dress", 0.2)):
        outfit = {"garments": ["top", garment] if garment == "skirt" else [garment],
                  garment: {"flare": flare, "hem_end": 1.0}}
        offsets, labels = outfit_offsets(body, torch.tensor(pheno), outfit, CFG)
        assert _coverage(rest + offsets, body.faces, z, axis) >= 0.99, (garment, flare)
        # The hem moves out by up to the bound, and at mid-thigh the legs are inside the skirt.
        length = np.linalg.norm(offsets, axis=1)
        assert length.max() <= CFG.bounds[garment] + 1e-12
        thigh = np.abs(rest[:, 2] - z) < 0.02
        assert (labels[thigh & (np.abs(rest[:, 0]) < 0.25)] == SURFACE_LABELS[garment]).mean() > 0.95


def test_posed_clothes_stay_within_bounds_of_the_posed_body(body, dressed):
    torch.manual_seed(0)
    for pheno, outfit, _, offsets, labels in dressed[::5]:
        p = body.default_params(3)
        p.phenotype[:] = torch.tensor(pheno)
        p.bone_rotations = 0.3 * torch.randn_like(p.bone_rotations)
        p.global_orient = 0.3 * torch.randn_like(p.global_orient)
        bare = body.pose(p)
        clothed = body.pose(p, rest_offsets=torch.from_numpy(offsets))
        dist = torch.linalg.norm(clothed - bare, dim=-1).numpy()
        assert (dist <= 1.05 * _bounds(labels)[None] + 1e-9).all(), outfit["garments"]


def test_bad_inputs_raise(body):
    ok = {"garments": ["top", "trousers"]}
    pheno = torch.full((6,), 0.5, dtype=torch.float64)
    outfit_offsets(body, pheno, ok, CFG)  # defaults fill the missing parameters
    bad_outfits = [
        {"garments": ["top", "cape"]},
        {"garments": "top"},
        {"garments": ["top", "top"]},
        {"garments": ["dress", "skirt"]},
        {"garments": ["top", "trousers", "skirt"]},
        {"garments": ["jacket", "trousers"]},
        {"garments": ["top"], "top": {"colour": "red"}},
        {"garments": ["top"], "top": {"thickness": float("nan")}},
        {"garments": ["top"], "top": {"sleeve": "cap"}},
        {"garments": ["top"], "folds": {"wavelengths": []}},
        {"garments": ["top"], "hat": {}},
        ["top"],
    ]
    for o in bad_outfits:
        with pytest.raises(ValueError):
            outfit_offsets(body, pheno, o, CFG)
    for p in (torch.full((5,), 0.5), torch.full((2, 6), 0.5), torch.tensor([0.5, 0.5, float("nan"), 0.5, 0.5, 0.5]),
              np.full(6, 1.5), "tall"):
        with pytest.raises(ValueError):
            outfit_offsets(body, p, ok, CFG)


def test_defaults_cover_every_garment():
    d = default_garment_params()
    assert set(d) == {*GARMENTS, "folds"}
    json.dumps(d)
