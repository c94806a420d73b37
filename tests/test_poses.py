import dataclasses

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from mgt.body import BodyParams
from mgt.body import collision as C
from mgt.body import skeleton as S
from mgt.data import estimator as E
from mgt.data import phenotypes as PH
from mgt.data import poses as P

SAMPLES_PER_CATEGORY = 6
LEG_CHAIN = ("root", "pelvis.{s}", "upperleg01.{s}", "upperleg02.{s}")  # the knee's parents
ARM_CHAIN = ("root", "spine05", "spine04", "spine03", "spine02", "spine01", "clavicle.{s}", "shoulder01.{s}",
             "upperarm01.{s}", "upperarm02.{s}")  # fmt: skip


def _pose(body, rots, phenotype=None):
    """Vertices and joints (numpy) of local rotations (B, J, 3) with an identity global transform."""
    p = body.default_params(len(rots))
    p.bone_rotations = torch.as_tensor(np.asarray(rots), dtype=torch.float64)
    if phenotype is not None:
        p.phenotype = torch.as_tensor(np.asarray(phenotype), dtype=torch.float64)
    with torch.no_grad():
        v, j = body.pose_with_joints(p)
    return v.numpy(), j.numpy()


def _world_rotation(body, rot, chain, side):
    """Rotation of the frame a bone's own rotation is expressed in: the product of its ancestors' deltas."""
    r = Rotation.identity()
    for name in chain:
        r = r * Rotation.from_rotvec(rot[body.bone_labels.index(name.format(s=side))])
    return r


def _jidx(body, name):
    return body.bone_labels.index(name)


@pytest.fixture(scope="module")
def samples(body):
    """category -> (rotations (S, J, 3), vertices (S, n, 3), joints (S, J, 3))."""
    out = {}
    for k, cat in enumerate(P.POSE_CATEGORIES):
        rng = np.random.default_rng(100 + k)
        rots = []
        for _ in range(SAMPLES_PER_CATEGORY):
            r, got = P.sample_pose(body, rng, cat)
            assert got == cat
            rots.append(r)
        rots = np.stack(rots)
        out[cat] = (rots, *_pose(body, rots))
    return out


def test_every_category_gives_finite_poses_within_the_limits(body, samples):
    for cat, (rots, verts, _) in samples.items():
        assert rots.shape == (SAMPLES_PER_CATEGORY, len(body.bone_labels), 3) and rots.dtype == np.float64, cat
        assert np.isfinite(rots).all() and np.isfinite(verts).all(), cat
        assert S.within_limits(body, rots, tol_deg=1e-6).all(), cat
        np.testing.assert_allclose(S.clip_to_limits(body, rots), rots, atol=1e-9)
        assert np.abs(rots).max() < np.pi, cat
    # the left/right mirror keeps the limits; a rotation past a limit is detected and clipped back
    lo, hi = S.joint_limits(body)
    bad = np.zeros((len(body.bone_labels), 3))
    knee = _jidx(body, "lowerleg01.L")
    bad[knee, 0] = -0.5  # knee hyperextension: +x flexes the knee, so -0.5 rad is 20 deg past the limit
    assert not S.within_limits(body, bad)
    assert np.isclose(S.anatomical_angles(body, S.clip_to_limits(body, bad))[knee, 0], lo[knee, 0])
    np.testing.assert_array_equal(lo[knee], lo[_jidx(body, "lowerleg01.R")])


def test_random_category_and_phenotype_are_accepted(body):
    rng = np.random.default_rng(3)
    cats = set()
    for _ in range(6):
        ph = PH.sample_phenotype(rng)
        rot, cat = P.sample_pose(body, rng, phenotype=ph)
        cats.add(cat)
        assert cat in P.POSE_CATEGORIES and S.within_limits(body, rot)
    assert len(cats) >= 3


