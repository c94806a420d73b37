"""The photo front end: from detected people to a fitted body (``photo_body``), the person mask a body lies on
(``mask_for_body``), and the same per video frame (``video_bodies``).

``photo_body`` picks one detected person (``person_index``, default the first) and fits the body model to its
COCO-17 keypoints, mask and world landmarks (``mgt.fitting.fit_body``); the whole photo chain (detect -> body fit ->
network -> fit to the image -> files) is ``mgt.inference.pipeline.PhotoPipeline``.
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mgt.detect.detector import NO_PERSON, PHOTO_HINT
from mgt.errors import MgtError
from mgt.inference.inputs import read_camera


def mask_for_body(image: np.ndarray, camera, vertices: np.ndarray, detector=None, name: str = "image") -> np.ndarray:
    """The detected person mask (H, W) bool that covers the most of a body's projected vertices (n, 3).

    For networks that read the mask (``ModelConfig.mask_input``) when the user gave a body but no mask.
    Raises ValueError when nobody is detected or no detected person covers the body.
    """
    from mgt.detect.detector import PoseDetector, detect_people

    people = detect_people(image, detector or PoseDetector(), name=name)
    if not people:
        raise ValueError(f"{name}: the model reads the person mask and none was given; {NO_PERSON}")
    h, w = image.shape[:2]
    uv, _ = camera.project(vertices)
    u = np.clip(np.round(uv[:, 0]).astype(int), 0, w - 1)
    v = np.clip(np.round(uv[:, 1]).astype(int), 0, h - 1)
    masks = [p.binary_mask() for p in people]
    cover = [float(m[v, u].mean()) for m in masks]
    best = int(np.argmax(cover))
    if cover[best] < 0.5:
        raise ValueError(f"{name}: the model reads the person mask and none was given; no detected person covers "
                         f"the body (best {cover[best]:.0%} of its vertices)")
    return masks[best]


class BodyMasks:
    """Finds the detected person a given body lies on (``mask_for_body``), for networks that read the person mask
    when the user gave a body but no mask; the detector loads on first use and is kept. ``faces`` (m, 3): the
    template's, for the body's own outline when nobody is detected on it."""

    def __init__(self, faces: np.ndarray, detector=None):
        self.faces = faces
        self.detector = detector
        self.unavailable: str | None = None  # why the detector could not be loaded (then every body uses its outline)
        self.last_source: str | None = None  # "detected" or "outline": where the last ``find``'s mask came from

    def find(self, image: np.ndarray, camera, vertices: np.ndarray, name: str = "image") -> np.ndarray:
        """(H, W) bool: the detected person under the body (n, 3) in ``image`` (H, W, 3) uint8; when nobody is
        detected there, or the detector's model files are missing (offline), the body's own silhouette, with a
        warning (no evidence either way)."""
        from mgt.fitting.image_fit import silhouette

        log = logging.getLogger(__name__)
        if self.detector is None and self.unavailable is None:
            from mgt.detect.detector import PoseDetector

            try:
                self.detector = PoseDetector()
            except (MgtError, ImportError, OSError) as exc:
                self.unavailable = str(exc).split(". ")[0]
                log.warning("no person mask was given and the person detector is not available (%s); the network "
                            "reads the body estimate's own silhouette instead. Give --mask, or run `mgt "
                            "fetch-models` once online, for better results", self.unavailable)
        if self.unavailable is not None:
            self.last_source = "outline"
            return silhouette(vertices, self.faces, camera)[0]
        try:
            mask = mask_for_body(image, camera, vertices, self.detector, name=name)
            self.last_source = "detected"
            return mask
        except ValueError as exc:
            log.warning("%s: is the body placed right (its translation and the camera)? The network reads the "
                        "body estimate's own silhouette instead (a person mask gives better results)", exc)
            self.last_source = "outline"
            return silhouette(vertices, self.faces, camera)[0]


PHOTO_BODY_MODEL = "anny"  # the body model the photo front end fits (the one with COCO-17 keypoints)


@dataclass
class PhotoBody:
    """What the photo front end found and fitted (``photo_body``): the inputs of the network and the report."""

    camera: object  # the image's ``Camera`` (parsed here, once)
    people: list  # every detected ``mgt.detect`` person, in ``detect_photo``'s order (the chosen one: report)
    keypoints: np.ndarray  # (17, 3) COCO-17 pixels + confidence used by the fits (parsed here, once, when given)
    mask: np.ndarray  # (H, W) bool person mask used by the fits
    params: object  # the fitted ``BodyParams`` (batch 1)
    report: dict  # people_found, person_index, scores, cut_off, mask / keypoint source, body_fit
    seconds: dict  # {"detect": s, "fit_body": s}
    body_model: str  # the fitted body model's name


def photo_body(body_model, image: np.ndarray, people: list, camera=None, person_index: int | None = None,
               mask: np.ndarray | None = None, keypoints=None, fit_body_cfg=None, name: str = "image",
               phenotype=None, detect_s: float = 0.0) -> PhotoBody:
    """The body-fit stage of the photo pipeline: pick one detected person and fit ``body_model`` to it.

    Args:
        body_model: the ``BodyModel`` to fit (``PHOTO_BODY_MODEL``).
        image: (H, W, 3) uint8 RGB, already read (``mgt.io.read_image``); people: ``detect_photo``'s people.
        camera: camera JSON path / dict / ``Camera`` / None (a field-of-view guess), parsed here.
        person_index: which of ``people`` (default 0); mask: (H, W) bool, already read, or None (the person's
            detected mask); keypoints: COCO-17 keypoints (file / array) instead of the detected ones, parsed here.
        fit_body_cfg: ``FitConfig`` of the body fit; phenotype: (P,) known phenotype values or None.
        detect_s: the seconds the detection took (for the report).
    Raises:
        ValueError: nobody detected, ``person_index`` out of range, too few usable keypoints.
    """
    from mgt.detect.detector import confidence, pick_person
    from mgt.detect.formats import coco17_world, fit_keypoints, missing_parts
    from mgt.fitting.fit import fit_body
    from mgt.fitting.keypoints import read_keypoints

    h, w = image.shape[:2]
    cam = read_camera(camera, w, h)
    k = pick_person(people, person_index, name, PHOTO_HINT)
    person = people[k]
    # the detected keypoints without the guessed joints of limbs cut off or not visible (fit_keypoints)
    kp = (read_keypoints(keypoints, image_size=(w, h)) if keypoints is not None else fit_keypoints(person))
    m = mask if mask is not None else person.binary_mask()

    t0 = time.perf_counter()
    world = coco17_world(person) if keypoints is None else None  # 3D evidence only for the detected keypoints
    if fit_body_cfg is None:
        from mgt.fitting.config import FitConfig

        # the last pose stage on keypoints alone (half the time; the fit to the image follows and handles the
        # silhouette; same MPJPE on 40 val renders, docs/experiments.md)
        fit_body_cfg = FitConfig(refine_silhouette=False, fit_phenotype=phenotype is None)
    try:
        params, info = fit_body(kp, cam, body_model, mask=m, cfg=fit_body_cfg, name=name, world=world,
                                phenotype=phenotype)
    except ValueError as exc:
        raise ValueError(_in_the_users_words(str(exc), name, k, len(people), mask is not None,
                                             keypoints is not None)) from None
    turn = torso_turn(info["keypoints3d"], cam, kp)
    refit = None
    if turn is not None and turn > MAX_TORSO_TURN_DEG:
        # upside down or folded against the keypoints' own torso (seen on a waist-up press photo): fit again on the
        # 2D keypoints alone (the world landmarks of a cut-off person are the likeliest culprit), keep it if upright
        params2, info2 = fit_body(kp, cam, body_model, mask=m, cfg=fit_body_cfg, name=name, world=None,
                                  phenotype=phenotype)
        turn2 = torso_turn(info2["keypoints3d"], cam, kp)
        refit = {"torso_turn_deg": turn, "refit_torso_turn_deg": turn2, "kept": "refit" if turn2 is not None and
                 turn2 < turn else "first"}
        if refit["kept"] == "refit":
            params, info, turn = params2, info2, turn2
    t_fit_body = time.perf_counter() - t0
    report = {
        "people_found": len(people), "person_index": k, "detection_score": person.score,
        "second_look": person.second_look, "mirror_gap": person.mirror_gap, "pose_presence": person.presence,
        "detection_confidence": confidence(person),
        "cut_off": missing_parts(person), "mask_area_px": int(m.sum()), "person_size_px": _person_size(kp, m),
        "landmarks_off_mask": landmarks_off_mask(person.landmarks, m),
        "mask_source": "given" if mask is not None else "detected",
        "keypoint_source": "given" if keypoints is not None else "detected",
        "body_fit": {"keypoints_used": info.get("keypoints_used"), "reprojection_px": info.get("reprojection_px"),
                     "depth_m": info.get("depth_m"), "torso_turn_deg": turn, "upright_refit": refit},
    }
    if keypoints is not None:  # given keypoints: do they belong to this person (not another image's)?
        from mgt.inference.keypoint_match import keypoint_match

        report["keypoint_match"] = keypoint_match(kp, m, fit_keypoints(person))
    return PhotoBody(camera=cam, people=people, keypoints=kp, mask=m, params=params,
                     report=report, seconds={"detect": detect_s, "fit_body": t_fit_body},
                     body_model=body_model.name)


def _in_the_users_words(text: str, name: str, k: int, n_people: int, mask_given: bool, keypoints_given: bool) -> str:
    """A body-fit error reworded for what the user gave: the fit's "are the mask and the keypoints from the same
    image and person?" speaks of inputs that, in a photo-only run, the detector made (a false detection: a
    background blob read as a person), so it names the detected person and ``--person-index`` instead."""
    if "lie on or near the mask" not in text:
        return text
    head = text.split(";")[0]
    others = (f"{n_people} people were found: try --person-index {1 if k == 0 else 0}" if n_people > 1 else
              "only one was found")
    if not mask_given and not keypoints_given:
        return (f"{head}: detected person {k}'s keypoints and outline disagree, so it is probably not a person (a "
                f"false detection, e.g. in the background); {others} (`mgt detect {name} --out DIR` lists them), or "
                "give --mask, --keypoints or --body")
    given = "--keypoints" if keypoints_given and not mask_given else "--mask" if mask_given and not keypoints_given \
        else "--mask and --keypoints"
    other = ("the detected person's outline" if keypoints_given and not mask_given else
             "the detected person's keypoints" if mask_given and not keypoints_given else "each other")
    return (f"{head}: {given} and {other} disagree; are they of this image and of person {k}? With several people, "
            f"--person-index picks another ({others}; `mgt detect {name} --out DIR` lists them)")


MAX_TORSO_TURN_DEG = 90.0  # a fitted torso turned farther from the detected keypoints' one is fitted again


def torso_turn(joints, camera, keypoints: np.ndarray) -> float | None:
    """Degrees between the fitted body's torso direction in the image and that of the keypoints (17, 3) it was
    fitted to (``mgt.inference.verdict.torso_direction``, over the joints the keypoints show): ~180 upside down.
    ``joints``: the fitted body's (17, 3) COCO-17 joints in world coordinates (``fit_body``'s
    ``info["keypoints3d"]``)."""
    from mgt.inference.verdict import torso_direction, turn_deg

    uv, _ = camera.project(np.asarray(joints, dtype=np.float64).reshape(17, 3))
    seen = np.asarray(keypoints)[:, 2] > 0
    return turn_deg(torso_direction(np.c_[uv, seen.astype(np.float64)]), torso_direction(keypoints))


def _person_size(keypoints: np.ndarray, mask: np.ndarray) -> float:
    """The person's size in pixels: the larger of the confident keypoints' box diagonal and the mask's box
    diagonal (a scale for pixel errors)."""
    sizes = [0.0]
    ok = keypoints[:, 2] > 0
    if ok.sum() >= 2:
        sizes.append(float(np.linalg.norm(np.ptp(keypoints[ok, :2], axis=0))))
    rows, cols = np.nonzero(mask)
    if len(rows):
        sizes.append(float(np.hypot(np.ptp(rows), np.ptp(cols))))
    return max(max(sizes), 1.0)


def landmarks_off_mask(landmarks: np.ndarray, mask: np.ndarray) -> float | None:
    """The share of the body's landmarks (BlazePose 11-32: shoulders to feet) inside the image that lie off the
    person's mask: the landmark model puts joints where the body is, the mask shows what is seen, so a share well
    above zero means something hides the person (an occluder: 0.14-0.23 on the occluded renders that came out
    badly, 0-0.09 on the others). ``landmarks`` (33, >= 2) pixels, ``mask`` (H, W) bool; None when none is in view."""
    h, w = mask.shape
    uv = np.round(np.asarray(landmarks, np.float64)[11:33, :2]).astype(np.int64)
    inside = (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
    if not inside.any():
        return None
    return float(np.mean(~mask[uv[inside, 1], uv[inside, 0]]))


def photo_fit_config():
    """The fit to the image after a body fit to the same mask: ``ImageFitConfig`` with 10 translation iterations
    (the body already sits on the mask; the default 20 also bring back a body estimate 15 cm off) and a silhouette
    refresh every 15 iterations (8 instead of 12). On 40 validation renders: final-mesh IoU 0.935 -> 0.937, Chamfer
    after ICP 3.67 -> 3.67 cm, without 18.8 -> 18.6 cm (``scripts/eval_photo.py``, docs/experiments.md)."""
    from mgt.fitting.image_fit import ImageFitConfig

    return ImageFitConfig(translation_iters=10, refresh_every=15)


class _MaskFiles:
    """Masks read from disk on access (a long video's masks never all sit in memory)."""

    def __init__(self, paths: list):
        self.paths = paths

    def __len__(self) -> int:
        return len(self.paths)

    def __getitem__(self, k: int):
        from mgt.io import decode_mask, read_bytes

        m = decode_mask(read_bytes(self.paths[k], "mask file"), str(self.paths[k]))
        return m if m.any() else None  # no person detected in this frame: no silhouette term


def video_bodies(body_model, video, out_dir, camera=None, person_index: int = 0, detector=None,
                 progress: bool = True, cfg=None) -> dict:
    """Bodies and masks for ``mgt video`` without ``--bodies``: track the person, then fit every frame.

    Frame by frame, ``PersonFollower`` follows one person (the ``person_index``-th surest in the first frame; its
    identity kept when people cross or it is hidden for a few frames) and its COCO-17 keypoints, world landmarks and
    mask are kept; ``clip_phenotype`` then fits one phenotype for the clip (the median of full body fits of a few
    well-seen frames), and ``fit_sequence`` fits the poses of all frames with that phenotype fixed, warm-started
    from the previous frame, with the 3D keypoint velocity prior (``video_fit_config``; frames without the person
    copy a neighbour). With ``cfg`` given, ``fit_sequence`` runs with it and the masks instead (the phenotype of
    the first fitted frame). Written into
    ``out_dir/detect/``: ``keypoints.jsonl`` (one ``mgt detect`` keypoints object per frame), ``masks/NNNNNN.png``,
    ``bodies.jsonl`` and ``done.json``; a later run with the same video, camera and person reuses them. The files
    are written into a staging folder and renamed into place once all of them are done (``mgt.outputs``): an
    earlier run's detections stay until then, and of the files in ``detect/`` only those an earlier run of this
    stage listed in the manifest are ever deleted (a user's own files there stay).

    Returns:
        {"bodies": path, "masks": folder, "mask_files": [one path per frame], "frames", "missing" (frames without the
        person), "redetected" (frames where tracking restarted from a detection), "copied" (frames whose body copies
        a neighbour), "detect_s", "fit_body_s", "seconds", "reused"}.
    """
    from mgt.inference.video import _digest
    from mgt.io import atomic_write
    from mgt.outputs import OutputLock, StagedOutputs, check_output_paths

    video, out_dir = Path(video), Path(out_dir)
    folder = out_dir / "detect"
    if not video.is_file():
        raise FileNotFoundError(f"{video}: no such video file")
    key = {"video": _digest(video), "camera": None if camera is None else _digest(Path(camera)),
           "person_index": int(person_index), "body_model": body_model.name, "version": 2}
    reused = _reuse_detections(folder, key)
    if reused is not None:
        return reused
    check_output_paths(out_dir, VIDEO_DETECT_OUTPUTS)
    with OutputLock(out_dir, "video"), StagedOutputs(out_dir, "video detect") as stage:
        report, mask_paths = _detect_and_fit(body_model, video, stage.stage / "detect", camera, person_index,
                                             detector, progress, cfg)
        text = json.dumps({"key": key, "report": report}, indent=1)
        atomic_write(stage.stage / "detect" / "done.json", lambda tmp: Path(tmp).write_text(text))
        mask_files = [stage.final(p) for p in mask_paths]
        stage.commit()
    return {**report, "bodies": folder / "bodies.jsonl", "masks": folder / "masks", "mask_files": mask_files,
            "reused": False}


SHAPE_FRAMES = 5  # frames of a clip whose own body fits (phenotype included) give the clip's one phenotype


def video_fit_config(fit_phenotype: bool = False):
    """The ``FitConfig`` of the photo-only video's body fit over the clip (``fit_sequence``), after
    ``clip_phenotype``: the phenotype kept (one body per person), the last pose stage on keypoints alone, and the
    later frames fitted on keypoints and world landmarks without the silhouette, warm-started from their
    predecessor with the velocity prior in 30 iterations (60 before): 0.46 -> 0.08 s per frame on 2 cores; the fit
    to the mask follows each frame (docs/experiments.md, 2026-12-24)."""
    from mgt.fitting.config import FitConfig

    return FitConfig(refine_silhouette=False, fit_phenotype=fit_phenotype, sequence_iters=30)


def clip_phenotype(body_model, keypoints: np.ndarray, cameras: list, masks, world: list,
                   frames: int = SHAPE_FRAMES, progress: bool = False) -> dict:
    """One phenotype for the person of a clip: the per-component median of the phenotypes of ``frames`` full body
    fits (``fit_body`` with the phenotype free, keypoints + mask + world landmarks) of frames spread over the clip,
    taken among the half with the most confident keypoints (a whole, well-seen person tells its size best).

    Args:
        keypoints: (T, 17, 3); cameras: T ``Camera``; masks: T masks (or None entries), read on access; world: T
            (17, 3) world landmarks or None entries.
    Returns:
        {"phenotype": (P,) float64 or None (no frame could be fitted), "frames": the frames used, "spread": per
        phenotype label, the range of the per-frame values, "seconds"}.
    """
    from tqdm import tqdm

    from mgt.fitting.config import FitConfig
    from mgt.fitting.fit import fit_body

    t0 = time.perf_counter()
    conf = np.asarray(keypoints)[:, :, 2]
    score = (conf >= 0.5).sum(1) + conf.mean(1)  # confident keypoints first, then their mean confidence
    good = np.flatnonzero((conf >= 0.05).sum(1) >= 8)
    if len(good) == 0:
        return {"phenotype": None, "frames": [], "spread": None, "seconds": time.perf_counter() - t0}
    best = np.sort(good[np.argsort(-score[good], kind="stable")][: max(int(frames), (len(good) + 1) // 2)])
    pick = sorted({int(best[int(i)]) for i in np.linspace(0, len(best) - 1, min(int(frames), len(best))).round()})
    cfg = FitConfig(refine_silhouette=False)
    values, used = [], []
    for t in tqdm(pick, unit="frame", desc="body shape", disable=not progress):
        try:
            params, _ = fit_body(keypoints[t], cameras[t], body_model, mask=masks[t], cfg=cfg, world=world[t],
                                 name=f"frame {t}")
        except ValueError:  # a frame the fit refuses (too few keypoints on the mask): the others decide
            continue
        values.append(params.phenotype[0].detach().cpu().numpy().astype(np.float64))
        used.append(t)
    if not values:
        return {"phenotype": None, "frames": [], "spread": None, "seconds": time.perf_counter() - t0}
    v = np.stack(values)
    return {"phenotype": np.median(v, axis=0), "frames": used,
            "spread": dict(zip(body_model.phenotype_labels, np.ptp(v, axis=0).tolist(), strict=True)),
            "seconds": time.perf_counter() - t0}


class PersonFollower:
    """The chosen person of each video frame, its identity kept when people cross or it is hidden for a while.

    Every frame, the landmark model reads the followed person in the ROI its last landmarks predict (MediaPipe's
    tracking; while it is unseen, that ROI moved on at the track's velocity). While only one person is known, a full
    detection runs only every ``check_every`` frames, or when the ROI read finds nobody; once several people are
    known, every frame is detected in full. The ROI read and the detections (a detection overlapping the ROI read
    is the same person: the ROI read is kept) are associated to tracks (``mgt.inference.tracking.Tracker``:
    constant-velocity boxes and keypoints, mask colour histograms, Hungarian assignment), and the followed person
    is the detection its track gets: None (a missing frame) while the track coasts unseen, e.g. hidden behind
    someone, even when the ROI read slid onto that someone. A track lost for longer than the tracker keeps it is
    replaced by the surest new person, never by one who is already another track.
    Call once per frame, in order: ``follow(rgb) -> (Person | None, fresh)`` (fresh: a full detection ran).
    """

    def __init__(self, detector, person_index: int = 0, check_every: int = 15, tracker=None, mirror: bool = True):
        from mgt.inference.tracking import Tracker

        self.detector, self.person_index, self.check_every = detector, int(person_index), int(check_every)
        self.mirror = bool(mirror)  # the ROI read checked against a read of the mirrored ROI (as detections are)
        self.tracker = tracker or Tracker()
        self.track_id: int | None = None
        self.last = None  # the followed person's last ``Person``
        self.frame = -1
        self.several = 0  # frames in which several people were tracked
        self.unseen = 0  # frames in which the followed person's track coasted
        self.restarts = 0  # times the followed track was lost and a new person taken

    def _roi_read(self, rgb):
        """The landmark model on the followed person's predicted ROI: a ``Person`` or None."""
        from mgt.detect.detector import MIN_PRESENCE, mirror_checked, unmirror

        if self.last is None:
            return None
        centre, side, rot = self.last.next_roi()
        track = self.tracker.track(self.track_id) if self.track_id is not None else None
        if track is not None and track.missed:  # unseen for a while: the ROI moves on with the track
            v = 0.5 * (track.velocity[:2] + track.velocity[2:])
            centre = np.asarray(centre) + track.missed * v
        person = self.detector.person(rgb, (centre, side, rot), score=self.last.score, min_presence=MIN_PRESENCE)
        if person.presence < MIN_PRESENCE:
            return None
        if self.mirror:  # left-right confusions: the same ROI in the mirrored frame, mapped back, fused or chosen
            w = rgb.shape[1]
            flipped = np.ascontiguousarray(rgb[:, ::-1])
            mirrored = self.detector.person(flipped, (np.array([w - 1.0 - centre[0], centre[1]]), side, -rot),
                                            score=self.last.score, min_presence=MIN_PRESENCE)
            if mirrored.presence >= MIN_PRESENCE:
                person, _ = mirror_checked(person, [unmirror(mirrored, w)])
        return person

    def __call__(self, rgb):
        from mgt.detect.detector import detect_people
        from mgt.inference.tracking import iou_matrix, person_detection

        self.frame += 1
        roi = self._roi_read(rgb) if self.frame else None
        full = self.frame == 0 or roi is None or len(self.tracker.tracks) > 1 or self.frame % self.check_every == 0
        people = detect_people(rgb, self.detector, max_people=max(4, self.person_index + 1)) if full else []
        dets = [person_detection(p, rgb) for p in people]
        if roi is not None:
            mine = person_detection(roi, rgb)
            if dets:  # the detection of the same person (IoU > 0.5 with the ROI read's box) makes way for it: one
                # person, one detection (a smaller box inside, a person farther behind, stays)
                iou = iou_matrix(mine.box[None], np.stack([d.box for d in dets]))[0]
                if iou.max() > 0.5:
                    del dets[int(iou.argmax())]
            dets.insert(0, mine)
        known = {t.id for t in self.tracker.tracks}
        ids = self.tracker.update(dets)
        self.several += len(self.tracker.tracks) > 1
        if self.frame == 0:
            if self.person_index >= len(dets):
                return None, True
            self.track_id = ids[self.person_index]
        elif self.tracker.track(self.track_id) is None:  # lost for long: the surest person who is nobody else
            new = [j for j, i in enumerate(ids) if i not in known]
            if not new:
                return None, full
            self.track_id = ids[new[0]]
            self.restarts += 1
        j = next((j for j, i in enumerate(ids) if i == self.track_id), None)
        if j is None:
            self.unseen += 1
            return None, full
        self.last = dets[j].payload
        return self.last, full

    def report(self) -> dict:
        return {"track_id": self.track_id, "tracks": self.tracker.next_id, "frames_with_several": self.several,
                "frames_unseen": self.unseen, "identity_restarts": self.restarts}


VIDEO_DETECT_OUTPUTS = ("detect/keypoints.jsonl", "detect/bodies.jsonl", "detect/done.json", "detect/masks/")


def _reuse_detections(folder: Path, key: dict) -> dict | None:
    """``video_bodies``' result from an earlier run's ``folder`` (``OUT/detect``) of the same ``key`` (video, camera,
    person, body model) with every file still there; else None."""
    try:
        done = json.loads((folder / "done.json").read_text())
    except (OSError, ValueError, UnicodeDecodeError):
        return None
    if not isinstance(done, dict) or done.get("key") != key or not isinstance(done.get("report"), dict):
        return None
    report = done["report"]
    mask_files = [folder / "masks" / f"{k:06d}.png" for k in range(int(report.get("frames", 0)))]
    if not (folder / "bodies.jsonl").is_file() or not mask_files or not all(p.is_file() for p in mask_files):
        return None
    return {**report, "bodies": folder / "bodies.jsonl", "masks": folder / "masks", "mask_files": mask_files,
            "reused": True}


def _detect_and_fit(body_model, video: Path, folder: Path, camera, person_index: int, detector, progress: bool,
                    cfg) -> tuple[dict, list]:
    """Track the person through ``video`` and fit every frame, writing keypoints.jsonl, masks/ and bodies.jsonl
    into ``folder`` (a staging folder). Returns (the report, the mask files)."""
    import cv2
    from tqdm import tqdm

    from mgt.detect.detector import PoseDetector
    from mgt.detect.formats import coco17_world, fit_keypoints, people_json
    from mgt.fitting.fit import fit_sequence, params_to_json
    from mgt.fitting.keypoints import N_KEYPOINTS
    from mgt.inference.video import _cameras, _open_video
    from mgt.io import atomic_write, write_image

    t0 = time.perf_counter()
    cap = _open_video(video)
    bar = None
    try:
        counted = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
        detector = detector or PoseDetector()
        (folder / "masks").mkdir(parents=True, exist_ok=True)
        kps, worlds, mask_paths, lines = [], [], [], []
        redetected, missing, size, t_frames = 0, [], None, []
        follow = PersonFollower(detector, person_index)
        bar = tqdm(total=counted if counted > 0 else None, unit="frame", desc="detect", disable=not progress)
        while True:
            t_frame = time.perf_counter()
            ok, frame = cap.read()
            if not ok:
                break
            k = len(kps)
            rgb = cv2.cvtColor(frame, cv2.COLOR_BGR2RGB)
            if size is None:
                size = rgb.shape[1], rgb.shape[0]  # the decoded frames' size (a header can say otherwise)
            width, height = size
            person, fresh = follow(rgb)
            if person is None:
                missing.append(k)
                kps.append(np.zeros((N_KEYPOINTS, 3)))
                worlds.append(None)
                mask = np.zeros((height, width), bool)
            else:
                redetected += bool(fresh and k > 0)
                kps.append(fit_keypoints(person))
                worlds.append(coco17_world(person))
                mask = person.binary_mask()
            path = folder / "masks" / f"{k:06d}.png"
            mask_paths.append(write_image(path, mask.astype(np.uint8) * 255, rgb=False))
            lines.append(json.dumps(people_json([] if person is None else [person], width, height)))
            t_frames.append(time.perf_counter() - t_frame)
            bar.update(1)
    finally:
        if bar is not None:
            bar.close()
        cap.release()
    if not kps or len(missing) == len(kps):  # (the staging folder goes, and the output folder if it was made here)
        who = "no person" if int(person_index) == 0 else f"no person {person_index} (surest first, from 0)"
        raise ValueError(f"{video}: no frames could be read" if not kps else
                         f"{video}: {who} found in any of its {len(kps)} frames")
    text = "".join(line + "\n" for line in lines)
    atomic_write(folder / "keypoints.jsonl", lambda tmp: Path(tmp).write_text(text))
    t_detect = time.perf_counter() - t0
    cams = _cameras(camera, len(kps), *size)
    masks = _MaskFiles(mask_paths)
    shape = None
    if cfg is None:  # one phenotype for the clip, then the poses with it fixed (see video_fit_config)
        shape = clip_phenotype(body_model, np.stack(kps), cams, masks, worlds, progress=progress)
        cfg = video_fit_config(fit_phenotype=shape["phenotype"] is None)
        masks = None
    bodies, info = fit_sequence(np.stack(kps), cams, body_model, masks=masks, world=worlds, cfg=cfg,
                                progress=progress, name=str(video),
                                phenotype=None if shape is None else shape["phenotype"])
    rows = "".join(json.dumps({"frame": t, **params_to_json(p, body_model)}) + "\n" for t, p in enumerate(bodies))
    atomic_write(folder / "bodies.jsonl", lambda tmp: Path(tmp).write_text(rows))
    report = {"frames": len(kps), "missing": missing, "redetected": int(redetected), "copied": info["copied"],
              "tracking": follow.report(), "shape": None if shape is None else
              {k: v for k, v in shape.items() if k != "phenotype"},
              "detect_s": t_detect, "fit_body_s": info["seconds"], "seconds": time.perf_counter() - t0,
              "per_frame_s": {"detect": t_frames, "fit_body": [f["seconds"] for f in info["per_frame"]]}}
    return report, mask_paths
