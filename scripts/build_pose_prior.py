"""Build the body fit's pose prior (``mgt/assets/pose_prior_anny.npz``) from the project's pose sampler.

    python scripts/build_pose_prior.py [--count 8000] [--components 12] [--seed 0] [--out FILE.npz]

Draws ``--count`` poses with ``mgt.data.poses.sample_pose`` as the generator does (uniform category, mirrored at
random; ~60 ms each on one core), fits a full-covariance Gaussian mixture to the anatomical angles of the major bones
(scikit-learn, a development dependency), and writes it atomically with the command and figures inside.
``--samples-out`` also keeps the sampled rotations (npz) to refit with other settings (``--samples-in``).
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--count", type=int, default=8000)
    ap.add_argument("--components", type=int, default=12)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--reg-covar-deg", type=float, default=1.0, help="added to each covariance's diagonal (std, deg)")
    ap.add_argument("--out", default="mgt/assets/pose_prior_anny.npz")
    ap.add_argument("--samples-out", default=None, help="also save the sampled rotations here (npz)")
    ap.add_argument("--samples-in", default=None, help="fit to rotations saved by --samples-out instead of sampling")
    ap.add_argument("--holdout", type=float, default=0.1, help="share of samples kept out to report their score")
    args = ap.parse_args()

    import torch

    torch.set_num_threads(1)
    from mgt.body import get_body_model
    from mgt.body.pose_prior import PRIOR_BONES, PosePrior, prior_angles
    from mgt.data.pose_prior import fit_pose_prior, sample_prior_poses
    from mgt.io import atomic_write

    body = get_body_model("anny")
    if args.samples_in:
        with np.load(args.samples_in) as z:
            rots, cats = z["rotations"], list(z["categories"])
    else:
        rots, cats = sample_prior_poses(body, args.count, args.seed, progress=True)
        if args.samples_out:
            np.savez_compressed(args.samples_out, rotations=rots, categories=np.array(cats))
    x = prior_angles(body, rots)
    n_hold = int(round(len(x) * args.holdout))
    perm = np.random.default_rng(args.seed).permutation(len(x))
    hold, train = x[perm[:n_hold]], x[perm[n_hold:]]
    fit = fit_pose_prior(train, args.components, args.seed, reg_covar_deg=args.reg_covar_deg)
    prior = PosePrior(fit["weights"], fit["means"], fit["precisions_chol"], PRIOR_BONES)
    held = float(-prior.nll_numpy(hold).mean()) if n_hold else float("nan")
    meta = {"command": "python " + " ".join(sys.argv), "count": len(x), "components": args.components,
            "seed": args.seed, "reg_covar_deg": args.reg_covar_deg, "train_mean_log_likelihood": fit["log_likelihood"],
            "holdout_mean_shifted_log_density": held, "categories": sorted(set(cats))}
    def write(tmp: str) -> None:
        with open(tmp, "wb") as fh:  # a file object: numpy adds no ".npz" to the name
            np.savez(fh, weights=fit["weights"].astype(np.float32), means=fit["means"].astype(np.float32),
                     precisions_chol=fit["precisions_chol"].astype(np.float32), bones=np.array(PRIOR_BONES),
                     meta=np.array(json.dumps(meta)))

    out = atomic_write(args.out, write)
    print(json.dumps(meta, indent=1))
    print(f"wrote {out} ({out.stat().st_size / 1024:.0f} KiB)")


if __name__ == "__main__":
    main()
