"""``mgt generate``: synthetic clothed humans in the template topology, rendered on the CPU.

Each sample: a body (phenotype, pose, yaw) -> garments as canonical-pose displacements posed by skinning
(the ground-truth clothed mesh, template faces) -> a camera -> a simulated body *estimate* (what an
HMR-style estimator would return) -> a ray-cast render (RGB, mask, normal map, depth) -> the DRs of the
estimate (network input) and of the clothed mesh (target, branch-consistent with the estimate).

Sample ``i`` of split ``s`` with seed ``k`` is drawn from ``SeedSequence([k, split_id(s), i])``: it is the
same whatever the number of workers, the shard size, or an interruption and resume.

``GenerateConfig.condition`` shoots the same people under test conditions (crops, off-centre, lenses, an occluder,
a second person, real backgrounds, hard light: ``mgt.data.conditions``); ``GenerateConfig.estimator`` takes the
named estimators of ``EstimatorErrorConfig.preset`` (``"accurate"``: a good modern HMR).
"""

from __future__ import annotations

import json
import logging
import time
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from mgt.config import to_dict
from mgt.data import conditions
from mgt.data.clothing import ClothingConfig, outfit_offsets, sample_outfit
from mgt.data.estimator import EstimatorErrorConfig, estimator_error
from mgt.data.phenotypes import sample_phenotype
from mgt.data.poses import sample_global, sample_pose
from mgt.data.shards import list_shards, remove_partial_shards, shard_name, write_shard
from mgt.io import atomic_write, require_free_space

log = logging.getLogger(__name__)

DATA_VERSION = 1


@dataclass
class GenerateConfig:
    """Settings of the synthetic data generator (defaults: the project's training set)."""

    width: int = 256  # image size in pixels (up to 512)
    height: int = 256
    supersample: int = 2  # s x s rays per pixel for the RGB image (anti-aliasing)
    shard_size: int = 32  # samples per shard folder
    body_model: str = "anny"
    category_weights: dict = field(default_factory=dict)  # pose category -> weight ({} = uniform)
    clothing: ClothingConfig = field(default_factory=ClothingConfig)
    estimator: EstimatorErrorConfig = field(default_factory=EstimatorErrorConfig)  # or EstimatorErrorConfig.preset()
    condition: str = "default"  # test condition: mgt.data.conditions (e.g. waist_up, decoy, waist_up+light)

    def __post_init__(self):
        if not (16 <= self.width <= 1024 and 16 <= self.height <= 1024):
            raise ValueError(f"width/height must be in [16, 1024], got {self.width}x{self.height}")
        if self.supersample < 1 or self.shard_size < 1:
            raise ValueError("supersample and shard_size must be >= 1")
        conditions.parse_condition(self.condition)


def split_id(split: str) -> int:
    """Stable integer of a split name (for seeding)."""
    return zlib.crc32(split.encode())


def sample_rng(seed: int, split: str, index: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([int(seed), split_id(split), int(index)]))


def _category(rng: np.random.Generator, weights: dict) -> str | None:
    if not weights:
        return None
    names = sorted(weights)
    p = np.array([float(weights[k]) for k in names])
    if (p < 0).any() or p.sum() <= 0:
        raise ValueError(f"category_weights must be non-negative with a positive sum, got {weights}")
    return names[int(rng.choice(len(names), p=p / p.sum()))]


def _ground_truth(body, cfg: GenerateConfig, rng: np.random.Generator) -> dict:
    """A person of the generator: body parameters, outfit, garment offsets and labels, the posed body and the clothed
    mesh (the first draws of a sample's stream, in this order)."""
    from mgt.body import BodyParams

    phenotype = np.asarray(sample_phenotype(rng), dtype=np.float64)
    rotations, category = sample_pose(body, rng, _category(rng, cfg.category_weights))
    gt = BodyParams(
        phenotype=torch.from_numpy(phenotype)[None],
        bone_rotations=torch.from_numpy(np.asarray(rotations, dtype=np.float64))[None],
        global_orient=torch.from_numpy(np.asarray(sample_global(rng), dtype=np.float64))[None],
        translation=torch.zeros(1, 3, dtype=torch.float64),
    )
    outfit = sample_outfit(rng, cfg.clothing)
    offsets, labels = outfit_offsets(body, phenotype, outfit, cfg.clothing)
    with torch.no_grad():
        gt_body = body.pose(gt)[0].numpy()
        clothed = body.pose(gt, rest_offsets=torch.from_numpy(offsets))[0].numpy()
    return {"params": gt, "category": category, "outfit": outfit, "offsets": offsets, "labels": labels,
            "body": gt_body, "clothed": clothed}


