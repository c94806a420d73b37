"""How well the verdict (``mgt.inference.verdict.judge``) flags the photo chain's bad outputs, from the rows of
``scripts/eval_robust.py`` (prints figures; not a test).

    python scripts/eval_verdict.py runs/robust/all24.json [more.json ...] [--stage photo] [--split 12]
        [--factor 2.0] [--figures]

An output is *bad* when its Chamfer after ICP is over ``--factor`` x the median of the outputs judged together (the
issue's line: the verdict flags >= 90 % of them, and wrongly flags <= 10 % of the rest). Each row is judged again
with today's ``judge`` from the figures the run kept (``row[stage]["figures"]``), so a threshold change is measured
without running the chain again; rows without figures (older runs) are judged by the verdict they carried.
``--split N`` reports the samples with index < N ("tune") and >= N ("report") apart, each against its own median:
choose thresholds on the first, report the second. ``--figures`` prints, for every figure, its range over the bad
and the good outputs and the single threshold that flags most bad ones while wrongly flagging <= 10 % of the good.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def load_rows(paths: list[str], stage: str) -> list[dict]:
    """[{condition, index, chamfer_icp, verdict, figures}] of every row whose ``stage`` ran."""
    rows = []
    for path in paths:
        data = json.loads(Path(path).read_text())
        for cond, res in data["conditions"].items():
            for r in res["rows"]:
                st = r.get(stage)
                if not isinstance(st, dict) or "chamfer_icp" not in st:
                    continue
                rows.append({"condition": cond, "index": int(r["index"]), "chamfer_icp": float(st["chamfer_icp"]),
                             "verdict": st.get("verdict"), "figures": st.get("figures"),
                             "on_target": st.get("on_target")})
    return rows


def judged(rows: list[dict]) -> list[str]:
    """Today's verdict of each row (its kept verdict where it has no figures)."""
    from mgt.inference.verdict import judge

    return [judge(dict(r["figures"]))["verdict"] if r["figures"] is not None else (r["verdict"] or "ok")
            for r in rows]


def score(rows: list[dict], verdicts: list[str], factor: float) -> dict:
    """Recall over the bad outputs and the false-flag rate over the good ones, with counts."""
    ch = np.array([r["chamfer_icp"] for r in rows])
    bad = ch > factor * float(np.median(ch))
    flagged = np.array([v != "ok" for v in verdicts])
    return {"n": len(rows), "median_cm": float(np.median(ch)), "bad": int(bad.sum()),
            "caught": int((bad & flagged).sum()), "good": int((~bad).sum()), "false_flags": int((~bad & flagged).sum()),
            "recall": float((bad & flagged).sum() / max(bad.sum(), 1)),
            "false_rate": float((~bad & flagged).sum() / max((~bad).sum(), 1)), "bad_mask": bad, "flagged": flagged}


def report(name: str, rows: list[dict], factor: float) -> dict:
    verdicts = judged(rows)
    s = score(rows, verdicts, factor)
    print(f"\n== {name}: {s['n']} outputs, median Chamfer after ICP {s['median_cm']:.2f} cm; bad (> {factor:g} x): "
          f"{s['bad']}; flagged {s['caught']} of them ({s['recall']:.0%}; asked >= 90 %), wrongly {s['false_flags']} "
          f"of {s['good']} others ({s['false_rate']:.0%}; asked <= 10 %)")
    conds = sorted({r["condition"] for r in rows})
    print(f"{'condition':18s} {'n':>3s} {'bad':>4s} {'caught':>6s} {'false':>6s}  missed (index: Chamfer cm)")
    for c in conds:
        k = [i for i, r in enumerate(rows) if r["condition"] == c]
        missed = [f"{rows[i]['index']}: {rows[i]['chamfer_icp']:.1f}" for i in k
                  if s["bad_mask"][i] and not s["flagged"][i]]
        print(f"{c:18s} {len(k):3d} {int(s['bad_mask'][k].sum()):4d} {int((s['bad_mask'] & s['flagged'])[k].sum()):6d} "
              f"{int((~s['bad_mask'] & s['flagged'])[k].sum()):6d}  {', '.join(missed)}")
    return s


def figure_table(rows: list[dict], s: dict) -> None:
    """Each figure's spread over the bad / good outputs and its best single threshold (<= 10 % false flags)."""
    have = [i for i, r in enumerate(rows) if r["figures"] is not None]
    names = sorted({k for i in have for k in rows[i]["figures"]})
    bad = s["bad_mask"]
    print(f"\n{'figure':34s} {'bad: p10 / median / p90':>26s} {'good: p10 / median / p90':>26s}   best single rule")
    for name in names:
        vals = np.array([rows[i]["figures"].get(name, np.nan) for i in have], dtype=np.float64)
        b, g = vals[bad[have]], vals[~bad[have]]
        b, g = b[np.isfinite(b)], g[np.isfinite(g)]
        if len(b) == 0 or len(g) == 0:
            continue
        best = None
        for side in ("above", "below"):
            for t in np.unique(np.concatenate([b, g])):
                fb = (b > t) if side == "above" else (b < t)
                fg = (g > t) if side == "above" else (g < t)
                if fg.mean() <= 0.10 and (best is None or fb.sum() > best[0]):
                    best = (int(fb.sum()), side, float(t), float(fg.mean()))
        q = lambda x: " / ".join(f"{v:.3g}" for v in np.percentile(x, [10, 50, 90]))  # noqa: E731
        rule = "" if best is None or best[0] == 0 else \
            f"{best[1]} {best[2]:.3g}: {best[0]}/{len(b)} bad, {best[3]:.0%} good"
        print(f"{name:34s} {q(b):>26s} {q(g):>26s}   {rule}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("runs", nargs="+", help="JSON files of scripts/eval_robust.py --out")
    ap.add_argument("--stage", default="photo", help="photo, fit or network")
    ap.add_argument("--split", type=int, default=None, help="index < N: tune, >= N: report, judged apart")
    ap.add_argument("--factor", type=float, default=2.0, help="bad: Chamfer after ICP over this x the median")
    ap.add_argument("--figures", action="store_true", help="per-figure spreads and best single thresholds")
    args = ap.parse_args()
    for path in args.runs:
        if not Path(path).is_file():
            raise SystemExit(f"{path}: no such file")
    rows = load_rows(args.runs, args.stage)
    if not rows:
        raise SystemExit(f"no {args.stage} outputs in {args.runs}")
    parts = ([("all", rows)] if args.split is None else
             [("tune", [r for r in rows if r["index"] < args.split]),
              ("report", [r for r in rows if r["index"] >= args.split])])
    for name, part in parts:
        if not part:
            print(f"\n== {name}: no outputs")
            continue
        s = report(name, part, args.factor)
        if args.figures:
            figure_table(part, s)


if __name__ == "__main__":
    main()