def test_knees_and_elbows_bend_only_the_anatomical_way(body, samples):
    for cat, (rots, _, joints) in samples.items():
        for rot, j in zip(rots, joints, strict=True):
            for s in "LR":
                # knee: the shin turns backward from the thigh, about the thigh's own flexion (x) axis
                thigh = j[_jidx(body, f"lowerleg01.{s}")] - j[_jidx(body, f"upperleg01.{s}")]
                shin = j[_jidx(body, f"foot.{s}")] - j[_jidx(body, f"lowerleg01.{s}")]
                frame = _world_rotation(body, rot, LEG_CHAIN, s)
                axis = frame.apply(S.JOINT_FRAMES["knee"][0])
                angle = np.degrees(np.arctan2(np.cross(thigh, shin) @ axis, thigh @ shin))
                assert -2.0 < angle < 155.0, (cat, s, angle)
                if angle > 25:  # the ankle lies behind the knee, on the back side of the thigh
                    assert (shin @ frame.apply(-S.FORWARD)) > 0, (cat, s)
                # elbow: the forearm turns forward from the upper arm, never past straight
                upper = j[_jidx(body, f"lowerarm01.{s}")] - j[_jidx(body, f"upperarm01.{s}")]
                fore = j[_jidx(body, f"wrist.{s}")] - j[_jidx(body, f"lowerarm01.{s}")]
                hinge = S.JOINT_FRAMES["elbow"][0] * (1 if s == "L" else np.array([1, -1, -1]))
                axis = _world_rotation(body, rot, ARM_CHAIN, s).apply(hinge)
                angle = np.degrees(np.arctan2(np.cross(upper, fore) @ axis, upper @ fore))
                assert -2.0 < angle < 150.0, (cat, s, angle)


def test_sitting_knee_flexion_moves_the_ankle_backward(body, samples):
    rots, _, joints = samples["sitting"]
    for rot, j in zip(rots, joints, strict=True):
        for s in "LR":
            knee, ankle = j[_jidx(body, f"lowerleg01.{s}")], j[_jidx(body, f"foot.{s}")]
            straight = rot.copy()
            straight[_jidx(body, f"lowerleg01.{s}")] = 0.0
            _, js = _pose(body, straight[None])
            # relative to the knee, flexing moves the ankle backward (+Y) from the straight-leg position
            moved = (ankle - knee) - (js[0, _jidx(body, f"foot.{s}")] - js[0, _jidx(body, f"lowerleg01.{s}")])
            assert moved[1] > 0.005, (s, moved)
            assert ankle[2] < knee[2] - 0.05, (s, ankle, knee)  # the shin points down


def test_sampling_is_deterministic_per_seed(body):
    a = [P.sample_pose(body, np.random.default_rng(7))[0] for _ in range(1)]
    b = [P.sample_pose(body, np.random.default_rng(7))[0] for _ in range(1)]
    c = P.sample_pose(body, np.random.default_rng(8))[0]
    np.testing.assert_array_equal(a[0], b[0])
    assert not np.allclose(a[0], c)
    for f in (P.sample_global, PH.sample_phenotype):
        np.testing.assert_array_equal(f(np.random.default_rng(5)), f(np.random.default_rng(5)))


def test_sitting_flexes_the_hips_and_crouching_lowers_the_pelvis(body, samples):
    def pelvis_height(verts, joints):
        return joints[:, _jidx(body, "root"), 2] - verts[:, :, 2].min(axis=1)

    for j in samples["sitting"][2]:
        for s in "LR":
            thigh = j[_jidx(body, f"lowerleg01.{s}")] - j[_jidx(body, f"upperleg01.{s}")]
            thigh /= np.linalg.norm(thigh)
            assert abs(thigh[2]) < np.sin(np.radians(30)), thigh  # roughly horizontal
            assert thigh[1] < -0.8, thigh  # and forward (the body faces -Y)
    rest_v, rest_j = _pose(body, np.zeros((1, len(body.bone_labels), 3)))
    standing = pelvis_height(*samples["standing"][1:])
    crouching = pelvis_height(*samples["crouching"][1:])
    assert standing.min() > 0.8 * pelvis_height(rest_v, rest_j)[0]
    assert crouching.max() < 0.7 * standing.min(), (crouching, standing)


