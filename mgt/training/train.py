"""``mgt train``: train MGTNet on generated (or registered) data, single process or DDP via ``torchrun``.

Loss (paper eq. 3): the sum over blocks of the mean squared DR error against the ground-truth DR, plus an
vertex term (mean squared vertex error in cm^2 of every block's rebuilt mesh, by default with each mesh's
centroid removed: the rebuild keeps the body estimate's centroid, so its depth error is not the network's to
fix and would otherwise dominate the term), plus a face-normal term (``loss.normal_weight``: mean 1 - cos between
every block's face normals and the GT's, against roughness) and an optional uniform-Laplacian term. The
``coords`` variant (w/o DR) has no DR, so it trains on the vertex (and normal) terms only (weight
``loss.coords_vertex_weight``).

Exact resume: the batch of step s is a pure function of (seed, s) (epoch-wise permutations of the
training set, split over ranks), augmentations are seeded by (seed, index, epoch), and the checkpoint
holds model, optimizer, scheduler, step and RNG states, so ``--resume`` continues the same loss curve.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import torch

from mgt.data.dataset import Augment, GroundTruthBodyInput
from mgt.model import MGTNet, ModelConfig, model_inputs
from mgt.training.harness import RunConfig, Task, batch_indices, lr_factor, run

__all__ = ["LossConfig", "MGTTask", "TrainConfig", "batch_indices", "compute_loss", "lr_factor", "train", "validate"]


@dataclass
class LossConfig:
    dr_weight: float = 1.0  # weight of the per-block DR error (paper eq. 3)
    vertex_weight: float = 0.01  # weight of the per-block vertex error in cm^2 (DR models)
    coords_vertex_weight: float = 1.0  # vertex error weight for the coords (w/o DR) variant
    center_vertices: bool = True  # vertex term after removing each mesh's centroid (translation-free)
    laplacian_weight: float = 0.0  # weight of the per-block uniform-Laplacian error in cm^2 (surface detail)
    normal_weight: float = 2.0  # weight of the per-block face-normal error, mean 1 - cos against the GT's (0: off)


@dataclass
class TrainConfig(RunConfig):
    """Training settings (shared ones in ``RunConfig``); saved resolved in the run folder and in every checkpoint."""

    body_model: str = "anny"
    model: ModelConfig = field(default_factory=ModelConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    augment: Augment = field(default_factory=Augment)
    gt_body_prob: float = 0.0  # share of training samples whose input body is the unclothed GT body (0: off)

    def __post_init__(self):
        super().__post_init__()
        GroundTruthBodyInput.check_prob(self.gt_body_prob)


# ---------------------------------------------------------------------------------------------------
def uniform_laplacian(n: int, faces) -> torch.Tensor:
    """(n, n) sparse float32 ``I - D^-1 A`` of a triangle mesh: each vertex minus the mean of its neighbours."""
    import numpy as np

    from mesh_ops.sparse_solve import torch_sparse_coo
    from mesh_ops.topology import uniform_laplacian as laplacian_matrix
    from mesh_ops.topology import unique_edges

    return torch_sparse_coo(laplacian_matrix(n, unique_edges(np.asarray(faces, dtype=np.int64))), torch.float32)


def apply_laplacian(lap: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """(n, n) sparse Laplacian applied to (B, n, 3) vertices -> (B, n, 3)."""
    b, n, c = v.shape
    return torch.sparse.mm(lap, v.permute(1, 0, 2).reshape(n, b * c)).reshape(n, b, c).permute(1, 0, 2)


def unit_face_normals(v: torch.Tensor, faces: torch.Tensor) -> torch.Tensor:
    """(B, n, 3) vertices, (F, 3) int64 faces -> (B, F, 3) unit face normals (zero-area faces give 0)."""
    a, b, c = v[:, faces[:, 0]], v[:, faces[:, 1]], v[:, faces[:, 2]]
    return torch.nn.functional.normalize(torch.linalg.cross(b - a, c - a, dim=-1), dim=-1, eps=1e-12)


def compute_loss(out: dict, batch: dict, cfg: TrainConfig, representation: str,
                 laplacian: torch.Tensor | None = None, faces: torch.Tensor | None = None) -> tuple[torch.Tensor, dict]:
    """Total loss and its parts (floats) for one batch.

    ``laplacian``: the template's (n, n) ``uniform_laplacian``, needed when ``cfg.loss.laplacian_weight`` > 0
    (the term compares each block's Laplacian coordinates with the ground truth's, in cm^2).
    ``faces``: the template's (F, 3) int64 faces, needed when ``cfg.loss.normal_weight`` > 0 (the term is the mean
    of 1 - cos between each block's face normals and the ground truth's: it penalises roughness and wrong
    orientation, which the vertex and DR terms see only weakly).
    """
    parts = {}
    total = torch.zeros((), dtype=torch.float32)
    lap_w, nrm_w = cfg.loss.laplacian_weight, cfg.loss.normal_weight
    if lap_w and laplacian is None:
        raise ValueError("compute_loss: loss.laplacian_weight > 0 needs the template's laplacian")
    if nrm_w and faces is None:
        raise ValueError("compute_loss: loss.normal_weight > 0 needs the template's faces")
    lap_gt = apply_laplacian(laplacian, batch["gt_vertices"].float()) if lap_w else None
    nrm_gt = unit_face_normals(batch["gt_vertices"].float(), faces) if nrm_w else None
    gt_v = batch["gt_vertices"].float()
    if cfg.loss.center_vertices:
        gt_v = gt_v - gt_v.mean(1, keepdim=True)
    for k, v in enumerate(out["vertices"]):
        v = v.float()
        if cfg.loss.center_vertices:
            v = v - v.mean(1, keepdim=True)
        if representation == "dr":
            dr_err = (out["dr"][k] - batch["dr_gt"].float()).square().mean()
            parts[f"dr_{k}"] = float(dr_err.detach())
            total = total + cfg.loss.dr_weight * dr_err
        weight = cfg.loss.vertex_weight if representation == "dr" else cfg.loss.coords_vertex_weight
        v_err = ((v - gt_v) * 100.0).square().sum(-1).mean()  # cm^2
        parts[f"v_{k}"] = float(v_err.detach())
        if weight:
            total = total + weight * v_err
        if lap_w:
            lap_err = ((apply_laplacian(laplacian, v) - lap_gt) * 100.0).square().sum(-1).mean()  # cm^2
            parts[f"lap_{k}"] = float(lap_err.detach())
            total = total + lap_w * lap_err
        if nrm_w:
            nrm_err = (1.0 - (unit_face_normals(v, faces) * nrm_gt).sum(-1)).mean()
            parts[f"normal_{k}"] = float(nrm_err.detach())
            total = total + nrm_w * nrm_err
    parts["loss"] = float(total.detach())
    return total, parts


@torch.no_grad()
def validate(model: MGTNet, ds, cfg: TrainConfig, laplacian: torch.Tensor | None = None,
             faces: torch.Tensor | None = None) -> dict:
    """Mean loss parts and final-block vertex error (cm) over the first ``val_samples`` items."""
    was_training = model.training
    model.eval()
    n = min(cfg.val_samples, len(ds))
    sums: dict[str, float] = {}
    v_err = []
    for start in range(0, n, cfg.batch_size):
        batch = torch.utils.data.default_collate([ds[i] for i in range(start, min(n, start + cfg.batch_size))])
        out = model(**model_inputs(batch))
        _, parts = compute_loss(out, batch, cfg, cfg.model.representation, laplacian, faces)
        b = batch["image"].shape[0]
        for k, v in parts.items():
            sums[k] = sums.get(k, 0.0) + v * b
        v_err.append(((out["vertices"][-1].float() - batch["gt_vertices"].float()).norm(dim=-1) * 100).mean(1))
    model.train(was_training)
    res = {k: v / n for k, v in sums.items()}
    res["vertex_cm"] = float(torch.cat(v_err).mean())
    return res


class MGTTask(Task):
    """``mgt train``: MGTNet on generated (or registered) shards."""

    name = "train"
    model_key = "model"
    val_key = "loss"

    def __init__(self, cfg: TrainConfig, template=None):
        super().__init__(cfg)
        if template is None:
            from mgt.body import get_body_model

            body = get_body_model(cfg.body_model)
            template = (body.template_vertices, body.faces)
        self.template = template
        self._laplacian = None

    @property
    def laplacian(self) -> torch.Tensor | None:
        """The template's uniform Laplacian when the loss uses it (built once)."""
        if self.cfg.loss.laplacian_weight and self._laplacian is None:
            self._laplacian = uniform_laplacian(len(self.template[0]), self.template[1])
        return self._laplacian

    @property
    def faces(self) -> torch.Tensor:
        """The template's (F, 3) int64 faces as a tensor (for the normal term)."""
        return torch.as_tensor(self.template[1], dtype=torch.int64)

    def datasets(self):
        from mgt.data.registered import open_split

        cfg = self.cfg
        swap = GroundTruthBodyInput(cfg.gt_body_prob, *self.template) if cfg.gt_body_prob > 0 else None
        return (open_split(cfg.data, cfg.train_split, augment=cfg.augment, seed=cfg.seed, input_body=swap,
                           body_model=cfg.body_model),
                open_split(cfg.data, cfg.val_split, body_model=cfg.body_model))

    def check_data(self, train_ds) -> None:
        if not hasattr(train_ds, "shards"):  # a registered folder: its loader checked every mesh's vertex count
            return
        n_vertices = train_ds.shards[0].fields["dr_gt"]["shape"][0]
        if n_vertices != len(self.template[0]):
            raise ValueError(f"{self.cfg.data}: samples have {n_vertices} vertices, the template has "
                             f"{len(self.template[0])}")

    def build_model(self) -> MGTNet:
        return MGTNet(self.cfg.model, self.template[0], self.template[1])

    def loss(self, net, batch):
        out = net(**model_inputs(batch))
        return compute_loss(out, batch, self.cfg, self.cfg.model.representation, self.laplacian, self.faces)

    def validate(self, model, val_ds) -> dict:
        return validate(model, val_ds, self.cfg, self.laplacian, self.faces)

    def checkpoint_meta(self, model) -> dict:
        return {"template": model.topology, "hierarchy": model.hierarchy_hash, "body_model": self.cfg.body_model}

    def check_resume(self, ckpt, model, path: Path) -> None:
        from mgt.checkpoints import CheckpointError, check_same_mesh

        if ckpt.get("template") is None:  # every checkpoint and weights file this project writes records it
            raise CheckpointError(f"{path}: records no template topology")
        check_same_mesh(ckpt, model, path)


def train(cfg: TrainConfig, run_dir: str | Path, resume: bool = False, template=None, progress: bool = True,
          stop_after: int | None = None) -> dict:
    """Train (or resume) into ``run_dir``; returns a summary.

    Args:
        cfg: resolved ``TrainConfig``; run_dir: output folder (checkpoints, metrics, config).
        resume: continue from ``run_dir/checkpoints/last.pt``.
        template: optional (vertices, faces) instead of the body model's template.
        stop_after: stop (with a checkpoint) after this many steps of this run, e.g. to time-box a session.

    Returns:
        {"steps", "best_val_loss", "train_losses", "run_dir"}.
    """
    summary = run(MGTTask(cfg, template), run_dir, resume=resume, progress=progress, stop_after=stop_after)
    return {"steps": summary["steps"], "best_val_loss": summary["best_val"], "train_losses": summary["train_losses"],
            "run_dir": summary["run_dir"]}
