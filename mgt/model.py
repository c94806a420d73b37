"""MGTNet: cascaded multi-scale graph transformation blocks guided by image features.

Data flow of ``MGTNet.forward`` (paper Sec. III-B, Fig. 2):

    image (+ mask with ``mask_input``) --AFEN--> 9-channel feature map I
    body DR G_0 --decode--> vertices --camera--> project into I (+ the mask's silhouette field) --> features U_0
    block k: [G_{k-1}, U_{k-1}] (n, 18) --encoder/decoder over n -> n/4 -> n/16 -> 128--> G_k (n, 9)
             G_k --decode (differentiable sparse solve)--> vertices --camera--> U_k for block k + 1

The ``coords`` representation (the "w/o DR" ablation) feeds centred vertex coordinates instead of the DR
and predicts per-vertex offsets.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import scipy.sparse as sp
import torch
from torch import nn

from mesh_ops.deformation import IDENTITY_DR, DRDecoder
from mesh_ops.sampling import Hierarchy, load_or_build_hierarchy
from mesh_ops.topology import faces_hash
from mgt.nn.afen import AFEN
from mgt.nn.feast import FeaStConv, neighbour_index
from mgt.nn.projection import project_features
from mgt.nn.silhouette import SILHOUETTE_CHANNELS, silhouette_field


@dataclass
class ModelConfig:
    """Network hyper-parameters (defaults follow the paper where it gives them)."""

    blocks: int = 2  # cascaded graph transformation blocks K
    representation: str = "dr"  # "dr" (9D deformation representation) or "coords" (the w/o-DR ablation)
    width: int = 16  # FeaSt channels at every level
    latent: int = 128  # size of the fully connected bottleneck
    heads: int = 8  # FeaSt heads M
    ratios: tuple[int, ...] = (4, 4)  # down-sampling ratios between hierarchy levels
    norm: str = "batch"  # "batch" (paper), "instance" (per sample over vertices) or "none"
    residual: bool = True  # each block predicts a change of its input (DR or positions)
    image_channels: int = 3  # image channels (RGB); the mask is added by ``mask_input``
    afen_width: int = 8  # AFEN channels (the paper keeps 3; 8 trains 25% faster than 16 on 2 cores)
    feature_channels: int = 9  # AFEN output channels (3 taps x 3)
    afen_stride: int = 1  # AFEN stem stride: its blocks run at 1/s of the crop's resolution (throughput lever)
    out_init_scale: float = 0.01  # scale of the last convolution's initial weights (small: start near the input)
    mask_input: bool = False  # read the person mask: an extra AFEN input channel + per-vertex silhouette features

    def __post_init__(self):
        self.ratios = tuple(int(r) for r in self.ratios)
        if self.representation not in ("dr", "coords"):
            raise ValueError(f"representation must be 'dr' or 'coords', got {self.representation!r}")
        if self.norm not in ("batch", "instance", "none"):
            raise ValueError(f"norm must be 'batch', 'instance' or 'none', got {self.norm!r}")
        if self.blocks < 1 or self.width < 1 or self.latent < 1 or self.heads < 1:
            raise ValueError("blocks, width, latent and heads must be positive")
        if not isinstance(self.afen_stride, int) or self.afen_stride < 1:
            raise ValueError(f"afen_stride must be a positive int, got {self.afen_stride!r}")
        if not isinstance(self.mask_input, bool):
            raise ValueError(f"mask_input must be true or false, got {self.mask_input!r}")

    @property
    def state_channels(self) -> int:
        return 9 if self.representation == "dr" else 3

    @property
    def vertex_feature_channels(self) -> int:
        """Image evidence per vertex: the AFEN's channels, plus the silhouette field's with ``mask_input``."""
        return self.feature_channels + (SILHOUETTE_CHANNELS if self.mask_input else 0)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["ratios"] = list(self.ratios)
        return d


class VertexNorm(nn.Module):
    """Normalization of per-vertex features (B, n, C) over channels."""

    def __init__(self, channels: int, kind: str):
        super().__init__()
        self.kind = kind
        if kind == "batch":
            self.norm = nn.BatchNorm1d(channels)
        elif kind == "instance":
            self.norm = nn.InstanceNorm1d(channels, affine=True)
        else:
            self.norm = nn.Identity()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.kind == "batch":
            b, n, c = x.shape
            return self.norm(x.reshape(b * n, c)).reshape(b, n, c)
        if self.kind == "instance":
            return self.norm(x.transpose(1, 2)).transpose(1, 2)
        return x


class Sampler(nn.Module):
    """Fixed down/up-sampling between two hierarchy levels as gathers (no learned weights).

    ``down``: coarse j takes fine ``kept[j]``; ``up``: fine i = sum_k w[i, k] coarse[idx[i, k]] (<= 3 terms).
    """

    def __init__(self, kept: np.ndarray, up: sp.csr_matrix):
        super().__init__()
        up = sp.csr_matrix(up)
        n_fine = up.shape[0]
        nnz = np.diff(up.indptr)
        width = max(int(nnz.max()), 1)
        idx = np.zeros((n_fine, width), dtype=np.int64)
        w = np.zeros((n_fine, width), dtype=np.float32)
        for k in range(width):
            has = nnz > k
            idx[has, k] = up.indices[up.indptr[:-1][has] + k]
            w[has, k] = up.data[up.indptr[:-1][has] + k]
        self.register_buffer("kept", torch.from_numpy(np.asarray(kept, dtype=np.int64)), persistent=False)
        self.register_buffer("up_idx", torch.from_numpy(idx), persistent=False)
        self.register_buffer("up_w", torch.from_numpy(w), persistent=False)

    def down(self, x: torch.Tensor) -> torch.Tensor:
        """(B, n_fine, C) -> (B, n_coarse, C)."""
        return x[:, self.kept]

    def up(self, x: torch.Tensor) -> torch.Tensor:
        """(B, n_coarse, C) -> (B, n_fine, C)."""
        return (x[:, self.up_idx] * self.up_w.to(x.dtype)[None, :, :, None]).sum(2)


class GraphTransformBlock(nn.Module):
    """One multi-scale graph transformation block: (B, n, C_in) -> (B, n, C_out).

    Encoder: FeaSt + norm + ReLU at each level with down-sampling in between, then a fully connected layer
    to the latent vector. Decoder: fully connected back to the coarsest level, then up-sampling, skip
    concatenation with the encoder feature of that level, FeaSt + norm + ReLU; a last FeaSt to C_out.
    """

    def __init__(self, cfg: ModelConfig, neighbours: list, samplers: nn.ModuleList, in_channels: int,
                 out_channels: int):
        super().__init__()
        w, levels = cfg.width, len(neighbours)
        self.samplers = samplers  # shared, owned by MGTNet
        self.n_coarse = int(neighbours[-1][0].shape[0])
        self.enc = nn.ModuleList(
            [FeaStConv(in_channels if lv == 0 else w, w, cfg.heads, neighbours=neighbours[lv]) for lv in range(levels)]
        )
        self.enc_norm = nn.ModuleList([VertexNorm(w, cfg.norm) for _ in range(levels)])
        self.fc_enc = nn.Linear(self.n_coarse * w, cfg.latent)
        self.fc_dec = nn.Linear(cfg.latent, self.n_coarse * w)
        self.dec = nn.ModuleList(
            [FeaStConv(2 * w, w, cfg.heads, neighbours=neighbours[lv]) for lv in range(levels - 1)]
        )
        self.dec_norm = nn.ModuleList([VertexNorm(w, cfg.norm) for _ in range(levels - 1)])
        self.out = FeaStConv(w, out_channels, cfg.heads, neighbours=neighbours[0])
        with torch.no_grad():
            self.out.lin.weight.mul_(cfg.out_init_scale)
            if self.out.bias is not None:
                self.out.bias.zero_()
        self.width = w

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        skips = []
        h = x
        for lv, (conv, norm) in enumerate(zip(self.enc, self.enc_norm, strict=True)):
            if lv > 0:
                h = self.samplers[lv - 1].down(h)
            h = torch.relu(norm(conv(h)))
            skips.append(h)
        z = self.fc_enc(h.reshape(h.shape[0], -1))  # (B, latent)
        h = torch.relu(self.fc_dec(z)).reshape(x.shape[0], self.n_coarse, self.width)
        for lv in reversed(range(len(self.dec))):
            h = self.samplers[lv].up(h)
            h = torch.relu(self.dec_norm[lv](self.dec[lv](torch.cat([h, skips[lv]], dim=-1))))
        return self.out(h)


class MGTNet(nn.Module):
    """AFEN + K cascaded graph transformation blocks on a fixed template.

    Args:
        cfg: ``ModelConfig``.
        template_vertices: (n, 3) canonical template (the DR reference); faces: (m, 3).
        hierarchy: optional prebuilt ``Hierarchy`` of the template (default: built or loaded from the cache).
        cache_dir: hierarchy cache folder (default ``$MGT_CACHE_DIR`` or ``~/.cache/mgt``).
    """

    def __init__(self, cfg: ModelConfig, template_vertices: np.ndarray, faces: np.ndarray,
                 hierarchy: Hierarchy | None = None, cache_dir=None):
        super().__init__()
        self.cfg = cfg
        self.template_vertices = np.asarray(template_vertices, dtype=np.float64)
        self.faces = np.asarray(faces, dtype=np.int64)
        self.topology = faces_hash(self.faces)
        self.reconstructor = DRDecoder(self.template_vertices, self.faces)
        if hierarchy is None:
            hierarchy = load_or_build_hierarchy(self.template_vertices, self.faces, cfg.ratios, cache_dir)
        if hierarchy.sizes[0] != len(self.template_vertices) or len(hierarchy.sizes) != len(cfg.ratios) + 1:
            raise ValueError(f"hierarchy sizes {hierarchy.sizes} do not fit the template / ratios {cfg.ratios}")
        self.level_sizes = tuple(int(s) for s in hierarchy.sizes)
        # identifies the sampling operators the weights go with (recorded in checkpoints, checked on load)
        self.hierarchy_hash = faces_hash(np.concatenate([np.asarray(f, dtype=np.int64) for f in hierarchy.faces]))
        neighbours = [neighbour_index(len(v), e) for v, e in zip(hierarchy.vertices, hierarchy.edges, strict=True)]
        self.samplers = nn.ModuleList(
            [Sampler(hierarchy.kept[lv], hierarchy.up[lv]) for lv in range(len(cfg.ratios))]
        )
        self.afen = AFEN(in_channels=cfg.image_channels + int(cfg.mask_input), width=cfg.afen_width,
                         out_per_tap=cfg.feature_channels // 3, stride=cfg.afen_stride)
        c = cfg.state_channels
        self.blocks = nn.ModuleList(
            [GraphTransformBlock(cfg, neighbours, self.samplers, c + cfg.vertex_feature_channels, c)
             for _ in range(cfg.blocks)]
        )
        self.register_buffer("identity_dr", torch.tensor(IDENTITY_DR, dtype=torch.float32), persistent=False)

    @property
    def n_vertices(self) -> int:
        return len(self.template_vertices)

    def decode(self, dr: torch.Tensor, centroid: torch.Tensor | None) -> torch.Tensor:
        """DR (B, n, 9) -> world vertices (B, n, 3) with the given centroid (differentiable)."""
        return self.reconstructor.decode(dr, translation=centroid)

    def forward(self, image: torch.Tensor, body_dr: torch.Tensor, K: torch.Tensor,
                cam_R: torch.Tensor | None = None, cam_t: torch.Tensor | None = None,
                centroid: torch.Tensor | None = None, mask: torch.Tensor | None = None) -> dict:
        """Reconstruct clothed meshes.

        Args:
            image: (B, C, H, W) image (C = ``cfg.image_channels``), values about in [0, 1].
            body_dr: (B, n, 9) DR of the input body estimate (relative to the template).
            K: (B, 3, 3) camera intrinsics (pixels).
            cam_R, cam_t: (B, 3, 3), (B, 3) world -> camera transform ``x_cam = R x + t`` (default identity).
            centroid: (B, 3) world vertex centroid of the body estimate (default: the template's).
            mask: (B, 1, H, W) person mask of the image in [0, 1]; required when ``cfg.mask_input`` (it is an
                extra image channel and each vertex reads the silhouette field where it projects), ignored
                otherwise.
        Returns:
            dict with ``vertices``: list over blocks of (B, n, 3) world vertices; ``dr``: list over blocks
            of (B, n, 9) (the DR representation; empty for ``coords``); ``valid``: (B, n) bool, which body
            vertices projected inside the image.
        """
        b, n = self._check(image, body_dr, K)
        dtype = image.dtype
        field = None
        if self.cfg.mask_input:
            mask = self._check_mask(mask, image)
            field = silhouette_field(mask).to(dtype)
            image = torch.cat([image, mask.to(dtype)], dim=1)
        feats = self.afen(image)
        s = self.cfg.afen_stride
        K_feat = K if s == 1 else K * torch.tensor([[1.0 / s], [1.0 / s], [1.0]], dtype=K.dtype)  # rows u, v / s
        if cam_R is None:
            cam_R = torch.eye(3, dtype=dtype).expand(b, 3, 3)
        if cam_t is None:
            cam_t = torch.zeros(b, 3, dtype=dtype)
        verts = self.decode(body_dr, centroid).to(dtype)
        body_centroid = verts.mean(1, keepdim=True)
        state = body_dr.to(dtype) if self.cfg.representation == "dr" else verts
        out = {"vertices": [], "dr": [], "valid": None}
        for k, block in enumerate(self.blocks):
            cam_verts = verts @ cam_R.transpose(1, 2).to(dtype) + cam_t.to(dtype)[:, None]
            sampled, valid = project_features(feats, cam_verts, K_feat.to(dtype))
            if field is not None:
                sampled = torch.cat([sampled, project_features(field, cam_verts, K.to(dtype))[0]], dim=-1)
            if k == 0:
                out["valid"] = valid
            if self.cfg.representation == "dr":
                x = torch.cat([state - self.identity_dr.to(dtype), sampled], dim=-1)
            else:
                x = torch.cat([state - state.mean(1, keepdim=True), sampled], dim=-1)
            delta = block(x)
            if self.cfg.representation == "dr":
                state = state + delta if self.cfg.residual else delta + self.identity_dr.to(dtype)
                verts = self.decode(state, centroid).to(dtype)
                out["dr"].append(state)
            else:
                state = state + delta if self.cfg.residual else delta
                state = state - state.mean(1, keepdim=True) + body_centroid  # keep the estimate's centroid
                verts = state
            out["vertices"].append(verts)
        return out

    def _check(self, image, body_dr, K) -> tuple[int, int]:
        if not isinstance(image, torch.Tensor) or image.dim() != 4 or image.shape[1] != self.cfg.image_channels:
            got = tuple(getattr(image, "shape", ()))
            raise ValueError(f"image: expected (B, {self.cfg.image_channels}, H, W), got {got}")
        b = image.shape[0]
        if not isinstance(body_dr, torch.Tensor) or tuple(body_dr.shape) != (b, self.n_vertices, 9):
            got = tuple(getattr(body_dr, "shape", ()))
            raise ValueError(f"body_dr: expected ({b}, {self.n_vertices}, 9), got {got}")
        if not isinstance(K, torch.Tensor) or tuple(K.shape) != (b, 3, 3):
            raise ValueError(f"K: expected ({b}, 3, 3), got {tuple(getattr(K, 'shape', ()))}")
        for name, t in (("image", image), ("body_dr", body_dr), ("K", K)):
            if not torch.isfinite(t).all():
                raise ValueError(f"{name}: contains NaN or inf")
        return b, self.n_vertices

    @staticmethod
    def _check_mask(mask, image) -> torch.Tensor:
        want = (image.shape[0], 1, *image.shape[2:])
        if mask is None:
            raise ValueError("mask: this model reads the person mask (model.mask_input); pass mask=(B, 1, H, W)")
        if not isinstance(mask, torch.Tensor) or tuple(mask.shape) != want:
            raise ValueError(f"mask: expected {want}, got {tuple(getattr(mask, 'shape', ()))}")
        if not torch.isfinite(mask).all():
            raise ValueError("mask: contains NaN or inf")
        return mask


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


def model_inputs(batch: dict) -> dict:
    """MGTNet keyword arguments from a collated batch."""
    return {
        "image": batch["image"],
        "body_dr": batch["dr_est"],
        "K": batch["K"].float(),
        "cam_R": batch["R"].float(),
        "cam_t": batch["t"].float(),
        "centroid": batch["est_body_vertices"].double().mean(1).float(),
        "mask": batch.get("mask"),
    }
