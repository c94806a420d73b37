"""Benchmark of the rigged avatar (prints figures; not a test): rig quality on generated pairs, and time per image.

Usage: python scripts/bench_avatar.py [--pairs 50] [--seed 0] [--repeats 3] [--no-timing] [--clip]
       [--weights JSON] [--rig JSON]

Rig quality: each pair is one generated person (``sample_phenotype``) and outfit (``sample_outfit``, garments from
``mgt.data.clothing``) in two poses (``sample_pose``). The avatar is rigged from the ground-truth clothed mesh of
the first pose (``build_avatar`` with the body under it; this isolates the rig from the network), then posed into
the second pose's parameters and compared with the second ground-truth clothed mesh: P2S (mean distance from
10 000 points sampled on the ground-truth surface to the posed avatar, cm; ``mgt.evaluation.metrics.p2s``), the
mean vertex error (cm; same topology), the share of faces with an edge stretched more than 3x against the first
pose, and the **seam gap**: the largest distance, after posing, between vertices of a garment's left and right
halves that touch in the first
pose (a skirt's halves between the legs: how far it tears). The baseline is the body's own weights (4 largest,
renormalised) without the clothing diffusion. Caveat: the generator dresses every pose by skinning the garment
with the body's own weights, so its ground truth tears skirts exactly like the baseline; P2S against it rewards
the baseline (0 by construction) and measures how far the diffusion departs from that, not which is right.

Time: rig + texture (1024 px atlas) + files (GLB, OBJ + MTL + PNG) for one 768 x 1024 photo, best of ``--repeats``,
with the machine's load average (the avatar from the network's reconstructions: ``scripts/eval_avatar.py``).
"""

from __future__ import annotations

import argparse
import tempfile
import time

import numpy as np
import torch

from mgt.avatar.build import build_avatar, save_avatar
from mgt.avatar.rig import bone_poses, rigid_inverse
from mgt.avatar.skinning import skin, unskin
from mgt.avatar.weights import top_influences
from mgt.body import get_body_model


def _p2s(pred: np.ndarray, gt: np.ndarray, faces: np.ndarray, seed: int) -> float:
    from mgt.evaluation.metrics import p2s

    return float(p2s(pred, gt, faces, count=10_000, seed=seed))


def _stretched(v0: np.ndarray, v1: np.ndarray, faces: np.ndarray) -> float:
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    a = np.linalg.norm(v0[e[:, 0]] - v0[e[:, 1]], axis=1)
    b = np.linalg.norm(v1[e[:, 0]] - v1[e[:, 1]], axis=1)
    return float((b > 3 * np.maximum(a, 1e-6)).reshape(3, -1).any(0).mean())


def _seam(clothed: np.ndarray, naked: np.ndarray, body) -> np.ndarray:
    """(k, 2) vertex pairs of a garment's left and right halves touching (< 1.5 cm, both > 3 cm off the body)."""
    from scipy.spatial import cKDTree

    w = body.skinning_weights()
    left = w[:, [b.endswith(".L") for b in body.bone_labels]].sum(1) > 0.5
    right = w[:, [b.endswith(".R") for b in body.bone_labels]].sum(1) > 0.5
    loose = np.flatnonzero(np.linalg.norm(clothed - naked, axis=1) > 0.03)
    if len(loose) < 2:
        return np.zeros((0, 2), np.int64)
    pairs = cKDTree(clothed[loose]).query_pairs(0.015, output_type="ndarray")
    pairs = loose[pairs] if len(pairs) else np.zeros((0, 2), np.int64)
    return pairs[(left[pairs[:, 0]] & right[pairs[:, 1]]) | (right[pairs[:, 0]] & left[pairs[:, 1]])]


def _gap(v: np.ndarray, seam: np.ndarray) -> float:
    return float(np.linalg.norm(v[seam[:, 0]] - v[seam[:, 1]], axis=1).max()) if len(seam) else 0.0