def test_walking_puts_one_foot_in_front_and_running_leans_with_bent_knees(body, samples):
    j = samples["walking"][2]
    gap = np.abs(j[:, _jidx(body, "foot.L"), 1] - j[:, _jidx(body, "foot.R"), 1])
    assert gap.min() > 0.1, gap
    def knee_flexion(rots):  # absolute, degrees, (S, 2)
        knees = S.anatomical_angles(body, rots)[:, [_jidx(body, "lowerleg01.L"), _jidx(body, "lowerleg01.R")], 0]
        return np.degrees(knees) + S.REST_KNEE_FLEXION_DEG

    rots, _, j = samples["running"]
    run, walk = knee_flexion(rots).max(axis=1), knee_flexion(samples["walking"][0]).max(axis=1)
    assert run.min() > 25 and run.mean() > walk.mean() + 20, (run, walk)
    assert (j[:, _jidx(body, "head"), 1] < j[:, _jidx(body, "root"), 1] - 0.03).all()  # leaning forward (-Y)


def test_facing_direction(body):
    v, j = _pose(body, np.zeros((1, len(body.bone_labels), 3)))
    toes = j[0, _jidx(body, "toe3-1.L")] - j[0, _jidx(body, "foot.L")]
    assert toes @ S.FORWARD > 0.1 and j[0, _jidx(body, "upperarm01.L")] @ S.LEFT > 0
    face = v[0, body.regions()["head"]]
    assert face[:, 1].min() < j[0, _jidx(body, "head"), 1] - 0.08  # the nose points to -Y
    assert face[:, 1].max() < j[0, _jidx(body, "head"), 1] + 0.12


@pytest.fixture(scope="module")
def random_bodies(body):
    """100 random bodies: random phenotype, category, pose (checked with that phenotype) and global pose."""
    rng = np.random.default_rng(11)
    ph, rots, glob = [], [], []
    for _ in range(100):
        ph.append(PH.sample_phenotype(rng))
        rots.append(P.sample_pose(body, rng, phenotype=ph[-1])[0])
        glob.append(P.sample_global(rng))
    trans = np.zeros((100, 3))
    trans[:, 1] = rng.uniform(-0.5, 0.5, 100)
    return BodyParams(*(torch.as_tensor(np.array(x)) for x in (ph, rots, glob, trans)))


def test_self_intersection_proxy_holds_on_random_poses(body, random_bodies):
    rots, ph = random_bodies.bone_rotations.numpy(), random_bodies.phenotype.numpy()
    depth = np.concatenate([C.self_intersection_depth(body, rots[i : i + 25], ph[i : i + 25]) for i in (0, 25, 50, 75)])
    assert depth.shape == (100,)
    assert (depth <= C.SELF_INTERSECTION_TOLERANCE).all(), np.sort(depth)[-5:]


def test_self_intersection_proxy_flags_broken_poses(body):
    n = len(body.bone_labels)
    lo, hi = S.joint_limits(body)
    ok = np.zeros((n, 3))
    hand_in_belly = ok.copy()  # elbow flexed 90 deg with the upper arm rotated inward and hanging
    arm = P._aim(S._ARM_DOWN, P._arm_dir(15, 40), 90)
    hand_in_belly[_jidx(body, "upperarm01.L")] = arm
    hand_in_belly[_jidx(body, "lowerarm01.L")] = S.JOINT_FRAMES["elbow"][0] * np.radians(60)
    legs_through = ok.copy()  # both thighs adducted 25 deg: the legs cross through each other
    legs_through[_jidx(body, "upperleg01.L"), 1] = np.radians(25)  # +y adducts the left hip
    legs_through[_jidx(body, "upperleg01.R"), 1] = -np.radians(25)
    depth = C.self_intersection_depth(body, np.stack([ok, hand_in_belly, legs_through]))
    assert depth[0] < 0.005
    assert (depth[1:] > 2 * C.SELF_INTERSECTION_TOLERANCE).all(), depth


def test_sample_global_yaw_and_tilt():
    rng = np.random.default_rng(0)
    g = np.stack([P.sample_global(rng) for _ in range(300)])
    r = Rotation.from_rotvec(g)
    up = r.apply(S.UP)
    assert np.degrees(np.arccos(np.clip(up[:, 2], -1, 1))).max() < 12  # small tilt
    fwd = r.apply(S.FORWARD)
    yaw = np.arctan2(fwd[:, 0], -fwd[:, 1])
    assert yaw.min() < -2.8 and yaw.max() > 2.8  # full turn
    g = np.stack([P.sample_global(rng, yaw_range=(0.5, 0.6), tilt_sigma_deg=0.0) for _ in range(20)])
    np.testing.assert_allclose(g[:, :2], 0.0, atol=1e-12)
    assert (g[:, 2] >= 0.5).all() and (g[:, 2] <= 0.6).all()


