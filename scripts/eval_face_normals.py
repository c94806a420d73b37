"""Face-normal error of checkpoints against the clothed GT, from the body estimate and from the unclothed GT body
(prints figures; not a test).

Per checkpoint and input: the mean over faces of 1 - cos and of the angle between the output's and the GT's face
normals (the quantity ``loss.normal_weight`` trains), and the mean vertex error with both centroids removed; then
the same face-normal error of the inputs themselves.

Usage: python scripts/eval_face_normals.py data/synth CHECKPOINT [CHECKPOINT ...] [--split val] [--count 60]
"""

from __future__ import annotations

import argparse

import torch


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data")
    ap.add_argument("checkpoints", nargs="+")
    ap.add_argument("--split", default="val")
    ap.add_argument("--count", type=int, default=60)
    ap.add_argument("--batch", type=int, default=4)
    args = ap.parse_args()

    from mesh_ops import encode
    from mgt.body import get_body_model
    from mgt.checkpoints import model_from_checkpoint
    from mgt.data.dataset import ShardDataset
    from mgt.evaluation.evaluate import _predict
    from mgt.training.train import unit_face_normals

    body = get_body_model("anny")
    faces = torch.as_tensor(body.faces, dtype=torch.int64)
    ds = ShardDataset(args.data, args.split)
    n = min(args.count, len(ds))
    batches = [torch.utils.data.default_collate([ds[i] for i in range(s, min(n, s + args.batch))])
               for s in range(0, n, args.batch)]

    def errors(v: torch.Tensor, gt: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        cos = (unit_face_normals(v.float(), faces) * unit_face_normals(gt.float(), faces)).sum(-1).clamp(-1, 1)
        return (1 - cos).mean(1), torch.rad2deg(torch.acos(cos)).mean(1)

    for path in args.checkpoints:
        net = model_from_checkpoint(path).eval()
        for source in ("estimate", "GT body"):
            rows = []
            for batch in batches:
                if source == "GT body":  # the network fed the unclothed GT body instead of the estimate
                    body_v = batch["gt_body_vertices"]
                    dr = torch.from_numpy(encode(body.template_vertices, body.faces, body_v.double().numpy()))
                else:
                    dr, body_v = batch["dr_est"], batch["est_body_vertices"]
                v = torch.from_numpy(_predict(net, batch, dr, body_v)).float()
                gt = batch["gt_vertices"].float()
                centred = ((v - v.mean(1, keepdim=True)) - (gt - gt.mean(1, keepdim=True))).norm(dim=-1) * 100
                rows.append((*errors(v, gt), centred.mean(1)))
            a, d, e = (torch.cat([r[k] for r in rows]).mean().item() for k in range(3))
            print(f"{path} from the {source}: face 1 - cos {a:.5f}, face angle {d:.2f} deg, centred vertex error "
                  f"{e:.3f} cm ({n} {args.split} samples)")
    for source, key in (("estimate", "est_body_vertices"), ("GT body", "gt_body_vertices")):
        rows = [errors(b[key], b["gt_vertices"]) for b in batches]
        a, d = (torch.cat([r[k] for r in rows]).mean().item() for k in range(2))
        print(f"input ({source}): face 1 - cos {a:.5f}, face angle {d:.2f} deg")


if __name__ == "__main__":
    main()
