"""On-disk shards of samples: one folder per shard, one ``.npy`` per field (stacked over samples).

Layout of a split folder::

    <root>/<split>/manifest.json          split settings (written first) and summary (when the run finishes)
    <root>/<split>/shard_00000/meta.json  count, field shapes/dtypes, per-sample metadata (JSON)
    <root>/<split>/shard_00000/<field>.npy  arrays of shape (count, ...)

A shard is written into a temporary sibling folder and renamed into place only when complete, so an
interrupted run never leaves a half shard under its final name; temporary folders are removed on the next
run. Arrays are opened memory-mapped, so a data set larger than RAM can be read lazily.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np

SHARD_FORMAT = 1
BLANK_LINES = 0.25  # an image with more of its rows (or columns) constant than this is reported as partly blank
SHARD_PREFIX = "shard_"
TMP_MARK = ".tmp-"


def shard_name(index: int) -> str:
    return f"{SHARD_PREFIX}{index:05d}"


def write_shard(path: str | Path, samples: list[dict], meta: list[dict], extra: dict | None = None) -> Path:
    """Write samples as one shard folder at ``path`` atomically.

    Args:
        path: final shard folder (must not exist yet; an existing one is replaced only after success).
        samples: list of dicts field -> array; every sample must have the same fields, shapes, dtypes.
        meta: per-sample JSON-serialisable metadata, same length as ``samples``.
        extra: shard-level JSON metadata.
    """
    path = Path(path)
    if not samples or len(samples) != len(meta):
        raise ValueError(f"write_shard {path}: need one meta entry per sample, got {len(samples)} / {len(meta)}")
    keys = sorted(samples[0])
    for k, s in enumerate(samples):
        if sorted(s) != keys:
            raise ValueError(f"write_shard {path}: sample {k} has fields {sorted(s)}, expected {keys}")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=path.name + TMP_MARK, dir=path.parent))
    try:
        fields = {}
        for key in keys:
            arr = np.stack([np.asarray(s[key]) for s in samples])
            np.save(tmp / f"{key}.npy", arr)
            fields[key] = {"shape": list(arr.shape[1:]), "dtype": arr.dtype.str}
        info = {"format": SHARD_FORMAT, "count": len(samples), "fields": fields, "samples": meta, **(extra or {})}
        (tmp / "meta.json").write_text(json.dumps(info))
        for f in tmp.iterdir():
            with open(f, "rb") as fh:
                os.fsync(fh.fileno())
        if path.exists():
            shutil.rmtree(path)
        os.rename(tmp, path)
    except OSError as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        raise OSError(exc.errno, f"{path}: could not write the shard ({exc.strerror or exc}); finished shards are "
                      "kept, free some space and rerun to continue") from exc
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return path


def remove_partial_shards(split_dir: str | Path) -> list[Path]:
    """Delete leftover temporary shard folders of an interrupted run; returns what was removed."""
    split_dir = Path(split_dir)
    removed = []
    if split_dir.is_dir():
        for p in split_dir.iterdir():
            if p.is_dir() and TMP_MARK in p.name:
                shutil.rmtree(p, ignore_errors=True)
                removed.append(p)
    return removed


def list_shards(split_dir: str | Path) -> list[Path]:
    """Complete shard folders of a split, in index order."""
    split_dir = Path(split_dir)
    if not split_dir.is_dir():
        return []
    return sorted(p for p in split_dir.iterdir() if p.is_dir() and p.name.startswith(SHARD_PREFIX)
                  and TMP_MARK not in p.name)


class Shard:
    """Read access to one shard folder; arrays are memory-mapped on first use.

    Raises:
        ValueError: naming the file, if ``meta.json`` or a field file is missing or inconsistent.
    """

    def __init__(self, path: str | Path):
        self.path = Path(path)
        meta_path = self.path / "meta.json"
        try:
            self.info = json.loads(meta_path.read_text())
        except FileNotFoundError as exc:
            raise ValueError(f"corrupt shard {self.path}: meta.json is missing") from exc
        except (OSError, json.JSONDecodeError) as exc:
            raise ValueError(f"corrupt shard {self.path}: cannot read meta.json ({exc})") from exc
        if not isinstance(self.info, dict) or self.info.get("format") != SHARD_FORMAT:
            raise ValueError(f"corrupt shard {meta_path}: unknown format {self.info.get('format')!r}")
        try:
            self.count = int(self.info["count"])
            self.fields = dict(self.info["fields"])
            self.samples = list(self.info["samples"])
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"corrupt shard {meta_path}: missing entry {exc}") from exc
        if len(self.samples) != self.count:
            raise ValueError(f"corrupt shard {meta_path}: {len(self.samples)} sample entries for count {self.count}")
        self._arrays: dict[str, np.ndarray] = {}

    def __len__(self) -> int:
        return self.count

    def array(self, key: str) -> np.ndarray:
        """Memory-mapped array (count, ...) of one field."""
        if key not in self._arrays:
            if key not in self.fields:
                raise KeyError(f"shard {self.path}: no field {key!r} (has {sorted(self.fields)})")
            f = self.path / f"{key}.npy"
            try:
                arr = np.load(f, mmap_mode="r")
            except FileNotFoundError as exc:
                raise ValueError(f"corrupt shard: {f} is missing") from exc
            except (OSError, ValueError) as exc:
                raise ValueError(f"corrupt shard: cannot read {f} ({exc})") from exc
            want = (self.count, *self.fields[key]["shape"])
            if arr.shape != want or arr.dtype.str != self.fields[key]["dtype"]:
                raise ValueError(f"corrupt shard: {f} has shape {arr.shape} {arr.dtype.str}, expected {want}")
            self._arrays[key] = arr
        return self._arrays[key]

    def get(self, i: int, keys=None) -> dict:
        """Sample ``i`` as a dict of (copied) numpy arrays plus its metadata under ``"meta"``.

        Raises:
            ValueError: naming the shard, the sample and the field, when a float field holds NaN or inf.
        """
        if not 0 <= i < self.count:
            raise IndexError(f"shard {self.path}: index {i} out of range [0, {self.count})")
        out = {k: np.array(self.array(k)[i]) for k in (keys or self.fields)}
        for k, v in out.items():
            if np.issubdtype(v.dtype, np.floating) and not np.isfinite(v).all():
                raise ValueError(f"corrupt shard {self.path}: {self.sample_name(i)}: {k} holds NaN or inf "
                                 f"({int((~np.isfinite(v)).sum())} values); regenerate the shard or remove it")
        out["meta"] = self.samples[i]
        return out

    def sample_name(self, i: int) -> str:
        """``"sample K (index N)"``: sample ``i`` of this shard with its data-set index where the metadata has it."""
        meta = self.samples[i] if 0 <= i < len(self.samples) else None
        index = meta.get("index") if isinstance(meta, dict) else None
        return f"sample {i}" + (f" (index {index})" if index is not None else "")

    def image_defects(self, key: str = "image") -> list[tuple[int, str]]:
        """``(i, why)`` for each sample whose ``key`` image is blank (one value everywhere) or partly blank (over
        ``BLANK_LINES`` of its rows or columns hold one value): what no render gives (every background carries
        pixel noise), but a damaged or truncated shard does. Reads the images once, shard by shard."""
        if key not in self.fields:
            return []
        images = self.array(key)
        if images.ndim != 4 or images.shape[0] == 0:
            return []
        out = []
        for start in range(0, images.shape[0], 64):  # bounded memory for large shards
            block = np.asarray(images[start:start + 64])
            lo_r, hi_r = block.min(axis=(2, 3)), block.max(axis=(2, 3))  # (b, H)
            lo_c, hi_c = block.min(axis=(1, 3)), block.max(axis=(1, 3))  # (b, W)
            for j in range(block.shape[0]):
                if int(lo_r[j].min()) == int(hi_r[j].max()):
                    out.append((start + j, f"its {key} is blank (every pixel {int(lo_r[j].min())})"))
                    continue
                rows = float(np.mean(lo_r[j] == hi_r[j]))
                cols = float(np.mean(lo_c[j] == hi_c[j]))
                if max(rows, cols) > BLANK_LINES:
                    what = "rows" if rows >= cols else "columns"
                    out.append((start + j, f"its {key} is partly blank ({100 * max(rows, cols):.0f} % of its "
                                           f"{what} hold one value)"))
        return out

    def validate(self) -> None:
        """Open every field once (raises ``ValueError`` naming the bad file)."""
        for key in self.fields:
            self.array(key)