def _other_person(body, cfg: GenerateConfig):
    """rng -> (clothed vertices, colours, description): another person of the generator (a decoy's maker)."""
    from mgt.render.materials import surface_albedo

    def make(rng: np.random.Generator):
        p = _ground_truth(body, cfg, rng)
        albedo = surface_albedo(body.template_vertices + p["offsets"], p["labels"], rng, faces=body.faces)
        return p["clothed"], albedo, {"category": p["category"], "garments": list(p["outfit"]["garments"])}

    return make


def synthesize(body, cfg: GenerateConfig, seed: int, split: str, index: int) -> tuple[dict, dict]:
    """One sample: (arrays, metadata). Deterministic in (seed, split, index).

    Under a test condition (``cfg.condition``), the metadata's ``condition`` holds its name and report (e.g. the
    crop's cut height, the decoy's box and that the main person is the intended one); the default condition's
    samples carry no such entry.
    """
    from mesh_ops import encode
    from mgt.render.camera import sample_camera
    from mgt.render.lighting import random_sh
    from mgt.render.materials import random_background, surface_albedo
    from mgt.render.raycast import render

    rng = sample_rng(seed, split, index)
    ref, faces = body.template_vertices, body.faces
    person = _ground_truth(body, cfg, rng)
    gt, category, outfit = person["params"], person["category"], person["outfit"]
    offsets, labels, gt_body, clothed = person["offsets"], person["labels"], person["body"], person["clothed"]
    camera = sample_camera(rng, clothed, cfg.width, cfg.height)
    steps = conditions.plan(cfg.condition, [seed, split_id(split), index])  # [] for the default condition
    report: dict = {}
    subject = None
    if steps:  # the same person, shot otherwise: the conditions draw from streams of their own
        subject = conditions.Subject(body=body, vertices=clothed.astype(np.float64), faces=faces,
                                     body_vertices=gt_body.astype(np.float64), width=cfg.width, height=cfg.height,
                                     make_person=_other_person(body, cfg))
        camera = conditions.reframe(steps, subject, camera, report)
    est = estimator_error(body, gt, rng, cfg.estimator, camera_center=camera.center)
    with torch.no_grad():
        est_body = body.pose(est)[0].numpy()
    canonical = ref + offsets
    albedo = surface_albedo(canonical, labels, rng, faces=faces)
    sh = random_sh(rng)
    background = random_background(rng, cfg.height, cfg.width)
    objects = []
    if steps:
        sh, background, objects = conditions.dress(steps, subject, camera, sh, background, report)
    if objects:
        shot, visible = conditions.render_scene(clothed, faces, camera, albedo, objects, sh, background,
                                                supersample=cfg.supersample)
        conditions.report_render(report, objects, visible, shot.mask)
    else:
        shot = render(clothed, faces, camera, vertex_colors=albedo, sh=sh, background=background,
                      supersample=cfg.supersample)
    dr_est = encode(ref, faces, est_body)
    dr_gt = encode(ref, faces, clothed, guide=dr_est)
    arrays = {
        "image": shot.rgb,
        "mask": shot.mask.astype(np.uint8),
        "normal": np.round(np.clip(shot.normal, -1, 1) * 127).astype(np.int8),
        "depth": shot.depth.astype(np.float16),
        "K": camera.K.astype(np.float64),
        "R": camera.R.astype(np.float64),
        "t": np.asarray(camera.t, dtype=np.float64),
        "gt_vertices": clothed.astype(np.float32),
        "gt_body_vertices": gt_body.astype(np.float32),
        "est_body_vertices": est_body.astype(np.float32),
        "dr_gt": dr_gt.astype(np.float32),
        "dr_est": dr_est.astype(np.float32),
        "labels": labels.astype(np.int8),
    }
    for prefix, params in (("gt_", gt), ("est_", est)):
        for key in ("phenotype", "bone_rotations", "global_orient", "translation"):
            arrays[prefix + key] = getattr(params, key)[0].detach().numpy().astype(np.float64)
    meta = {"index": int(index), "category": category, "outfit": outfit}
    if steps:
        meta["condition"] = {"name": cfg.condition, **report}
    return arrays, meta


