"""The photo pipeline: a bare photo to a clothed mesh and its files, one object.

    >>> import mgt
    >>> pipe = mgt.PhotoPipeline()                  # the shipped weights, loaded on first use
    >>> out = pipe.run("photo.jpg")                 # detect -> body fit -> network -> fit to the image
    >>> files = pipe.save(out, "outputs/photo")     # meshes, overlay, report, body.json, detect/

Stages (each in its own module; this one only wires them and owns the order):

1. read: the image is decoded once and the mask read once (``mgt.io``); camera and keypoints are parsed once, by
   the body-fit stage (their readers need torch, which the detection must not wait for);
2. detect: ``mgt.detect.detector.detect_photo`` (people, keypoints, masks; torch-free);
3. body fit: ``mgt.inference.photo.photo_body`` (``mgt.fitting.fit_body`` on the chosen person);
4. network: ``mgt.inference.api.Reconstructor`` (the DR of the fitted body, image and mask features);
5. fit to the image and the optional normal-map refinement (``mgt.fitting.image_fit``, ``mgt.fitting.refine``);
6. files: ``Reconstruction.save_arrays`` plus ``body.json`` and ``detect/``.

With ``overlap`` (the default) and a fresh process (torch not imported yet, >= 2 cores, ``MGT_FORK`` not 0), the
body fit runs in a forked child (``mgt.inference.forked``, one torch thread) while this process detects the person,
hands the detection over and loads the network's weights and operators; otherwise the same stages run here, one
after the other, with the same results.
"""

from __future__ import annotations

import json
import multiprocessing
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from mgt.inference import forked
from mgt.io import atomic_write, read_image, read_mask

# This module imports no torch (nor anything that does) at the top: ``run`` forks the body fit's child before this
# process imports torch; the stages' modules load inside the functions that run them.


def _body_stage(receive, body_model_name, camera, person_index, keypoints, phenotype, fit_body_cfg, name):
    """The body fit (``photo_body``) on the body model named ``body_model_name`` (None: the photo front end's, the
    network's not being known yet), given ``receive() -> (image, mask, people, seconds)`` from the detection: run in
    a forked child while the parent loads the network (there with one torch thread: the parent has the other core),
    or here."""
    import torch

    if multiprocessing.parent_process() is not None:
        torch.set_num_threads(1)
    from mgt.body import get_body_model
    from mgt.inference.photo import PHOTO_BODY_MODEL, photo_body

    body = get_body_model(body_model_name or PHOTO_BODY_MODEL)
    body.keypoint_regressor()  # built while the detection runs elsewhere
    image, mask, people, seconds = receive()
    return photo_body(body, image, people, camera=camera, person_index=person_index, mask=mask,
                      keypoints=keypoints, fit_body_cfg=fit_body_cfg, name=name,
                      phenotype=_phenotype(phenotype, body), detect_s=seconds)


