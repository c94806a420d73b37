"""Reconstruction from a bare photo: detect -> fit the body -> network -> fit to the image, one call.

``reconstruct_photo`` runs ``mgt.detect`` (people, keypoints, mask), picks one person (``person_index``, default the
largest), fits the body model to the detected COCO-17 keypoints and mask (``mgt.fitting.fit_body``), reconstructs
with the network and fits the result to the mask and keypoints (``mgt.fitting.image_fit``). The returned
``Reconstruction`` carries a ``photo`` report: every stage with its time, the people found, the chosen one, the
parts cut off by the image border and the body fit's reprojection error; ``Reconstruction.save`` writes it into
the report JSON.
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from mgt.inference.inputs import read_camera, read_image, read_mask


def reconstruct_photo(recon, image, camera=None, person_index: int | None = None, mask=None, keypoints=None,
                      fit: bool = True, refine: bool = False, normals=None, detector=None, fit_body_cfg=None,
                      fit_cfg=None, max_people: int = 4):
    """Reconstruct the person in ``image`` without a body estimate.

    Args:
        recon: a ``mgt.inference.api.Reconstructor``.
        image: path or (H, W, 3) RGB array; camera: as ``Reconstructor.reconstruct`` (default: a field-of-view
            guess).
        person_index: which detected person (largest first); default 0.
        mask / keypoints: your own person mask / COCO-17 keypoints (file or array) instead of the detected ones.
        fit: fit the network's output to the mask (and keypoints); refine / normals: the normal-map stage.
        detector: a loaded ``mgt.detect.PoseDetector`` (reused between calls); fit_body_cfg: ``FitConfig`` of the
            body fit; fit_cfg: ``ImageFitConfig`` of the fit to the image.
    Returns:
        the ``Reconstruction``; ``photo`` holds the front end's report, ``photo_inputs`` the detected ``people``,
        the fitted body ``params``, the ``keypoints`` (17, 3) and ``mask`` (H, W) used.
    Raises:
        ValueError: no person found, ``person_index`` out of range, or too few usable keypoints.
    """
    from mgt.detect.detector import PoseDetector, detect_people
    from mgt.detect.formats import coco17, missing_parts
    from mgt.fitting.fit import fit_body
    from mgt.fitting.keypoints import read_keypoints

    t_start = time.perf_counter()
    name = str(image) if not isinstance(image, np.ndarray) else "image"
    img = read_image(image)
    h, w = img.shape[:2]
    cam = read_camera(camera, w, h)
    if person_index is not None and (isinstance(person_index, bool) or int(person_index) < 0):
        raise ValueError(f"person_index: expected an integer >= 0, got {person_index!r}")
    stages = {}

    t0 = time.perf_counter()
    detector = detector or PoseDetector()
    people = detect_people(img, detector, max_people=max_people)
    stages["detect_s"] = time.perf_counter() - t0
    if not people:
        raise ValueError(f"{name}: no person found (the detector needs a person at least ~1/8 of the image height, "
                         "mostly in view); give --body to reconstruct from your own body estimate")
    k = 0 if person_index is None else int(person_index)
    if k >= len(people):
        raise ValueError(f"person_index {k}: only {len(people)} {'person' if len(people) == 1 else 'people'} found "
                         f"in {name} (largest first, from 0)")
    person = people[k]
    kp = (read_keypoints(keypoints, image_size=(w, h)) if keypoints is not None else coco17(person))
    m = read_mask(mask, (h, w)) if mask is not None else person.binary_mask()
    cut = missing_parts(person)

    t0 = time.perf_counter()
    params, info = fit_body(kp, cam, recon.body_model, mask=m, cfg=fit_body_cfg, name=name)
    stages["fit_body_s"] = time.perf_counter() - t0

    out = recon.reconstruct(img, params, camera=cam, mask=m, fit=fit, fit_cfg=fit_cfg, keypoints=kp,
                            refine=refine, normals=normals)
    report = {
        "people_found": len(people), "person_index": k, "detection_score": person.score,
        "pose_presence": person.presence, "cut_off": cut, "mask_area_px": int(m.sum()),
        "mask_source": "given" if mask is not None else "detected",
        "keypoint_source": "given" if keypoints is not None else "detected",
        "body_fit": {"keypoints_used": info.get("keypoints_used"), "reprojection_px": info.get("reprojection_px"),
                     "depth_m": info.get("depth_m")},
        "stages_s": {**stages, **{f"{s}_s": v for s, v in out.timings.items() if s != "total"}},
    }
    timings = {**out.timings, "detect": stages["detect_s"], "fit_body": stages["fit_body_s"],
               "total": time.perf_counter() - t_start}
    report["stages_s"]["total_s"] = timings["total"]
    return replace(out, timings=timings, photo=report,
                   photo_inputs={"people": people, "params": params, "keypoints": kp, "mask": m})