def _shard_job(args) -> tuple[int, int]:
    root, split, shard, start, stop, seed, cfg_dict = args
    from mgt.body import get_body_model
    from mgt.config import from_dict

    cfg = from_dict(GenerateConfig, cfg_dict)
    body = get_body_model(cfg.body_model)
    samples, metas = [], []
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # results must not depend on the thread count (float reduction order)
    try:
        for i in range(start, stop):
            a, m = synthesize(body, cfg, seed, split, i)
            samples.append(a)
            metas.append(m)
    finally:
        torch.set_num_threads(threads)
    write_shard(Path(root) / split / shard_name(shard), samples, metas,
                extra={"split": split, "seed": seed, "first_index": start, "template_hash": body.template_hash()})
    return shard, stop - start


def _with_defaults(saved: dict, defaults: dict) -> dict:
    """``saved`` (a config dict from a manifest) with the keys it lacks filled in from ``defaults``, recursively: data
    made before a key was added was made as with that key's default (new keys default to the old behaviour)."""
    out = dict(saved)
    for k, v in defaults.items():
        if k not in out:
            out[k] = v
        elif isinstance(v, dict) and isinstance(out[k], dict):
            out[k] = _with_defaults(out[k], v)
    return out


def read_manifest(path: Path) -> dict:
    """A split folder's ``manifest.json`` as a dict; a clear error naming the file when it is not a JSON object."""
    try:
        old = json.loads(Path(path).read_text())
        if not isinstance(old, dict):
            raise ValueError("not a JSON object")
    except (ValueError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path}: unreadable manifest ({exc}); remove the folder or choose another one") from None
    return old


def _shard_count(path: Path) -> int:
    """Samples in a finished shard folder (its meta.json), -1 when unreadable (made again)."""
    try:
        return int(json.loads((path / "meta.json").read_text())["count"])
    except (OSError, ValueError, KeyError, TypeError):
        return -1