def test_sample_phenotype_covers_children_to_elderly(body):
    rng = np.random.default_rng(0)
    ph = np.stack([PH.sample_phenotype(rng) for _ in range(300)])
    assert ph.shape == (300, 6) and (ph >= 0).all() and (ph <= 1).all()
    years = PH.age_years(ph[:, 1])
    assert years.min() < 5 and years.max() > 75 and ((years > 18) & (years < 64)).mean() > 0.4
    assert ph[:, 0].min() < 0.1 and ph[:, 0].max() > 0.9
    heights = []
    for i in range(0, 40, 20):
        p = body.default_params(20)
        p.phenotype = torch.as_tensor(ph[i : i + 20])
        heights.append(np.ptp(body.pose(p)[:, :, 2].numpy(), axis=1))
    heights = np.concatenate(heights)
    adult = (years[:40] > 18) & (years[:40] < 64)
    assert 0.8 < heights.min() and heights.max() < 2.05, heights
    assert 1.35 < heights[adult].min() and heights[adult].max() < 2.05, heights[adult]


def _angle_errors(a, b):
    """Angles (radians) between rotation vectors a and b, elementwise over (..., 3)."""
    ra, rb = Rotation.from_rotvec(a.reshape(-1, 3)), Rotation.from_rotvec(b.reshape(-1, 3))
    return (ra.inv() * rb).magnitude().reshape(a.shape[:-1])


def test_estimator_error_is_realistic(body, random_bodies):
    n = 50
    truth = random_bodies.index(slice(0, n))
    before = {f.name: getattr(truth, f.name).clone() for f in dataclasses.fields(truth)}
    cfg = E.EstimatorErrorConfig()
    cam = np.array([0.0, -4.0, 0.3])
    est = E.estimator_error(body, truth, np.random.default_rng(0), cfg, camera_center=cam)
    for name, value in before.items():  # the input is untouched
        assert torch.equal(getattr(truth, name), value), name
    assert est.batch_size == n and est.bone_rotations.dtype == torch.float64
    body.check_params(est)

    with torch.no_grad():
        vt, ve = body.pose(truth).numpy(), body.pose(est).numpy()
    err = np.linalg.norm((vt - truth.translation.numpy()[:, None]) - (ve - est.translation.numpy()[:, None]), axis=2)
    mean = err.mean()
    assert 0.01 < mean < 0.08, mean

    # joint angle errors follow the configured per-bone sigmas (per axis, truncated at cfg.truncate sigmas)
    sig = cfg.bone_sigmas(body.bone_labels)
    ang = _angle_errors(truth.bone_rotations.numpy(), est.bone_rotations.numpy())  # (n, J)
    assert (ang <= np.sqrt(3) * cfg.truncate * sig + 1e-9).all()
    for lo_deg in (cfg.trunk_sigma_deg, cfg.limb_sigma_deg, cfg.extremity_sigma_deg):
        group = np.isclose(sig, np.radians(lo_deg))
        rms_per_axis = np.sqrt((ang[:, group] ** 2).mean() / 3)
        assert 0.8 * np.radians(lo_deg) < rms_per_axis < 1.1 * np.radians(lo_deg), (lo_deg, np.degrees(rms_per_axis))
    assert np.allclose(ang[:, sig == 0], 0, atol=1e-9)  # root, pelvis, eyes

    g = _angle_errors(truth.global_orient.numpy(), est.global_orient.numpy())
    assert np.degrees(g).max() < cfg.truncate * (cfg.global_yaw_sigma_deg + np.sqrt(2) * cfg.global_tilt_sigma_deg)
    assert np.degrees(g).mean() > 0.5

    # depth: the translation moves along the camera ray by 5-15% of the camera distance
    centre = vt.mean(axis=1)
    shift = est.translation.numpy() - truth.translation.numpy()
    ray = centre - cam
    frac = np.einsum("ij,ij->i", shift, ray) / np.einsum("ij,ij->i", ray, ray)
    lo, hi = cfg.depth_range
    assert ((np.abs(frac) >= lo - 1e-9) & (np.abs(frac) <= hi + 1e-9)).all()
    assert (frac > 0).any() and (frac < 0).any()
    np.testing.assert_allclose(np.linalg.norm(np.cross(shift, ray), axis=1), 0, atol=1e-9)
    # ... and the height value follows the depth (a farther body is estimated taller)
    k = body.phenotype_labels.index("height")
    dh = est.phenotype[:, k].numpy() - truth.phenotype[:, k].numpy()
    assert np.corrcoef(dh, frac)[0, 1] > 0.5
    dph = np.abs(est.phenotype.numpy() - truth.phenotype.numpy())
    others = [i for i in range(6) if i != k]
    assert (dph[:, others] <= cfg.truncate * np.asarray(cfg.phenotype_sigma)[others] + 1e-9).all()


