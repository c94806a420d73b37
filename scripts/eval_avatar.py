"""Acceptance figures of the avatar from the network's reconstructions (prints figures; not a test).

Usage: python scripts/eval_avatar.py [--pairs 50] [--samples 20] [--start 0] [--seed 0] [--no-rig] [--no-texture]
       [--shading MODE[:ORDER[:LO:HI]] ...] [--front-back] [--fill-facing C ...] [--rig JSON]

Rig accuracy (``--pairs``): pair ``k`` is sample ``k`` of the generator's split ``avatar_pairs``
(``mgt.data.generate.synthesize``, default settings: a person, outfit, pose, camera, body estimate and render) and
the same person and outfit (the same garment offsets, albedo and lighting) in a second pose, global orientation,
camera, body estimate and background drawn from the stream ``SeedSequence([seed, split_id("avatar_pairs_2"), k])``.
The network (``Reconstructor.from_pretrained()``, ``reconstruct(image, est_body_vertices, camera, mask,
fit=False)``: the network reads the person mask, here the render's own as in ``mgt evaluate``; no fit to it)
reconstructs both images; the avatar is built from the first (``build_avatar`` with the first body estimate's
parameters, its vertices, camera, image and mask) and posed by its own skinning (rest vertices, joints, weights;
its skeleton's phenotype) into

* ``gt pose``: the second pose's ground-truth bone rotations, global orientation and translation (the issue's figure);
* ``GT rotations + estimated placement``: the second pose's ground-truth bone rotations with the global
  orientation and translation of the second image's body estimate (the network's output on the second image is
  placed by that estimate too: this isolates the articulation from where the estimator put the body);
* ``est pose``: the second image's body *estimate* (rotations, orientation, translation): what the avatar gets
  when driven by the same input as the network on the second image.

P2S (mean distance of 10 000 points of the second ground-truth clothed surface to the prediction, cm;
``mgt.evaluation.metrics.surface_distances``, first direction) of each against the network's own P2S on the
second image, and their ratio (of the means; the median of the per-pair ratios beside it).

Texture (``--samples``): test samples ``0 .. N-1`` of the project's test split (``synthesize(seed, "test", i)``,
the same as ``data/synth/test``); the albedo and lighting of the ground truth are replayed from the sample's
stream. The avatar built from the network's reconstruction (as above, one image) is rendered textured
(ray-cast face and barycentrics per pixel, UVs interpolated, the atlas sampled bilinearly; no lighting: the
texture holds the photo's shaded colours):

* front: from the input camera, PSNR inside the input mask (pixels both masks cover) against the photo;
* back: the camera turned 180 degrees about the vertical axis through the ground-truth mesh's centre; the
  ground-truth back render is the generator's own render (``mgt.render.raycast.render``: the clothed mesh, its
  albedo, the sample's SH lighting, 2 x 2 supersampling) from there. Error inside the ground-truth back
  silhouette where the avatar covers it too: mean absolute RGB error (0-255) and PSNR, beside the flat baseline
  (the same mesh in one colour: the mean of the texels seen from the front, ``report["texture"]["seen_mean_rgb"]``).

  Geometries rendered from behind: the network's output where it is (``fit=False``) and centred (its vertex
  centroid on the GT's); **the product's output** (``mgt reconstruct --avatar`` and the app): the network's output
  fitted to the person mask (``Reconstructor.fit``, here the render's own mask and no keypoints), the avatar built
  with the fit's translation when the fit was accepted (as ``mgt.cli.avatar.reconstruction_avatar``), where it is
  and centred; and the GT mesh with the same photo baked onto it. ``--shading`` adds textures baked with
  ``bake_texture(shading=...)`` (de-lighting) beside the default; ``--start`` picks the first test sample (tune on
  100.., report on 0..).

Time: ``rig + texture + files`` (``build_avatar`` with the photo + ``save_avatar`` with the rest pose) per
reconstruction, the median over the samples, with the machine's load average.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time

import numpy as np
import torch

from mgt.avatar.build import build_avatar, save_avatar
from mgt.avatar.rig import bone_poses, global_transform, rigid_inverse
from mgt.avatar.skinning import skin
from mgt.avatar.texture import sample_texture
from mgt.body import BodyParams, get_body_model
from mgt.data.generate import GenerateConfig, _ground_truth, sample_rng, synthesize
from mgt.evaluation.metrics import surface_distances
from mgt.render.camera import Camera


def _load() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def _params(arrays: dict, prefix: str) -> BodyParams:
    return BodyParams(**{k: torch.as_tensor(np.asarray(arrays[prefix + k], dtype=np.float64))[None]
                         for k in ("phenotype", "bone_rotations", "global_orient", "translation")})


def _camera(arrays: dict) -> Camera:
    h, w = arrays["image"].shape[:2]
    return Camera(K=arrays["K"], R=arrays["R"], t=arrays["t"], width=w, height=h)


def _replay(body, cfg: GenerateConfig, seed: int, split: str, index: int, arrays: dict) -> dict:
    """The albedo and SH lighting of sample ``index`` (default condition), replayed from its stream and checked."""
    from mgt.data.estimator import estimator_error
    from mgt.render.camera import sample_camera
    from mgt.render.lighting import random_sh
    from mgt.render.materials import surface_albedo

    rng = sample_rng(seed, split, index)
    person = _ground_truth(body, cfg, rng)
    camera = sample_camera(rng, person["clothed"], cfg.width, cfg.height)
    est = estimator_error(body, person["params"], rng, cfg.estimator, camera_center=camera.center)
    albedo = surface_albedo(body.template_vertices + person["offsets"], person["labels"], rng, faces=body.faces)
    sh = random_sh(rng)
    if not np.allclose(camera.R, arrays["R"]) or not np.allclose(est.translation[0].numpy(),
                                                                 arrays["est_translation"]):
        raise RuntimeError(f"sample {index}: the replayed stream differs from synthesize's")
    return {"person": person, "albedo": albedo, "sh": sh}


def _second_shot(body, cfg: GenerateConfig, seed: int, index: int, first: dict) -> dict:
    """The same person and outfit (offsets, albedo, lighting) in a second pose, shot and estimated anew."""
    from mgt.data.estimator import estimator_error
    from mgt.data.poses import sample_global, sample_pose
    from mgt.render.camera import sample_camera
    from mgt.render.materials import random_background
    from mgt.render.raycast import render

    rng = sample_rng(seed, "avatar_pairs_2", index)
    p1 = first["person"]["params"]
    rot, _ = sample_pose(body, rng, phenotype=p1.phenotype[0].numpy())
    gt = BodyParams(phenotype=p1.phenotype.clone(), bone_rotations=torch.as_tensor(rot, dtype=torch.float64)[None],
                    global_orient=torch.as_tensor(sample_global(rng), dtype=torch.float64)[None],
                    translation=torch.zeros(1, 3, dtype=torch.float64))
    with torch.no_grad():
        clothed = body.pose(gt, rest_offsets=torch.as_tensor(first["person"]["offsets"]))[0].numpy()
    camera = sample_camera(rng, clothed, cfg.width, cfg.height)
    est = estimator_error(body, gt, rng, cfg.estimator, camera_center=camera.center)
    with torch.no_grad():
        est_body = body.pose(est)[0].numpy()
    background = random_background(rng, cfg.height, cfg.width)
    shot = render(clothed, body.faces, camera, vertex_colors=first["albedo"], sh=first["sh"], background=background,
                  supersample=cfg.supersample)
    return {"gt": gt, "clothed": clothed, "camera": camera, "est": est, "est_body": est_body, "image": shot.rgb,
            "mask": shot.mask}


def _pose_avatar(body, av, params: BodyParams) -> np.ndarray:
    """The avatar's rest vertices skinned into ``params``' rotations / orientation / translation (its own phenotype)."""
    ph = np.asarray(av.params["phenotype"], dtype=np.float64)
    _, posed = bone_poses(body, ph, params.bone_rotations[0].numpy())
    g = global_transform(params.global_orient[0].numpy(), params.translation[0].numpy())
    return skin(av.rest_vertices, av.joints, av.weights, (g @ posed) @ rigid_inverse(av.rig.rest))


def _p2s(pred: np.ndarray, gt: np.ndarray, faces: np.ndarray, seed: int) -> float:
    return surface_distances(pred, gt, faces, count=10_000, seed=seed)[0]


def rig_accuracy(body, rec, cfg: GenerateConfig, pairs: int, seed: int, rig_cfg: dict | None = None) -> None:
    rows, centred = [], []
    t_start = time.perf_counter()
    for k in range(pairs):
        arrays, meta = synthesize(body, cfg, seed, "avatar_pairs", k)
        first = _replay(body, cfg, seed, "avatar_pairs", k, arrays)
        second = _second_shot(body, cfg, seed, k, first)
        cam1 = _camera(arrays)
        out1 = rec.reconstruct(arrays["image"], arrays["est_body_vertices"].astype(np.float64), camera=cam1,
                               mask=arrays["mask"].astype(bool), fit=False)
        out2 = rec.reconstruct(second["image"], second["est_body"], camera=second["camera"], mask=second["mask"],
                               fit=False)
        av = build_avatar(body, _params(arrays, "est_"), out1.vertices,
                          body_vertices=arrays["est_body_vertices"].astype(np.float64), camera=cam1,
                          image=arrays["image"], mask=arrays["mask"].astype(bool), rig_cfg=rig_cfg)
        gt2 = second["clothed"]
        net = _p2s(out2.vertices, gt2, body.faces, seed + k)
        a_gt = _p2s(_pose_avatar(body, av, second["gt"]), gt2, body.faces, seed + k)
        v_est = _pose_avatar(body, av, second["est"])
        a_est = _p2s(v_est, gt2, body.faces, seed + k)
        mixed = BodyParams(phenotype=second["gt"].phenotype, bone_rotations=second["gt"].bone_rotations,
                           global_orient=second["est"].global_orient, translation=second["est"].translation)
        a_mix = _p2s(_pose_avatar(body, av, mixed), gt2, body.faces, seed + k)
        # the same, each prediction moved so that its vertex centroid is the GT's (the estimator's placement error
        # out; same topology)
        net_c = _p2s(out2.vertices - out2.vertices.mean(0) + gt2.mean(0), gt2, body.faces, seed + k)
        est_c = _p2s(v_est - v_est.mean(0) + gt2.mean(0), gt2, body.faces, seed + k)
        centred.append((net_c, est_c))
        first_net = _p2s(out1.vertices, arrays["gt_vertices"].astype(np.float64), body.faces, seed + k)
        garments = "+".join(meta["outfit"]["garments"])
        rows.append((net, a_gt, a_est, first_net, a_mix, "skirt" in garments or "dress" in garments))
        print(f"pair {k:3d} {garments:36s} network on image 2 {100 * net:.2f} cm | avatar from image 1 posed: GT pose "
              f"{100 * a_gt:.2f} cm ({a_gt / net:.2f}x), GT rotations + estimated placement {100 * a_mix:.2f} cm "
              f"({a_mix / net:.2f}x), image 2's estimate {100 * a_est:.2f} cm ({a_est / net:.2f}x) "
              f"| network on image 1 {100 * first_net:.2f} cm | centred: network {100 * net_c:.2f}, avatar (estimate) "
              f"{100 * est_c:.2f} cm", flush=True)
    a = np.array([r[:5] for r in rows])
    sk = np.array([r[5] for r in rows])
    print(f"\nrig accuracy over {pairs} pairs ({time.perf_counter() - t_start:.0f} s, load {_load()}):")
    print(f"  network P2S on image 2: {100 * a[:, 0].mean():.2f} cm (on image 1: {100 * a[:, 3].mean():.2f} cm)")
    for j, name in ((1, "GT pose of image 2"), (4, "GT bone rotations of image 2, placed by its estimate"),
                    (2, "image 2's body estimate")):
        print(f"  avatar from image 1 posed into the {name}: P2S {100 * a[:, j].mean():.2f} cm, ratio of means "
              f"{a[:, j].mean() / a[:, 0].mean():.3f} (median per-pair ratio {np.median(a[:, j] / a[:, 0]):.3f}, "
              f"worst {np.max(a[:, j] / a[:, 0]):.2f}; pairs within 1.3x: {int((a[:, j] <= 1.3 * a[:, 0]).sum())}"
              f"/{pairs})")
    c = np.array(centred)
    print(f"  centred (each prediction's vertex centroid moved onto the GT's): network {100 * c[:, 0].mean():.2f} cm, "
          f"avatar posed into image 2's estimate {100 * c[:, 1].mean():.2f} cm, ratio "
          f"{c[:, 1].mean() / c[:, 0].mean():.3f}"
          f" (median per-pair {np.median(c[:, 1] / c[:, 0]):.3f}; within 1.3x: {int((c[:, 1] <= 1.3 * c[:, 0]).sum())}"
          f"/{pairs})")
    if sk.any():
        print(f"  skirts and dresses ({int(sk.sum())}): network {100 * a[sk, 0].mean():.2f} cm, avatar GT pose "
              f"{100 * a[sk, 1].mean():.2f} cm (ratio {a[sk, 1].mean() / a[sk, 0].mean():.3f}), estimate "
              f"{100 * a[sk, 2].mean():.2f} cm (ratio {a[sk, 2].mean() / a[sk, 0].mean():.3f})")


def turned_camera(cam: Camera, centre: np.ndarray, degrees: float, axis=(0.0, 0.0, 1.0)) -> Camera:
    """``cam`` turned by ``degrees`` about the line through ``centre`` along ``axis`` (default the world's vertical
    Z); the intrinsics and the image size are kept."""
    from scipy.spatial.transform import Rotation

    a = np.asarray(axis, dtype=np.float64)
    q = Rotation.from_rotvec(np.deg2rad(degrees) * a / np.linalg.norm(a)).as_matrix()
    c = np.asarray(centre, dtype=np.float64)
    r = cam.R @ q.T
    return Camera(K=cam.K, R=r, t=cam.R @ c - r @ c + cam.t, width=cam.width, height=cam.height)


def _back_camera(cam: Camera, centre: np.ndarray) -> Camera:
    """``cam`` turned 180 degrees about the vertical (world Z) axis through ``centre``."""
    return turned_camera(cam, centre, 180.0)


def textured_render(vertices: np.ndarray, av, cam: Camera, texture: np.ndarray | None = None) -> tuple[np.ndarray,
                                                                                                       np.ndarray]:
    """(H, W, 3) float [0, 1] unlit render of the avatar's faces at ``vertices`` with its UVs and ``texture``
    (default its own) from ``cam``, and its (H, W) mask."""
    from mgt.render.raycast import render

    shot = render(vertices, av.faces, cam, supersample=1)
    out = np.zeros((cam.height, cam.width, 3))
    m = shot.mask
    uv = np.einsum("kc,kcd->kd", shot.bary[m].astype(np.float64), av.corner_uv[shot.face_id[m]])
    out[m] = sample_texture(av.texture if texture is None else texture, uv)
    return out, m


def _errors(got: np.ndarray, want: np.ndarray) -> tuple[float, float]:
    """(mean absolute error 0-255, PSNR dB) of (k, 3) colours in [0, 1]."""
    d = got - want
    return float(np.abs(d).mean() * 255), float(10 * np.log10(1.0 / max(np.mean(d ** 2), 1e-12)))


def _gain(got: np.ndarray, want: np.ndarray) -> np.ndarray:
    """``got`` times the per-channel gain that fits ``want`` best (least squares): a diagnostic that discounts the
    back's different lighting (the texture holds the photo's shaded front), fitted with the ground truth."""
    g = (got * want).sum(0) / np.maximum((got * got).sum(0), 1e-12)
    return np.clip(got * g, 0.0, 1.0)


GEOMETRIES = ("network", "network, centred", "network + fit", "network + fit, centred", "GT mesh")


def _back_errors(vertices, av, back_cam: Camera, gt_back, textures: dict) -> dict:
    """{name: (MAE, PSNR)} of the avatar's faces at ``vertices`` with each texture (and the flat baseline) from
    behind, inside the GT back silhouette where the avatar covers it; "cover": that share of the silhouette."""
    out = {}
    sel = None
    for name, tex in textures.items():
        img, m = textured_render(vertices, av, back_cam, tex)
        sel = gt_back.mask & m
        out[name] = _errors(img[sel], gt_back.rgb[sel] / 255.0)
        out[name + " gain"] = _errors(_gain(img[sel], gt_back.rgb[sel] / 255.0), gt_back.rgb[sel] / 255.0)
    want = gt_back.rgb[sel] / 255.0
    flat = np.broadcast_to(np.asarray(av.report["texture"]["seen_mean_rgb"]), want.shape)
    out["flat"] = _errors(flat, want)
    out["flat gain"] = _errors(_gain(flat, want), want)
    out["cover"] = float(sel.sum() / max(gt_back.mask.sum(), 1))
    return out


def body_front_back(body) -> np.ndarray:
    """``front_back_map`` of the template with the body's regions as groups (left and right apart; the head,
    hands and feet not mapped)."""
    from mgt.avatar.texture import front_back_map

    regions = body.regions()
    groups = np.full(body.n_vertices, -1, np.int64)
    label = 0
    for key, sel in regions.items():
        if "." in key or key in ("head", "hand", "foot"):
            continue
        sel = np.asarray(sel, bool).copy()
        for side in (".L", ".R"):
            if key + side in regions:
                groups[np.asarray(regions[key + side], bool)] = label
                sel &= ~np.asarray(regions[key + side], bool)
                label += 1
        groups[sel] = label
        label += 1
    return front_back_map(body.template_vertices, body.faces, groups)


def texture_quality(body, rec, cfg: GenerateConfig, samples: int, seed: int, variants: dict | None = None,
                    start: int = 0) -> None:
    """Front and back texture figures (module docstring). ``variants``: {name: bake_texture keyword arguments},
    extra textures baked on the same meshes and compared beside the default."""
    from mgt.avatar.texture import bake_texture
    from mgt.render.raycast import render

    variants = variants or {}
    rows, times, split, fits = [], [], [], []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(start, start + samples):
            arrays, _ = synthesize(body, cfg, seed, "test", i)
            gtm = _replay(body, cfg, seed, "test", i, arrays)
            cam = _camera(arrays)
            mask = arrays["mask"].astype(bool)
            est_body = arrays["est_body_vertices"].astype(np.float64)
            gt_v = arrays["gt_vertices"].astype(np.float64)
            out = rec.reconstruct(arrays["image"], est_body, camera=cam, mask=mask, fit=False)
            # the product's path (mgt reconstruct --avatar, the app): the network's output fitted to the mask, the
            # fit's translation added to the skeleton when the fit was accepted
            out_fit = rec.fit(out, mask)
            info = out_fit.fit_info or {}
            shift = None
            if info.get("accepted") and info.get("translation_m") is not None:
                shift = np.asarray(info["translation_m"], dtype=np.float64)
            fits.append((bool(info.get("accepted")), float(np.abs(out_fit.vertices - out.vertices).max())))
            t0 = time.perf_counter()
            av = build_avatar(body, _params(arrays, "est_"), out.vertices, body_vertices=est_body, camera=cam,
                              image=arrays["image"], mask=mask)
            save_avatar(av, tmp, rest_pose=True)
            times.append(time.perf_counter() - t0)
            split.append((av.report["rig_s"], av.report["texture"]["seconds"]))
            # the same photo baked onto the ground-truth mesh: the texture's fill alone, without geometry errors
            av_gt = build_avatar(body, _params(arrays, "gt_"), gt_v,
                                 body_vertices=arrays["gt_body_vertices"].astype(np.float64), camera=cam,
                                 image=arrays["image"], mask=mask)
            av_fit = build_avatar(body, _params(arrays, "est_"), out_fit.vertices,
                                  body_vertices=est_body + (0.0 if shift is None else shift), extra_translation=shift,
                                  camera=cam, image=arrays["image"], mask=mask)
            mirror = body._mgt_mirror_map
            texs = {"ours": None}
            texs_fit = {"ours": None}
            texs_gt = {"ours": None}
            for name, kw in variants.items():
                for verts, into in ((av.vertices, texs), (av_fit.vertices, texs_fit), (gt_v, texs_gt)):
                    into[name] = bake_texture(verts, av.faces, av.corner_uv, cam, arrays["image"], mask,
                                              mirror=mirror, **kw)[0]
            # front: the input camera against the photo
            front, fm = textured_render(av.vertices, av, cam)
            sel = mask & fm
            f_mae, f_psnr = _errors(front[sel], arrays["image"][sel] / 255.0)
            # back: the ground truth's own render from behind
            back_cam = _back_camera(cam, 0.5 * (gt_v.min(0) + gt_v.max(0)))
            gt_back = render(gt_v, body.faces, back_cam, vertex_colors=gtm["albedo"], sh=gtm["sh"],
                             supersample=cfg.supersample)
            centred = av.vertices + (gt_v.mean(0) - av.vertices.mean(0))
            res = {"network": _back_errors(av.vertices, av, back_cam, gt_back, texs),
                   "network, centred": _back_errors(centred, av, back_cam, gt_back, texs),
                   "network + fit": _back_errors(av_fit.vertices, av_fit, back_cam, gt_back, texs_fit),
                   "network + fit, centred": _back_errors(av_fit.vertices + (gt_v.mean(0) - av_fit.vertices.mean(0)),
                                                          av_fit, back_cam, gt_back, texs_fit),
                   "GT mesh": _back_errors(gt_v, av_gt, back_cam, gt_back, texs_gt)}
            rows.append({"front": (f_mae, f_psnr), **res})
            t = av.report["texture"]
            line = " | ".join(f"{g}: back MAE {r['ours'][0]:.1f} (flat {r['flat'][0]:.1f}"
                              + "".join(f", {n} {r[n][0]:.1f}" for n in variants)
                              + f") cover {100 * r['cover']:.0f} %" for g, r in res.items())
            print(f"sample {i:3d}: front PSNR {f_psnr:.1f} dB | {line} | texels seen {100 * t['seen']:.0f} % "
                  f"mirrored {100 * t['mirrored']:.0f} % diffused {100 * t['diffused']:.0f} % | rig + texture + files "
                  f"{times[-1]:.2f} s", flush=True)
    n = len(rows)
    fa = np.array(fits)
    print(f"\nfit to the mask (the product's path): accepted on {int(fa[:, 0].sum())}/{n} samples, largest vertex "
          f"move median {100 * np.median(fa[:, 1]):.1f} cm")
    fr = np.array([r["front"] for r in rows])
    print(f"texture over {n} test samples {start}..{start + n - 1} (load {_load()}):")
    print(f"  front re-render from the input camera, inside the mask: PSNR {fr[:, 1].mean():.2f} dB (min "
          f"{fr[:, 1].min():.2f}, samples >= 25 dB: {int((fr[:, 1] >= 25).sum())}/{n}; MAE {fr[:, 0].mean():.2f})")
    for g in GEOMETRIES:
        flat = np.array([r[g]["flat"] for r in rows])
        cover = np.mean([r[g]["cover"] for r in rows])
        print(f"  back view, {g} ({100 * cover:.0f} % of the GT back silhouette covered): flat mean colour MAE "
              f"{flat[:, 0].mean():.2f}, PSNR {flat[:, 1].mean():.2f} dB")
        flat_g = np.array([r[g]["flat gain"] for r in rows])
        for name in ["ours", *variants]:
            e = np.array([r[g][name] for r in rows])
            eg = np.array([r[g][name + " gain"] for r in rows])
            gain = 100 * (1 - e[:, 0].mean() / flat[:, 0].mean())
            gain_g = 100 * (1 - eg[:, 0].mean() / flat_g[:, 0].mean())
            print(f"    {name:12s} MAE {e[:, 0].mean():.2f} ({gain:+.1f} % vs flat; better on "
                  f"{int((e[:, 0] < flat[:, 0]).sum())}/{n}), PSNR {e[:, 1].mean():.2f} dB | with a fitted "
                  f"per-channel gain (diagnostic): MAE {eg[:, 0].mean():.2f} vs flat {flat_g[:, 0].mean():.2f} "
                  f"({gain_g:+.1f} %), PSNR {eg[:, 1].mean():.2f} vs {flat_g[:, 1].mean():.2f} dB")
    sp = np.array(split)
    print(f"rig + texture (1024 px) + files (GLB, rest GLB, OBJ + MTL + PNG) per {cfg.width} x {cfg.height} image: "
          f"median {np.median(times):.2f} s (min {min(times):.2f}, max {max(times):.2f}; rig median "
          f"{np.median(sp[:, 0]):.2f} s, texture {np.median(sp[:, 1]):.2f} s) over {n}, load average {_load()} on "
          f"{os.cpu_count()} cores")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=50)
    ap.add_argument("--samples", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-rig", action="store_true")
    ap.add_argument("--fill-facing", type=float, nargs="*", default=[],
                    help="also bake with bake_texture(fill_min_facing=C) for each C and compare")
    ap.add_argument("--front-back", action="store_true",
                    help="also bake with the front/back copy (bake_texture(front_back=...)) and compare")
    ap.add_argument("--shading", nargs="*", default=[],
                    help="also bake with bake_texture(shading=MODE, shading_order=K, shading_clamp=(LO, HI)) for "
                    "each MODE[:K[:LO:HI]] (MODE delight or relight) and compare")
    ap.add_argument("--start", type=int, default=0, help="first test sample of the texture figures")
    ap.add_argument("--no-texture", action="store_true")
    ap.add_argument("--rig", default=None, help="the rig figures with build_avatar(rig_cfg=JSON), e.g. "
                    "'{\"merge\": false, \"seam_floor\": 0}' for session 20's weights")
    args = ap.parse_args()
    from mgt.inference.api import Reconstructor

    body = get_body_model("anny")
    rec = Reconstructor.from_pretrained()
    cfg = GenerateConfig()
    print(f"load average at start {_load()} on {os.cpu_count()} cores", flush=True)
    if not args.no_texture and args.samples > 0:
        variants = {}
        if args.front_back:
            variants["front-back"] = {"front_back": body_front_back(body)}
        for c in args.fill_facing:
            variants[f"seeds>={c:g}"] = {"fill_min_facing": c}
        for spec in args.shading:
            mode, *rest = spec.split(":")
            kw = {"shading": mode}
            if rest:
                kw["shading_order"] = int(rest[0])
            if len(rest) >= 3:
                kw["shading_clamp"] = (float(rest[1]), float(rest[2]))
            variants[spec] = kw
        texture_quality(body, rec, cfg, args.samples, args.seed, variants, args.start)
    if not args.no_rig and args.pairs > 0:
        import json

        rig_accuracy(body, rec, cfg, args.pairs, args.seed, json.loads(args.rig) if args.rig else None)


if __name__ == "__main__":
    main()