class PhotoPipeline:
    """Photo in, clothed mesh in the template topology out: detection, body fit, network, fit, refine, files.

    Args:
        weights / normal_weights: the network's and the normal estimator's weights (default: the shipped ones);
            reconstructor: an already loaded ``mgt.inference.api.Reconstructor`` instead.
        fit: fit the network's output to the mask and keypoints; refine: add the normal-map stage.
        fit_cfg: ``ImageFitConfig`` of the fit (default ``mgt.inference.photo.photo_fit_config()``);
            fit_body_cfg: ``FitConfig`` of the body fit (default: keypoints, mask and world landmarks).
        detector: a loaded ``mgt.detect.PoseDetector`` (default: built on first use and kept).
        max_people: how many people the detector looks for.
        overlap: run the body fit in a child process while the weights load, where that is possible.
    """

    def __init__(self, weights=None, normal_weights=None, reconstructor=None, fit: bool = True,
                 refine: bool = False, fit_cfg=None, fit_body_cfg=None, detector=None, max_people: int = 4,
                 overlap: bool = True):
        if reconstructor is not None and (weights is not None or normal_weights is not None):
            raise ValueError("reconstructor: give either a loaded reconstructor or weights, not both")
        self.weights, self.normal_weights = weights, normal_weights
        self._recon = reconstructor
        self.fit, self.refine = bool(fit), bool(refine)
        self.fit_cfg, self.fit_body_cfg = fit_cfg, fit_body_cfg
        self.detector = detector
        self.max_people = int(max_people)
        self.overlap = bool(overlap)
        self.last_front_end = None  # "child process" / "this process": where the last run fitted the body

    @property
    def reconstructor(self):
        """The network stage (``mgt.inference.api.Reconstructor``), loaded on first use."""
        if self._recon is None:
            from mgt.inference.api import Reconstructor

            self._recon = Reconstructor.from_pretrained(self.weights, normal_weights=self.normal_weights)
        return self._recon

    def _detector(self, threads: int | None = None):
        from mgt.detect.detector import PoseDetector

        if threads is not None and self.detector is None:
            return PoseDetector(threads=threads)  # a one-off while the other core imports torch
        if self.detector is None:
            self.detector = PoseDetector()
        return self.detector

    def run(self, image, camera=None, mask=None, keypoints=None, person_index: int | None = None,
            phenotype=None, normals=None, name: str | None = None):
        """Reconstruct the person in ``image`` without a body estimate.

        Args:
            image: path or (H, W, 3) RGB array; camera: camera JSON path / dict / ``Camera`` (default: a
                field-of-view guess, ``mgt.inference.inputs.DEFAULT_FOV_DEG``).
            mask / keypoints: the person's mask (path or (H, W) array) / COCO-17 keypoints (file or (17, 3) array)
                of your own, instead of the detected ones.
            person_index: which detected person (``mgt.detect.detector.detect_photo``'s order; default 0).
            phenotype: what is known of the person: a (P,) vector in [0, 1] in the body model's
                ``phenotype_labels`` order, or {name: value} / [(name, value)] settings (the rest at the average),
                kept as given by the body fit (the photo cannot tell a child's size).
            normals: your own normal map for the refinement (implies it).
            name: how errors refer to the image (default: its path, or "image" for an array).
        Returns:
            the ``Reconstruction``; ``photo`` holds the front end's report, ``photo_inputs`` the detected
            ``people``, the fitted body ``params``, the ``keypoints`` (17, 3), ``mask`` (H, W) and ``image``.
        Raises:
            ValueError: no person found, ``person_index`` out of range, or too few usable keypoints (each naming
            the input at fault).
        """
        if name is None:
            name = str(image) if not isinstance(image, np.ndarray) else "image"
        if person_index is not None and (isinstance(person_index, bool) or int(person_index) < 0):
            raise ValueError(f"person_index: expected an integer >= 0, got {person_index!r}")
        t_start = time.perf_counter()
        fresh = self._recon is None  # the weights still have to load: worth overlapping with the body fit
        known = None if fresh else self._recon.body_model.name  # loaded: fit the network's own body model
        with forked.start(_body_stage, known, camera, person_index, keypoints, phenotype, self.fit_body_cfg, name,
                          inbox=True, fork=self.overlap and fresh) as job:
            from mgt.detect.detector import PHOTO_HINT, detect_photo, pick_person

            img = read_image(image, name)
            m = read_mask(mask, img.shape[:2])
            # one interpreter thread when forked: the other core imports torch for the child meanwhile
            people, seconds = detect_photo(img, person_index, name=name, max_people=self.max_people,
                                           detector=self._detector(threads=1 if job.forked else None))
            pick_person(people, person_index, name, PHOTO_HINT)  # nobody there: stop before loading more
            job.send((img, m, people, seconds))
            if job.forked:
                import torch

                threads = torch.get_num_threads()
                torch.set_num_threads(1)  # the child has the other core
                try:
                    recon = self.reconstructor
                    if self.fit:
                        recon.warm_up()
                    front = job.result()
                finally:
                    torch.set_num_threads(threads)
            else:
                front = job.result()
                recon = self.reconstructor
        self.last_front_end = "child process" if job.forked else "this process"
        if front.body_model != recon.body_model.name:  # fresh weights of another body model: fit that one here
            from mgt.inference.photo import photo_body

            front = photo_body(recon.body_model, img, people, camera=camera, person_index=person_index, mask=m,
                               keypoints=keypoints, fit_body_cfg=self.fit_body_cfg, name=name,
                               phenotype=_phenotype(phenotype, recon.body_model), detect_s=seconds)
        return self._network_and_fit(recon, img, front, normals, t_start)

    def _network_and_fit(self, recon, img: np.ndarray, front, normals, t_start: float):
        """Network, fit and refinement on the front end's parsed inputs; the timings and the photo report."""
        from mgt.inference.api import with_verdict
        from mgt.inference.photo import photo_fit_config

        t0 = time.perf_counter()
        verts = recon._read_body(front.params, front.camera, name="body fit")
        prepared = recon._prepare_arrays(img, front.camera, verts, front.mask)
        out = recon._reconstruct_prepared([prepared], t0)[0]
        if self.fit:
            fit_cfg = self.fit_cfg if self.fit_cfg is not None else photo_fit_config()
            out = recon.fit_arrays(out, front.mask, keypoints=front.keypoints, cfg=fit_cfg)
        if self.refine or normals is not None:
            target = recon._normal_map(normals, img.shape[:2]) if normals is not None else None
            out = recon.refine_arrays(out, img, mask=front.mask, normals=target)
        timings = {**out.timings, **front.seconds, "total": time.perf_counter() - t_start}
        report = {**front.report, "stages_s": {f"{stage}_s": seconds for stage, seconds in timings.items()},
                  "front_end": self.last_front_end}
        out = replace(out, timings=timings, photo=report,
                      photo_inputs={"people": front.people, "params": front.params, "keypoints": front.keypoints,
                                    "mask": front.mask, "image": img})
        return with_verdict(out, front.report["body_fit"].get("torso_turn_deg"))

    def save(self, out, out_dir, overlay: bool = True) -> dict:
        """Write ``run``'s result into ``out_dir``: the meshes (OBJ, PLY, GLB with vertex colours), the overlay PNG,
        the report JSON (``Reconstruction.save_arrays``), ``body.json`` (the fitted body, for ``mgt reconstruct
        --body``) and ``detect/`` (every detected person's keypoints, the overlay). Returns {kind: path}.

        Every path is checked first and the files are written into a staging folder, then renamed into place
        (``mgt.outputs``): a run that fails leaves the previous outputs as they were, and only files an earlier
        ``mgt reconstruct`` listed in ``OUT/.mgt-manifest.json`` are deleted (``detect/mask_3.png`` when fewer
        people are found now), never a user's own.

        Raises:
            OSError: a path is in the way (``detect`` is a file, ``body.json`` a folder, ...), before any output is
            written.
        """
        from mgt.detect.formats import write_detections
        from mgt.fitting.fit import params_to_json
        from mgt.outputs import check_output_paths, write_outputs

        inputs = out.photo_inputs
        if inputs is None:
            raise ValueError("out: not a photo pipeline result (no photo_inputs)")
        out_dir = Path(out_dir)
        image = inputs["image"]
        check_output_paths(out_dir, [*photo_output_paths(overlay),
                                     *(f"detect/mask_{k}.png" for k in range(len(inputs["people"])))])
        body = json.dumps(params_to_json(inputs["params"], self.reconstructor.body_model), indent=1) + "\n"

        def write(stage: Path) -> dict:
            files = out.save_arrays(stage, image, inputs["mask"], overlay=overlay)
            files["body fit"] = atomic_write(stage / "body.json", lambda tmp: Path(tmp).write_text(body))
            det = write_detections(stage / "detect", image, inputs["people"], overlay=overlay)
            files.update({f"detect {k}": v for k, v in det.items() if k in ("keypoints", "overlay")})
            return files

        return write_outputs(out_dir, "reconstruct", write, reports=("reconstruction.json",))