def rig_quality(body, pairs: int, seed: int, weight_cfg: dict | None = None, rig_cfg: dict | None = None) -> None:
    from mgt.data.clothing import outfit_offsets, sample_outfit
    from mgt.data.phenotypes import sample_phenotype
    from mgt.data.poses import sample_pose

    rng = np.random.default_rng(seed)
    rows = []
    for k in range(pairs):
        ph = sample_phenotype(rng)
        outfit = sample_outfit(rng)
        offsets, _ = outfit_offsets(body, ph, outfit)
        poses = [sample_pose(body, rng, phenotype=ph)[0] for _ in range(2)]
        p = body.default_params()
        p.phenotype = torch.as_tensor(ph[None])
        meshes = []
        for rot in poses:
            p.bone_rotations = torch.as_tensor(rot[None])
            with torch.no_grad():
                meshes.append((body.pose(p, rest_offsets=torch.as_tensor(offsets))[0].numpy(),
                               body.pose(p)[0].numpy()))
        p.bone_rotations = torch.as_tensor(poses[0][None])
        av = build_avatar(body, p, meshes[0][0], body_vertices=meshes[0][1], weight_cfg=weight_cfg, rig_cfg=rig_cfg)
        rest, posed2 = bone_poses(body, ph, poses[1])
        s2 = posed2 @ rigid_inverse(rest)
        ours = skin(av.rest_vertices, av.joints, av.weights, s2)
        j, w = top_influences(body.skinning_weights())
        plain = skin(unskin(meshes[0][0], j, w, av.rig.skinning_transforms()), j, w, s2)
        gt = meshes[1][0]
        seam = _seam(meshes[0][0], meshes[0][1], body)
        garments = "+".join(outfit["garments"])
        rows.append((_p2s(ours, gt, body.faces, seed + k), _p2s(plain, gt, body.faces, seed + k),
                     np.linalg.norm(ours - gt, axis=1).mean(), np.linalg.norm(plain - gt, axis=1).mean(),
                     _stretched(meshes[0][0], ours, body.faces), _stretched(meshes[0][0], plain, body.faces),
                     _gap(ours, seam), _gap(plain, seam), "skirt" in garments or "dress" in garments))
        print(f"pair {k:3d} {garments:40s} P2S {100 * rows[-1][0]:.2f} cm (body weights {100 * rows[-1][1]:.2f}), "
              f"stretched faces {100 * rows[-1][4]:.2f} % ({100 * rows[-1][5]:.2f} %), seam gap "
              f"{100 * rows[-1][6]:.1f} cm ({100 * rows[-1][7]:.1f})")
    a = np.array([r[:8] for r in rows], dtype=np.float64)
    skirts = np.array([r[8] for r in rows])
    print(f"\n{pairs} pairs: P2S {100 * a[:, 0].mean():.2f} cm (body weights {100 * a[:, 1].mean():.2f}), vertex error "
          f"{100 * a[:, 2].mean():.2f} cm ({100 * a[:, 3].mean():.2f}), faces stretched > 3x "
          f"{100 * a[:, 4].mean():.3f} % ({100 * a[:, 5].mean():.3f} %), worst {100 * a[:, 4].max():.3f} %")
    if skirts.any():
        print(f"with a skirt or dress ({int(skirts.sum())}): P2S {100 * a[skirts, 0].mean():.2f} cm (body weights "
              f"{100 * a[skirts, 1].mean():.2f}), stretched {100 * a[skirts, 4].mean():.3f} % "
              f"({100 * a[skirts, 5].mean():.3f} %), seam gap between the legs {100 * a[skirts, 6].mean():.1f} cm "
              f"({100 * a[skirts, 7].mean():.1f} cm)")


def timing(body, repeats: int, rig_cfg: dict | None = None) -> None:
    from mgt.render.camera import Camera

    p = body.default_params()
    with torch.no_grad():
        v = body.pose(p)[0].numpy()
    cam = Camera.look_at(eye=[0.0, -3.0, 0.0], target=[0.0, 0.0, 0.0], fov_deg=40, width=768, height=1024)
    img = np.random.default_rng(0).integers(0, 255, (1024, 768, 3), dtype=np.uint8)
    build_avatar(body, p, v, camera=cam, image=img, rig_cfg=rig_cfg)  # first call: the UV layout and caches
    best = None
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(repeats):
            t0 = time.perf_counter()
            av = build_avatar(body, p, v, camera=cam, image=img, rig_cfg=rig_cfg)
            t1 = time.perf_counter()
            save_avatar(av, tmp)
            t2 = time.perf_counter()
            if best is None or t2 - t0 < best[0]:
                best = (t2 - t0, av.report["rig_s"], av.report["texture"]["seconds"], t2 - t1)
    import os

    print(f"rig + texture + files: {best[0]:.2f} s (rig {best[1]:.2f} s, texture {best[2]:.2f} s, files "
          f"{best[3]:.2f} s) per image, best of {repeats}; load average "
          f"{' '.join(f'{x:.2f}' for x in os.getloadavg())} on {os.cpu_count()} cores")