def test_estimator_error_without_camera_keeps_translation(body, random_bodies):
    truth = random_bodies.index(slice(60, 62))
    est = E.estimator_error(body, truth, np.random.default_rng(1))
    assert torch.equal(est.translation, truth.translation)
    zero = E.EstimatorErrorConfig(
        trunk_sigma_deg=0, limb_sigma_deg=0, twist_sigma_deg=0, extremity_sigma_deg=0, digit_sigma_deg=0,
        global_tilt_sigma_deg=0, global_yaw_sigma_deg=0, phenotype_sigma=(0,) * 6,
    )  # fmt: skip
    same = E.estimator_error(body, truth, np.random.default_rng(1), zero)
    np.testing.assert_allclose(same.bone_rotations.numpy(), truth.bone_rotations.numpy(), atol=1e-12)
    np.testing.assert_allclose(same.phenotype.numpy(), truth.phenotype.numpy(), atol=1e-12)


def test_bad_inputs_raise(body):
    rng = np.random.default_rng(0)
    n = len(body.bone_labels)
    with pytest.raises(ValueError, match="category"):
        P.sample_pose(body, rng, "dancing")
    with pytest.raises(ValueError, match="rng"):
        P.sample_pose(body, 42, "standing")
    with pytest.raises(ValueError, match="body"):
        P.sample_pose("anny", rng)
    with pytest.raises(ValueError, match="phenotype"):
        P.sample_pose(body, rng, "standing", phenotype=np.zeros(3))
    with pytest.raises(ValueError, match="bone_rotations"):
        S.within_limits(body, np.zeros((n, 2)))
    with pytest.raises(ValueError, match="bone_rotations"):
        C.self_intersection_depth(body, np.zeros((5, 3)))
    with pytest.raises(ValueError, match="bone_rotations"):
        S.clip_to_limits(body, np.full((n, 3), np.nan))
    with pytest.raises(ValueError, match="yaw_range"):
        P.sample_global(rng, yaw_range=(1.0, -1.0))
    with pytest.raises(ValueError, match="yaw_range"):
        P.sample_global(rng, yaw_range=0.3)
    with pytest.raises(ValueError, match="rng"):
        PH.sample_phenotype(None)

    truth = body.default_params(1)
    with pytest.raises(ValueError, match="params"):
        E.estimator_error(body, {"phenotype": 0}, rng)
    broken = body.default_params(1)
    broken.bone_rotations = torch.zeros(1, 5, 3, dtype=torch.float64)
    with pytest.raises(ValueError, match="bone_rotations"):
        E.estimator_error(body, broken, rng)
    with pytest.raises(ValueError, match="camera_center"):
        E.estimator_error(body, truth, rng, camera_center=np.zeros(2))
    with pytest.raises(ValueError, match="cfg"):
        E.estimator_error(body, truth, rng, cfg="default")
    with pytest.raises(ValueError, match="cfg.depth_range"):
        E.estimator_error(body, truth, rng, E.EstimatorErrorConfig(depth_range=(0.2, 0.1)))
    with pytest.raises(ValueError, match="cfg.phenotype_sigma"):
        E.estimator_error(body, truth, rng, E.EstimatorErrorConfig(phenotype_sigma=(0.1,)))