RECONSTRUCTION_OUTPUTS = ("reconstruction.obj", "reconstruction.ply", "reconstruction.glb", "body_estimate.obj",
                          "reconstruction.json")  # ``Reconstruction.save_arrays``' files (+ the overlay PNG)
PHOTO_OUTPUTS = ("body.json", "detect/keypoints.json", "detect/keypoints_openpose.json", "detect/keypoints_coco.json")


def photo_output_paths(overlay: bool = True, photo: bool = True) -> list[str]:
    """The paths (relative to the output folder) ``mgt reconstruct`` writes (``photo``: photo-only, with body.json
    and detect/; the ``detect/mask_K.png`` files depend on how many people are found), for
    ``mgt.outputs.check_output_paths``."""
    paths = [*RECONSTRUCTION_OUTPUTS, *(["reconstruction_overlay.png"] if overlay else [])]
    if photo:
        paths += [*PHOTO_OUTPUTS, *(["detect/overlay.png"] if overlay else [])]
    return paths


def _phenotype(phenotype, body_model):
    from mgt.body.labels import phenotype_vector

    return phenotype_vector(phenotype, body_model.phenotype_labels)


def reconstruct_photo(recon, image, camera=None, person_index: int | None = None, mask=None, keypoints=None,
                      fit: bool = True, refine: bool = False, normals=None, detector=None, fit_body_cfg=None,
                      fit_cfg=None, max_people: int = 4, name: str | None = None, phenotype=None):
    """``PhotoPipeline(reconstructor=recon, ...).run(image, ...)`` in one call (arguments as there); the body fit
    runs in this process."""
    pipe = PhotoPipeline(reconstructor=recon, fit=fit, refine=refine, fit_cfg=fit_cfg, fit_body_cfg=fit_body_cfg,
                         detector=detector, max_people=max_people, overlap=False)
    return pipe.run(image, camera=camera, mask=mask, keypoints=keypoints, person_index=person_index,
                    phenotype=phenotype, normals=normals, name=name)


__all__ = ["PhotoPipeline", "reconstruct_photo"]