def clip_timing(body, n_frames: int = 48) -> None:
    """One texture for a clip (``mgt.avatar.clip_texture.write_clip_sequence``): a body turning a full circle in
    ``n_frames`` 480 x 640 frames (an MJPEG file), 8 frames chosen and baked into the 1024 px atlas, the textured
    sequence GLB written."""
    import os

    import cv2

    from mgt.avatar.clip_texture import write_clip_sequence
    from mgt.render.camera import Camera
    from mgt.render.raycast import render

    p = body.default_params()
    p.translation[0] = torch.tensor([0.0, 0.0, 0.9])
    cam = Camera.look_at(eye=[0.0, -3.0, 0.9], target=[0.0, 0.0, 0.9], fov_deg=40, width=480, height=640)
    tv = body.template_vertices
    albedo = np.stack([0.5 + 0.4 * np.sin(tv[:, 2] * 12), 0.5 + 0.4 * np.sin(tv[:, 0] * 9 + 1),
                       0.5 + 0.4 * np.cos(tv[:, 1] * 11)], axis=1)
    frames = []
    with tempfile.TemporaryDirectory() as tmp:
        video = os.path.join(tmp, "clip.avi")
        writer = cv2.VideoWriter(video, cv2.VideoWriter_fourcc(*"MJPG"), 24, (cam.width, cam.height))
        for k in range(n_frames):
            p.global_orient[0] = torch.tensor([0.0, 0.0, 2 * np.pi * k / n_frames])
            with torch.no_grad():
                v = body.pose(p)[0].numpy()
            frames.append(v)
            shot = render(v, body.faces, cam, vertex_colors=albedo, supersample=1)
            writer.write(cv2.cvtColor(shot.rgb, cv2.COLOR_RGB2BGR))
        writer.release()
        seq = np.stack(frames).astype(np.float32)
        write_clip_sequence(os.path.join(tmp, "warm.glb"), video, seq[:2], body.faces, [cam] * 2, fps=24, body=body,
                            count=1, size=256)  # the UV layout and caches
        t0 = time.perf_counter()
        out, rep = write_clip_sequence(os.path.join(tmp, "seq.glb"), video, seq, body.faces, [cam] * n_frames,
                                       fps=24, body=body)
        total = time.perf_counter() - t0
        size_mb = os.path.getsize(out) / 1e6
    print(f"clip texture: {n_frames} frames of 480 x 640, {len(rep['frame_indices'])} baked ({rep['frame_indices']}), "
          f"1024 px: bake {rep['seconds']:.2f} s, with the GLB {total:.2f} s ({size_mb:.1f} MB); texels seen "
          f"{100 * rep['seen']:.1f} %, mirrored {100 * rep['mirrored']:.1f} %, diffused {100 * rep['diffused']:.1f} %; "
          f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())} on {os.cpu_count()} cores")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=50)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--weights", default=None, help='clothing_weights settings as JSON, e.g. \'{"radius_m": 0.05}\'')
    ap.add_argument("--rig", default=None, help='build_avatar rig_cfg as JSON (over mgt.avatar.build.RIG_CFG), e.g. '
                    '\'{"merge": false, "seam_floor": 0}\' for session 20\'s weights')
    ap.add_argument("--no-timing", action="store_true")
    ap.add_argument("--clip", action="store_true", help="also time one texture for a clip (mgt.avatar.clip_texture)")
    args = ap.parse_args()
    import json

    body = get_body_model("anny")
    rig_cfg = json.loads(args.rig) if args.rig else None
    if not args.no_timing:
        timing(body, args.repeats, rig_cfg)
    if args.clip:
        clip_timing(body)
    if args.pairs > 0:
        rig_quality(body, args.pairs, args.seed, json.loads(args.weights) if args.weights else None, rig_cfg)


if __name__ == "__main__":
    main()