def generate_split(root: str | Path, split: str, count: int, seed: int, cfg: GenerateConfig,
                   workers: int = 1, progress: bool = True, ray: str | None = None) -> dict:
    """Generate (or resume) ``count`` samples of ``split`` under ``root``; returns the split manifest.

    Finished shards are kept and skipped; leftovers of an interrupted run are removed first. The manifest
    (``<root>/<split>/manifest.json``, atomic) is written before the first shard with the run's settings
    (``"complete": false``) and again at the end with the shard list; a rerun with other settings is refused.
    With ``ray`` ("local": a local Ray cluster, or a Ray address; ``ray_shards``) the shards are Ray tasks instead of
    ``workers`` processes: the same bytes, ``root`` on storage every node sees.
    """
    from tqdm import tqdm

    from mgt.body import get_body_model

    if ray is not None:
        ray_module()  # not installed: one line naming the extra, before anything is written
    if count < 1:
        raise ValueError(f"--count must be >= 1, got {count}")
    if workers < 1:
        raise ValueError(f"--workers must be >= 1, got {workers}")
    split_dir = Path(root) / split
    split_dir.mkdir(parents=True, exist_ok=True)
    manifest_path = split_dir / "manifest.json"
    body = get_body_model(cfg.body_model)
    settings = {"seed": int(seed), "count": int(count), "config": to_dict(cfg), "data_version": DATA_VERSION,
                "template_hash": body.template_hash(), "body_model": cfg.body_model}
    keys = ("seed", "config", "data_version", "template_hash")
    if manifest_path.exists():
        old = read_manifest(manifest_path)
        if isinstance(old.get("config"), dict):  # made before a config key existed: as with its default
            old["config"] = _with_defaults(old["config"], to_dict(GenerateConfig()))
        differ = [k for k in keys if old.get(k) != settings[k]]
        if differ:
            raise ValueError(f"{manifest_path}: existing data was made with other settings ({', '.join(differ)} "
                             "differ); use another folder")
    else:
        for p in list_shards(split_dir):  # shards of a run interrupted before manifests were written first
            meta = json.loads((p / "meta.json").read_text())
            if meta.get("seed") != int(seed) or meta.get("template_hash") != settings["template_hash"]:
                raise ValueError(f"{p}: a shard of another run (seed {meta.get('seed')}) without a manifest; "
                                 "use another folder")
    # the manifest exists before the first shard, so an interrupted run can only be resumed with its settings
    atomic_write(manifest_path, lambda tmp: Path(tmp).write_text(json.dumps(
        {**settings, "split": split, "version": DATA_VERSION, "complete": False}, indent=2)))
    for p in remove_partial_shards(split_dir):
        log.info("removed the unfinished shard %s", p)
    n_shards = (count + cfg.shard_size - 1) // cfg.shard_size
    done = {p.name: _shard_count(p) for p in list_shards(split_dir)}
    jobs = []
    for s in range(n_shards):
        start, stop = s * cfg.shard_size, min(count, (s + 1) * cfg.shard_size)
        # a shard shorter than this count wants (the last shard of a smaller split being extended) is made again,
        # whole: its first samples come out the same (each sample's own seed), and it replaces the short one only
        # once written
        if done.get(shard_name(s), -1) < stop - start:
            jobs.append((str(root), split, s, start, stop, int(seed), to_dict(cfg)))
    if jobs:  # a shard of this size must fit (a full disk is one clear error, not a failure deep in numpy)
        need = 2 * cfg.shard_size * (cfg.width * cfg.height * 40 + (4 << 20)) + (64 << 20)  # pixels + vertex fields
        require_free_space(split_dir, need, "a shard", "free some space (finished shards are kept) and rerun")
    t0 = time.perf_counter()
    made = 0
    bar = tqdm(total=count, initial=count - sum(j[4] - j[3] for j in jobs), unit="sample", desc=f"generate {split}",
               disable=not progress)
    if ray is not None and jobs:
        made = ray_shards(jobs, ray, on_shard=bar.update)
        for p in remove_partial_shards(split_dir):  # an attempt killed mid-write (its task was run again)
            log.info("removed the unfinished shard %s", p)
    elif workers == 1 or len(jobs) <= 1:
        for job in jobs:
            made += _shard_job(job)[1]
            bar.update(job[4] - job[3])
    else:
        import multiprocessing as mp

        with mp.get_context("spawn").Pool(min(workers, len(jobs))) as pool:
            for _, n in pool.imap_unordered(_shard_job, jobs):
                made += n
                bar.update(n)
    bar.close()
    elapsed = time.perf_counter() - t0
    shards = list_shards(split_dir)
    size = sum(f.stat().st_size for p in shards for f in p.iterdir())
    manifest = {**settings, "split": split, "version": DATA_VERSION, "complete": True,
                "shards": [{"name": p.name, "count": int(json.loads((p / "meta.json").read_text())["count"])}
                           for p in shards],
                "bytes": int(size), "last_run": {"generated": made, "seconds": round(elapsed, 2)}}
    atomic_write(manifest_path, lambda tmp: Path(tmp).write_text(json.dumps(manifest, indent=2)))
    return manifest


RAY_HINT = "pip install 'mgt[ray]' (or: pip install 'ray>=2.9')"


def ray_module():
    """The ``ray`` module, or a one-line ``ValueError`` saying how to install it."""
    try:
        import ray
    except ImportError:
        raise ValueError(f"--ray: Ray is not installed; {RAY_HINT}") from None
    return ray


def ray_shards(jobs: list[tuple], address: str | None, on_shard=None, max_retries: int = 3) -> int:
    """Run ``_shard_job`` over ``jobs`` as Ray tasks (one CPU each; a task whose worker dies is run again, up to
    ``max_retries`` times: a shard is written whole or not at all, so a retry neither loses nor doubles samples).
    Connects to ``address`` ("local" or None: a local cluster; else e.g. "auto") unless Ray is already initialised.
    ``on_shard(n)`` as each shard is finished; returns the samples made."""
    ray = ray_module()
    if not ray.is_initialized():
        ray.init(**({} if address in (None, "", "local") else {"address": address}), log_to_driver=False)
    task = ray.remote(num_cpus=1, max_retries=max_retries)(_shard_job)
    pending = [task.remote(job) for job in jobs]
    made = 0
    while pending:
        ready, pending = ray.wait(pending, num_returns=1)
        _, n = ray.get(ready[0])
        made += n
        if on_shard is not None:
            on_shard(n)
    return made
