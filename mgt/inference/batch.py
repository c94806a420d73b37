"""Many photos in one process: ``run_batch(inputs, out_dir) -> BatchReport``; ``mgt reconstruct A B C --out OUT``.

    >>> from mgt.inference.batch import run_batch
    >>> rep = run_batch(["photos/"], "outputs")          # a folder, files or glob patterns
    >>> rep.counts                                       # {"done": 9, "skipped": 0, "failed": 1}

What it does, per input, in the order of ``collect_inputs`` (folders sorted by name, glob matches sorted, files as
given, each file once):

- the photo pipeline (``mgt.inference.pipeline.PhotoPipeline``: detect, body fit, network, fit to the image), with
  the network's weights loaded once for the whole batch;
- its files in ``OUT/<name>/`` (``name``: the file's stem, made unique with ``-2``, ``-3`` ... in input order), first
  written into a hidden staging folder beside it, finished with the done marker ``OUT/<name>/done.json`` and only
  then renamed into place: a folder under its final name is always complete;
- one row of the summary, ``OUT/summary.csv`` and ``OUT/summary.json`` (status, verdict, warnings, stage times),
  rewritten atomically after every input: a killed batch leaves a valid summary of what it finished.

A rerun skips every input whose folder holds a done marker of the same file (its SHA-256) made with the same
options, and redoes the others (leftovers of a killed run are removed first). An input that fails (no person found,
an unreadable file) is a ``failed`` row with its error, and the batch goes on; it is tried again on a rerun.

Overlap (``overlap=True``, >= 2 cores; spawned: two inputs or more to do): one worker process runs the front end (read,
detect, body fit; one torch thread) of the inputs ahead while this process runs the network, the fit to the image
and the files of the current one (the other core). The worker is forked where ``mgt.inference.forked.can_fork``
allows it (a fresh command: torch not imported yet), else started with ``spawn`` (which runs the calling script's
main module again in the worker: a script needs the usual ``if __name__ == "__main__":`` guard). Should the worker
die or fail to start, the remaining inputs run here. Torch runs on one thread (``TORCH_THREADS``): the meshes are
those of one ``OMP_NUM_THREADS=1 mgt reconstruct`` per input, on any machine, in a Ray task as here.

``video_batch`` is ``mgt video A B C --out OUT`` on the same machinery (``VIDEOS``: the inputs are videos, the summary
says frames, seconds and frames/s): each video's folder is written in place by the single-video command, which
resumes inside an unfinished video, and is marked done last.

``run_batch(..., ray="local" | ADDRESS)`` spreads chunks of the inputs over a Ray cluster instead (``ray_chunks``;
``docs/cluster.md``): each chunk is one task (retried when its worker dies), writing the same folders and markers.

Imports no torch at the top (the worker is forked before this process imports it).
"""

from __future__ import annotations

import csv
import glob
import io
import json
import os
import pickle
import queue
import re
import shutil
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

from mgt.inference import forked
from mgt.io import _UMASK, IMAGE_SUFFIXES, atomic_write, sha256_file

DONE_MARKER = "done.json"  # written last into an input's folder: the folder is finished
SUMMARY_CSV, SUMMARY_JSON = "summary.csv", "summary.json"
STATUSES = ("done", "skipped", "failed", "pending")  # "skipped": finished by an earlier run
TIME_COLUMNS = ("detect", "fit_body", "network", "fit", "refine", "total")  # seconds; missing stages are blank
CSV_COLUMNS = ("input", "output", "status", "verdict", "warnings", "error",
               *(f"{stage}_s" for stage in TIME_COLUMNS))
_GLOB_CHARS = re.compile(r"[*?\[]")
# Torch threads of a batch's stages, whatever the machine: the fit to the image depends on the thread count (~1 cm
# on the astronaut between 1 and 2 threads), and a batch gives the same meshes here, in a Ray task and on a cluster
# (those of `OMP_NUM_THREADS=1 mgt reconstruct`); more cores serve more inputs at once (``--ray``)
TORCH_THREADS = 1
_LEFTOVER = ".partial-", ".old-"  # staging and replaced folders of an input (hidden: their names start with ".")
# a folder's videos, for `mgt video FOLDER` (a file named as such may have any suffix OpenCV reads)
VIDEO_SUFFIXES = (".mp4", ".mov", ".avi", ".mkv", ".webm", ".m4v", ".mpg", ".mpeg", ".wmv", ".flv", ".3gp", ".ts",
                  ".mts", ".m2ts", ".ogv")
VIDEO_CSV_COLUMNS = ("input", "output", "status", "frames", "seconds", "frames_per_s", "error")


def _blank(value, fmt: str = "{}") -> str:
    return "" if value is None else fmt.format(value)


def _photo_cells(r: dict) -> list:
    """A photo row's ``CSV_COLUMNS`` cells (stage times in seconds, missing ones blank)."""
    t = r.get("times_s") or {}
    return [r["input"], r["output"], r["status"], r.get("verdict") or "", "; ".join(r.get("warnings") or []),
            r.get("error") or "", *(_blank(t.get(s), "{:.3f}") for s in TIME_COLUMNS)]


def _video_cells(r: dict) -> list:
    """A video row's ``VIDEO_CSV_COLUMNS`` cells."""
    return [r["input"], r["output"], r["status"], _blank(r.get("frames")), _blank(r.get("seconds"), "{:.3f}"),
            _blank(r.get("frames_per_s"), "{:.3f}"), r.get("error") or ""]


@dataclass(frozen=True)
class InputKind:
    """What a batch's inputs are: their ``noun`` (messages, the progress bar's unit), the ``suffixes`` of a folder's
    files that count, and the summary table (``columns`` of summary.csv, ``cells(row)`` filling one line)."""

    noun: str
    suffixes: tuple[str, ...]
    columns: tuple[str, ...]
    cells: Callable[[dict], list]


PHOTOS = InputKind("image", tuple(IMAGE_SUFFIXES), CSV_COLUMNS, _photo_cells)
VIDEOS = InputKind("video", VIDEO_SUFFIXES, VIDEO_CSV_COLUMNS, _video_cells)


# ----------------------------------------------------------------------------------------------------- the inputs


def _is_glob(spec: str) -> bool:
    return bool(_GLOB_CHARS.search(spec)) and not os.path.exists(spec)


def is_batch(specs: list[str]) -> bool:
    """Whether ``specs`` (the command's image arguments) ask for a batch: several of them, a folder or a glob
    pattern. One plain file (existing or not) is the single-image command."""
    return len(specs) != 1 or os.path.isdir(specs[0]) or _is_glob(specs[0])


def collect_inputs(specs: list[str], kind: InputKind = PHOTOS) -> list[Path]:
    """The input files named by ``specs``: files as given, a folder's files of ``kind`` (images by default: the
    suffixes ``mgt.io.IMAGE_SUFFIXES``; ``VIDEOS``: ``VIDEO_SUFFIXES``; sorted by name, not recursive), a glob
    pattern's matches of that kind (sorted; ``**`` recurses); each file once (the first time it is named).

    Raises:
        ValueError: nothing given, a folder without such files or a pattern without matches (naming it).
        FileNotFoundError: a file that does not exist.
    """
    noun, suffixes = kind.noun, kind.suffixes
    if not specs:
        raise ValueError(f"{noun}s: give at least one {noun}, folder or glob pattern")
    found: list[Path] = []
    for spec in specs:
        text = str(spec)
        if os.path.isdir(text):
            files = sorted(p for p in Path(text).iterdir() if p.is_file() and p.suffix.lower() in suffixes)
            if not files:
                raise ValueError(f"{text}: a folder without {noun}s ({', '.join(suffixes)})")
        elif _is_glob(text):
            files = sorted(Path(p) for p in glob.glob(text, recursive=True)
                           if os.path.isfile(p) and Path(p).suffix.lower() in suffixes)
            if not files:
                raise ValueError(f"{text}: the pattern matches no {noun} file")
        elif os.path.isfile(text):
            files = [Path(text)]
        else:
            raise FileNotFoundError(f"{text}: no such {noun}, folder or pattern")
        found.extend(files)
    seen: set[str] = set()
    unique = []
    for p in found:
        key = os.path.realpath(p)
        if key not in seen:
            seen.add(key)
            unique.append(p)
    return unique


def output_names(paths: list[Path]) -> list[str]:
    """One folder name per input: its stem, with ``-2``, ``-3`` ... for a stem seen before (case-insensitively, for
    file systems that ignore case), in input order. A stem that would be hidden (starts with ".") gets a "_"."""
    taken: set[str] = set()
    names = []
    for p in paths:
        stem = p.stem if not p.stem.startswith(".") else "_" + p.stem
        name, k = stem, 1
        while name.lower() in taken or name.lower() in (SUMMARY_CSV, SUMMARY_JSON):
            k += 1
            name = f"{stem}-{k}"
        taken.add(name.lower())
        names.append(name)
    return names


@dataclass(frozen=True)
class BatchItem:
    """One input of a batch: its file and its output folder's name (under the batch's output folder)."""

    source: str
    name: str


def plan(specs: list[str], kind: InputKind = PHOTOS) -> list[BatchItem]:
    """``collect_inputs`` (of ``kind``) with ``output_names``: the batch's items, in order."""
    paths = collect_inputs(specs, kind)
    return [BatchItem(str(p), n) for p, n in zip(paths, output_names(paths), strict=True)]


# ---------------------------------------------------------------------------------------------------- the options


def options_fingerprint(options: dict, paths: tuple[str, ...] = ()) -> dict:
    """``options`` as JSON values, those named in ``paths`` (file paths, where given) made absolute: what a done
    marker records, so that an input finished with other options is redone."""
    d = dict(options)
    for key in paths:
        if isinstance(d.get(key), (str, os.PathLike)):
            d[key] = os.path.abspath(d[key])
    return json.loads(json.dumps(d))


@dataclass
class BatchOptions:
    """What every input of a batch is reconstructed with (one ``mgt reconstruct`` per input with these flags).

    weights / normal_weights: the network's and the normal estimator's weights (None: the shipped ones); fit /
    refine: the fit to the image and the normal-map stage; depth_uncertainty: the fit's ``depth_sigma_rel`` (None:
    the photo default); camera: one camera (JSON path or dict) for every input (None: a field-of-view guess);
    person_index / phenotype: as for ``PhotoPipeline.run`` (phenotype as [(name, value)] pairs); overlay: write the
    overlay PNGs; max_people: how many people the detector looks for.
    """

    weights: str | None = None
    normal_weights: str | None = None
    fit: bool = True
    refine: bool = False
    depth_uncertainty: float | None = None
    camera: str | dict | None = None
    person_index: int | None = None
    phenotype: list | None = None
    overlay: bool = True
    max_people: int = 4

    def fingerprint(self) -> dict:
        """The options as JSON values (file paths absolute): a done marker made with other ones is redone."""
        d = asdict(self)
        if d["phenotype"] is not None:
            d["phenotype"] = [[str(k), float(v)] for k, v in d["phenotype"]]
        return options_fingerprint(d, ("weights", "normal_weights", "camera"))

    def pipeline(self):
        """The ``PhotoPipeline`` of these options (no weights loaded yet). Imports torch only for
        ``depth_uncertainty``."""
        from mgt.inference.pipeline import PhotoPipeline

        fit_cfg = None
        if self.depth_uncertainty is not None:
            from dataclasses import replace

            from mgt.inference.photo import photo_fit_config

            fit_cfg = replace(photo_fit_config(), depth_sigma_rel=float(self.depth_uncertainty))
        return PhotoPipeline(self.weights, normal_weights=self.normal_weights, fit=self.fit, refine=self.refine,
                             fit_cfg=fit_cfg, max_people=self.max_people)


# ------------------------------------------------------------------------------------- folders, markers, summary


def _marker(folder: Path) -> dict | None:
    try:
        data = json.loads((folder / DONE_MARKER).read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def finished(out_dir: Path, item: BatchItem, fingerprint: dict, digest: str | None = None) -> dict | None:
    """The done marker of ``item`` in ``out_dir`` when it is of the same file (SHA-256) and options, else None."""
    mark = _marker(Path(out_dir) / item.name)
    if mark is None or mark.get("options") != fingerprint:
        return None
    try:
        digest = digest or sha256_file(item.source)
    except OSError:
        return None
    return mark if mark.get("sha256") == digest else None


def remove_leftovers(out_dir: Path, name: str) -> list[Path]:
    """Remove the staging and replaced folders that a killed run left for the input folder ``name``."""
    gone = []
    for p in Path(out_dir).glob(f".{glob.escape(name)}.*"):
        rest = p.name[len(name) + 1:]
        if p.is_dir() and any(rest.startswith(mark) and len(rest) == len(mark) + 8 for mark in _LEFTOVER):
            shutil.rmtree(p, ignore_errors=True)
            gone.append(p)
    return gone


def _swap_in(staging: Path, final: Path) -> None:
    """Rename the finished ``staging`` folder to ``final``; an earlier ``final`` is moved aside first and removed
    after (a kill in between leaves no ``final``, so the input is redone)."""
    old = None
    if final.exists():
        old = Path(tempfile.mkdtemp(prefix=f".{final.name}{_LEFTOVER[1]}", dir=final.parent))
        os.rmdir(old)
        os.rename(final, old)
    os.chmod(staging, 0o777 & ~_UMASK)  # mkdtemp makes 0700 folders; give the usual permissions
    os.rename(staging, final)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def _row(item: BatchItem, status: str, **extra) -> dict:
    row = {"input": item.source, "output": item.name, "status": status, "verdict": None, "warnings": [],
           "error": None, "times_s": {}}
    row.update(extra)
    return row


def write_summary(out_dir: Path, rows: list[dict], meta: dict, kind: InputKind = PHOTOS) -> tuple[Path, Path]:
    """``summary.json`` (the batch's settings and every row) and ``summary.csv`` (one line per input: ``kind``'s
    columns, times in seconds), each written atomically."""
    out_dir = Path(out_dir)
    counts = {s: sum(r["status"] == s for r in rows) for s in STATUSES}
    doc = json.dumps({**meta, "counts": counts, "inputs": rows}, indent=1) + "\n"
    js = atomic_write(out_dir / SUMMARY_JSON, lambda tmp: Path(tmp).write_text(doc))
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(kind.columns)
    for r in rows:
        w.writerow(kind.cells(r))
    text = buf.getvalue()
    cs = atomic_write(out_dir / SUMMARY_CSV, lambda tmp: Path(tmp).write_text(text))
    return cs, js


def _moved(path, staging: Path, to: Path) -> str:
    """``path`` under ``to`` instead of ``staging`` (as it is when it lies elsewhere)."""
    try:
        return str(to / Path(path).relative_to(staging))
    except ValueError:
        return str(path)


def _marker_text(item: BatchItem, digest: str, fingerprint: dict, row: dict) -> str:
    """The done marker's JSON: the input (absolute path, SHA-256), the options, its summary row, the time."""
    return json.dumps({"source": os.path.abspath(item.source), "sha256": digest, "options": fingerprint,
                       "row": row, "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z")}, indent=1) + "\n"


def mark_done(out_dir: Path, item: BatchItem, fingerprint: dict, digest: str, row: dict) -> Path:
    """Write ``item``'s done marker (atomically) into its folder ``out_dir/<name>/``, written in place: for inputs
    whose own command writes the folder (and resumes in it), as ``mgt video`` does. ``unmark`` first."""
    text = _marker_text(item, digest, fingerprint, row)
    return atomic_write(Path(out_dir) / item.name / DONE_MARKER, lambda tmp: Path(tmp).write_text(text))


def unmark(out_dir: Path, item: BatchItem) -> None:
    """Remove ``item``'s done marker (of other options or another file) before its folder is redone in place: a
    batch killed meanwhile must not find it finished."""
    (Path(out_dir) / item.name / DONE_MARKER).unlink(missing_ok=True)


def commit_item(out_dir: Path, item: BatchItem, fingerprint: dict, digest: str, write) -> dict:
    """Write ``item``'s folder: ``write(staging) -> (files {kind: path}, row fields)`` into a hidden staging folder,
    the done marker (file digest, options, row) last, then the folder renamed into place. Returns the row
    ("done", its files relative to ``out_dir``)."""
    out_dir = Path(out_dir)
    remove_leftovers(out_dir, item.name)
    staging = Path(tempfile.mkdtemp(prefix=f".{item.name}{_LEFTOVER[0]}", dir=out_dir))
    try:
        files, fields = write(staging)
        row = _row(item, "done", **fields,
                   files={k: _moved(p, staging, Path(item.name)) for k, p in files.items()})
        mark = _marker_text(item, digest, fingerprint, row)
        atomic_write(staging / DONE_MARKER, lambda tmp: Path(tmp).write_text(mark))
        _swap_in(staging, out_dir / item.name)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return row


def save_item(pipe, out, out_dir: Path, item: BatchItem, options: BatchOptions, digest: str) -> dict:
    """Write ``out`` (a ``PhotoPipeline`` result) as ``item``'s folder (``commit_item``), the report's file paths
    made final. Returns the summary row ("done")."""
    final = Path(out_dir) / item.name

    def write(staging: Path):
        files = pipe.save(out, staging, overlay=options.overlay)
        report_path = files.get("report")
        if report_path is not None:  # the report names its files: under the final folder, not the staging one
            rep = json.loads(Path(report_path).read_text())
            if isinstance(rep.get("files"), dict):
                rep["files"] = {k: _moved(v, staging, final) for k, v in rep["files"].items()}
                text = json.dumps(rep, indent=2)
                atomic_write(report_path, lambda tmp: Path(tmp).write_text(text))
        v = out.verdict or {}
        return files, {"verdict": v.get("verdict"), "warnings": list(v.get("reasons", [])),
                       "times_s": {k: round(float(t), 4) for k, t in out.timings.items()}}

    return commit_item(out_dir, item, options.fingerprint(), digest, write)


# -------------------------------------------------------------------------------------- the front-end worker


def _front_end(body, detector, image_path: str, options: BatchOptions, phenotype):
    """Read, detect and fit the body of one input (what ``PhotoPipeline.run`` does before the network):
    (image, ``PhotoBody``)."""
    from mgt.detect.detector import PHOTO_HINT, detect_photo, pick_person
    from mgt.inference.photo import photo_body
    from mgt.io import read_image

    img = read_image(image_path, image_path)
    people, seconds = detect_photo(img, options.person_index, name=image_path, max_people=options.max_people,
                                   detector=detector)
    pick_person(people, options.person_index, image_path, PHOTO_HINT)
    front = photo_body(body, img, people, camera=options.camera, person_index=options.person_index,
                       name=image_path, phenotype=phenotype, detect_s=seconds)
    return img, front


def _send(conn, message) -> None:
    try:
        data = pickle.dumps(message, protocol=pickle.HIGHEST_PROTOCOL)
    except Exception as exc:  # noqa: BLE001 - an exception or value that does not pickle: said as text
        data = pickle.dumps((message[0], "error", RuntimeError(f"{type(exc).__name__}: {exc}")))
    conn.send_bytes(data)


def _worker(jobs, results, options: BatchOptions, close: tuple = ()) -> None:
    """The front-end process: (k, path) from ``jobs`` -> (k, "value", (image, PhotoBody)) or (k, "error", exc) to
    ``results``, until ``None`` or the parent's end closes."""
    for end in close:  # the parent's ends, inherited by a fork: a parent's death then ends this loop
        end.close()
    import torch

    torch.set_num_threads(1)  # the parent has the other core
    from mgt.body import get_body_model
    from mgt.body.labels import phenotype_vector
    from mgt.detect.detector import PoseDetector
    from mgt.inference.photo import PHOTO_BODY_MODEL

    try:
        body = get_body_model(PHOTO_BODY_MODEL)
        body.keypoint_regressor()
        detector = PoseDetector(threads=1)
        phenotype = phenotype_vector(options.phenotype, body.phenotype_labels)
    except Exception as exc:  # noqa: BLE001 - every input fails the same way: said once per input
        body = None
        setup_error = exc
    try:
        while True:
            try:
                job = pickle.loads(jobs.recv_bytes())
            except EOFError:
                break
            if job is None:
                break
            k, path = job
            if body is None:
                _send(results, (k, "error", setup_error))
                continue
            try:
                _send(results, (k, "value", _front_end(body, detector, path, options, phenotype)))
            except Exception as exc:  # noqa: BLE001 - the input's failure, for its row
                _send(results, (k, "error", exc))
    except OSError:  # the parent is gone
        pass
    finally:
        results.close()


class FrontEndWorker:
    """A process that runs the front end of the inputs ahead (``_worker``); ``submit(k, path)`` then ``get(k)``.

    A reader thread drains the results pipe as they come, so the worker never waits on a full pipe while this
    process is busy. ``alive`` turns False when the worker dies; ``get`` then raises ``RuntimeError``."""

    def __init__(self, options: BatchOptions, method: str):
        import multiprocessing as mp

        ctx = mp.get_context(method)
        self.method = method
        job_out, self._jobs = ctx.Pipe(duplex=False)
        self._results, res_in = ctx.Pipe(duplex=False)
        ends = (self._jobs, self._results) if method == "fork" else ()
        self._process = ctx.Process(target=_worker, args=(job_out, res_in, options, ends), daemon=True,
                                    name="mgt-batch-front-end")
        self._process.start()
        job_out.close()
        res_in.close()
        self._got: dict[int, tuple] = {}
        self._inbox: queue.SimpleQueue = queue.SimpleQueue()
        self.alive = True
        self._reader = threading.Thread(target=self._read, daemon=True, name="mgt-batch-results")
        self._reader.start()

    def _read(self) -> None:
        try:
            while True:
                self._inbox.put(pickle.loads(self._results.recv_bytes()))
        except (EOFError, OSError):
            self._inbox.put(None)
        except Exception as exc:  # noqa: BLE001 - a result that does not unpickle here
            self._inbox.put(("?", "error", RuntimeError(f"the front-end worker's result: {exc}")))
            self._inbox.put(None)

    def submit(self, k: int, path: str) -> None:
        self._jobs.send_bytes(pickle.dumps((k, path)))

    def get(self, k: int) -> tuple[str, object]:
        """("value", (image, PhotoBody)) or ("error", exception) of input ``k``."""
        while k not in self._got:
            msg = self._inbox.get() if self.alive else None
            if msg is None:
                self.alive = False
                self._process.join(timeout=5)
                raise RuntimeError(f"the front-end worker process ended (exit code {self._process.exitcode})")
            self._got[msg[0]] = msg[1:]
        return self._got.pop(k)

    def close(self) -> None:
        try:
            self._jobs.send_bytes(pickle.dumps(None))
        except OSError:
            pass
        self._jobs.close()
        self._process.join(timeout=10)
        if self._process.is_alive():
            self._process.terminate()
            self._process.join(timeout=10)
        self._results.close()


def _worker_method(overlap: bool, todo: int) -> str | None:
    """How to start the front-end worker: "fork" (cheap: even for one input, whose front end then runs while the
    weights load), "spawn" (a new interpreter: for two inputs or more) or None (everything here)."""
    if not overlap or todo < 1 or forked._cores() < 2 or os.environ.get("MGT_FORK", "1") == "0":
        return None
    if forked.can_fork():
        return "fork"
    return "spawn" if todo >= 2 else None


# -------------------------------------------------------------------------------------------------- the runner


@dataclass
class BatchReport:
    """What ``run_batch`` did: one row per input (``summary.json``'s "inputs"), the summary files, the counts,
    the wall time and where the front end ran ("worker process (fork)", "this process", "ray")."""

    rows: list[dict]
    summary_csv: Path
    summary_json: Path
    seconds: float
    front_end: str
    counts: dict = field(default_factory=dict)


def _network_stage(pipe, img, front, options: BatchOptions, name: str, t_front: float):
    """The network, fit and refinement of one input whose front end ran elsewhere (``PhotoPipeline.run``'s second
    half, with the same timings and report)."""
    recon = pipe.reconstructor
    if front.body_model != recon.body_model.name:  # other weights' body model: fitted again here, as run() does
        from mgt.body.labels import phenotype_vector
        from mgt.inference.photo import photo_body

        front = photo_body(recon.body_model, img, front.people, camera=options.camera,
                           person_index=options.person_index, name=name,
                           phenotype=phenotype_vector(options.phenotype, recon.body_model.phenotype_labels),
                           detect_s=front.seconds["detect"])
    # (the pipeline's own second half: this module belongs to the pipeline's package)
    return pipe._network_and_fit(recon, img, front, None, time.perf_counter() - t_front)


def _error_text(exc: Exception) -> str:
    """An input's error for its row: the library's text (it names the input), the type for an unexpected kind."""
    text = str(exc)
    if text.startswith("phenotype "):
        return "--" + text
    return text if isinstance(exc, (ValueError, OSError)) else f"{type(exc).__name__}: {text}"


def run_items(items: list[BatchItem], out_dir, options: BatchOptions, overlap: bool = True,
              on_row=None) -> tuple[list[dict], str]:
    """Reconstruct ``items`` into ``out_dir`` (their folders replaced); ``on_row(k, row)`` after each. Returns
    (rows, where the front end ran). The engine of ``run_batch`` and of each Ray task.

    ``overlap``: the front end in a worker process (``FrontEndWorker``) where possible; else each input runs
    ``PhotoPipeline.run`` here. Torch runs on one thread throughout, here as in the worker (``TORCH_THREADS``)."""
    out_dir = Path(out_dir)
    method = _worker_method(overlap, len(items))
    worker = FrontEndWorker(options, method) if method else None  # forked before anything here imports torch
    where = f"worker process ({method})" if worker else "this process"
    ahead = 2  # inputs handed to the worker beyond the current one
    rows: list[dict] = []
    threads = None
    try:
        pipe = options.pipeline()
        pipe.overlap = False  # the pipeline's own fork: the worker does better, and a Ray worker must not fork
        if worker is not None:
            for k in range(min(ahead + 1, len(items))):
                worker.submit(k, items[k].source)
        import torch  # (after the fork)

        threads = torch.get_num_threads()
        torch.set_num_threads(TORCH_THREADS)
        for k, item in enumerate(items):
            t0 = time.perf_counter()
            try:
                digest = sha256_file(item.source)
                out = None
                if worker is not None and worker.alive:
                    try:
                        kind, value = worker.get(k)
                    except RuntimeError as exc:  # the worker died: this input and the rest run here
                        kind = None
                        where += f", then this process from input {k} ({exc})"
                    if k + ahead + 1 < len(items) and worker.alive:
                        worker.submit(k + ahead + 1, items[k + ahead + 1].source)
                    if kind == "error":
                        raise value
                    if kind == "value":
                        img, front = value
                        pipe.last_front_end = where
                        out = _network_stage(pipe, img, front, options, item.source, sum(front.seconds.values()))
                if out is None:
                    out = pipe.run(item.source, camera=options.camera, person_index=options.person_index,
                                   phenotype=options.phenotype, name=item.source)
                row = save_item(pipe, out, out_dir, item, options, digest)
            except (ValueError, OSError, RuntimeError) as exc:
                row = _row(item, "failed", error=_error_text(exc), times_s={"total": time.perf_counter() - t0})
            rows.append(row)
            if on_row is not None:
                on_row(k, row)
    finally:
        if worker is not None:
            worker.close()
        if threads is not None:
            import torch

            torch.set_num_threads(threads)
    return rows, where


def run_batch(specs: list[str], out_dir, options: BatchOptions | None = None, overlap: bool = True,
              progress: bool = True, ray: str | None = None, chunk: int | None = None) -> BatchReport:
    """Reconstruct every image named by ``specs`` into ``out_dir`` (see the module docstring); resumes a killed run.

    Args:
        specs: image files, folders and glob patterns (``collect_inputs``).
        out_dir: the batch's folder: ``<name>/`` per input, ``summary.csv``, ``summary.json``.
        options: ``BatchOptions`` (default: the photo defaults).
        overlap: the front end of the inputs ahead in a worker process (see the module docstring).
        progress: a progress bar over the inputs (stderr).
        ray: None (this machine), ``"local"`` (a local Ray cluster) or a Ray address (``ray_chunks``).
        chunk: inputs per Ray task (default: about four tasks per CPU of the cluster).
    Returns:
        the ``BatchReport``.
    Raises:
        ValueError / FileNotFoundError: a bad input spec (``collect_inputs``), or ``ray`` asked for without Ray
        installed (one line naming the extra).
    """
    options = options or BatchOptions()
    if ray is not None:
        from mgt.data.generate import ray_module

        ray_module()  # not installed: one line naming the extra, before anything is written

    def runner(todo: list[BatchItem], out: Path, on_row) -> str:
        if ray is not None:
            ray_chunks(todo, out, options, ray, on_row=on_row, chunk=chunk)
            return "ray"
        return run_items(todo, out, options, overlap=overlap, on_row=on_row)[1]

    return batch_over(specs, out_dir, options.fingerprint(), runner, progress, "reconstruct")


def batch_over(specs: list[str], out_dir, fingerprint: dict, runner, progress: bool = True,
               what: str = "reconstruct", kind: InputKind = PHOTOS) -> BatchReport:
    """The batch machinery of any per-input command: plan ``specs`` (inputs of ``kind``), skip the inputs finished
    with ``fingerprint``, ``runner(items, out_dir, on_row) -> where`` on the rest (calling ``on_row(k, row)`` after
    each), the summary (``kind``'s table) rewritten after each row, a progress bar named ``what``; one batch at a
    time writes into ``out_dir`` (its ``OutputLock``: a second one is an ``OSError`` naming the folder)."""
    from mgt.outputs import OutputLock

    items = plan(specs, kind)
    out_dir = Path(out_dir)
    # one batch at a time per folder: a second one would rewrite the summary with its own rows only
    with OutputLock(out_dir, what):
        return _batch_over(items, out_dir, fingerprint, runner, progress, what, kind)


def _batch_over(items: list[BatchItem], out_dir: Path, fingerprint: dict, runner, progress: bool, what: str,
                kind: InputKind) -> BatchReport:
    """``batch_over`` under the folder's lock."""
    from tqdm import tqdm

    t0 = time.perf_counter()
    rows: list[dict] = []
    todo: list[int] = []
    for k, item in enumerate(items):
        mark = finished(out_dir, item, fingerprint)
        if mark is not None:
            rows.append({**_row(item, "skipped"), **{key: mark["row"].get(key) for key in mark["row"]
                                                     if key not in ("input", "output", "status")}})
        else:
            rows.append(_row(item, "pending"))
            todo.append(k)
    meta = {"command": what, "out_dir": str(out_dir.resolve()), "options": fingerprint,
            "started": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
    write_summary(out_dir, rows, meta, kind)
    bar = tqdm(total=len(items), initial=len(items) - len(todo), unit=kind.noun, desc=what, disable=not progress)
    lock = threading.Lock()

    def on_row(k: int, row: dict) -> None:
        with lock:
            rows[todo[k]] = row
            write_summary(out_dir, rows, meta, kind)
            bar.update(1)

    where = "nothing to do"
    try:
        if todo:
            where = runner([items[k] for k in todo], out_dir, on_row)
    finally:
        bar.close()
    seconds = time.perf_counter() - t0
    meta.update(seconds=round(seconds, 3), front_end=where)
    cs, js = write_summary(out_dir, rows, meta, kind)
    counts = {s: sum(r["status"] == s for r in rows) for s in STATUSES}
    return BatchReport(rows=rows, summary_csv=cs, summary_json=js, seconds=seconds, front_end=where, counts=counts)


def _detections_writer(image, people: list, overlay: bool, fields: dict):
    from mgt.detect.formats import write_detections

    return lambda staging: (write_detections(staging, image, people, overlay=overlay), fields)


def detect_batch(specs: list[str], out_dir, max_people: int = 4, threads: int = 2, overlay: bool = True,
                 progress: bool = True) -> BatchReport:
    """``mgt detect`` over many photos (torch-free): ``OUT/<name>/`` per input with the files of one ``mgt detect``
    (``mgt.detect.formats.write_detections``) and the done marker, the summary (people found, the parts of the surest
    person cut off as warnings, the seconds), resumable as ``run_batch``. One detector serves every input."""
    from mgt.detect.detector import PoseDetector, detect_people, pick_person
    from mgt.detect.formats import missing_parts
    from mgt.io import read_image

    fp = {"command": "detect", "max_people": int(max_people), "overlay": bool(overlay)}

    def runner(todo: list[BatchItem], out: Path, on_row) -> str:
        detector = PoseDetector(threads=threads)
        for k, item in enumerate(todo):
            t0 = time.perf_counter()
            try:
                digest = sha256_file(item.source)
                image = read_image(item.source, item.source)
                people = detect_people(image, detector, max_people=max_people, name=item.source)
                seconds = time.perf_counter() - t0
                pick_person(people, None, item.source)  # nobody: the error naming the image
                cut = missing_parts(people[0])
                fields = {"people": len(people),
                          "warnings": [f"person 0 cut off or not visible: {', '.join(cut)}"] if cut else [],
                          "times_s": {"detect": round(seconds, 4)}}
                row = commit_item(out, item, fp, digest, _detections_writer(image, people, overlay, fields))
                row["times_s"]["total"] = round(time.perf_counter() - t0, 4)
            except (ValueError, OSError) as exc:
                row = _row(item, "failed", error=_error_text(exc), times_s={"total": time.perf_counter() - t0})
            on_row(k, row)
        return "this process"

    return batch_over(specs, out_dir, fp, runner, progress, "detect")


def _video_row(out_dir: Path, item: BatchItem, report: dict, seconds: float) -> dict:
    """The summary row of a finished video: frames, seconds (the whole video: detection, body fits, frames and
    files), frames/s (the frames reconstructed by this run over those seconds), its files relative to ``out_dir``."""
    frames, resumed = int(report["frames"]), int(report.get("resumed_from") or 0)
    files = {k: _moved(v, Path(out_dir) / item.name, Path(item.name)) for k, v in report.get("files", {}).items()}
    return _row(item, "done", frames=frames, resumed_from=resumed, seconds=round(seconds, 3),
                frames_per_s=round((frames - resumed) / max(seconds, 1e-9), 3), files=files,
                times_s={"total": round(seconds, 3)})


def _video_item(out_dir: Path, item: BatchItem, fingerprint: dict, run_one) -> dict:
    """One video of ``video_batch``: its folder written in place by ``run_one``, then its done marker; a failure
    (``ValueError``, ``OSError``, ``RuntimeError``) is its ``failed`` row (its unfinished frames kept for a rerun)."""
    t0 = time.perf_counter()
    try:
        digest = sha256_file(item.source)
        unmark(out_dir, item)
        report = run_one(item.source, Path(out_dir) / item.name)
        row = _video_row(out_dir, item, report, time.perf_counter() - t0)
        mark_done(out_dir, item, fingerprint, digest, row)
    except (ValueError, OSError, RuntimeError) as exc:
        seconds = time.perf_counter() - t0
        row = _row(item, "failed", error=_error_text(exc), seconds=round(seconds, 3),
                   times_s={"total": round(seconds, 3)})
    return row


def video_batch(specs: list[str], out_dir, fingerprint: dict, run_one, progress: bool = True) -> BatchReport:
    """``mgt video`` over many videos (``VIDEOS``: files, folders of videos, glob patterns): ``OUT/<name>/`` per
    video, ``OUT/summary.csv`` and ``summary.json`` (status, frames, seconds, frames/s, error), resumable as
    ``run_batch``.

    ``run_one(video, folder) -> report`` is the single-video command into ``folder`` (``mgt.inference.video``'s
    report: ``frames``, ``resumed_from``, ``files``): it writes the folder in place, under its own lock, and resumes
    an unfinished video from its last finished frame; the done marker is written into the folder after it. A video
    whose marker names the same file (SHA-256) and ``fingerprint`` (the options as JSON values:
    ``options_fingerprint``) is skipped; a video that fails is a ``failed`` row and the others go on. Videos run one
    after the other in this process (``run_one`` may keep the loaded network between them)."""
    fp = {"command": "video", **fingerprint}

    def runner(todo: list[BatchItem], out: Path, on_row) -> str:
        for k, item in enumerate(todo):
            on_row(k, _video_item(out, item, fp, run_one))
        return "this process"

    return batch_over(specs, out_dir, fp, runner, progress, "video", VIDEOS)


# ---------------------------------------------------------------------------------------------------------- Ray


def ray_connect(address: str | None):
    """``ray`` connected: an already initialised session as it is, else ``ray.init()`` on ``address`` (``"local"``
    or None: a local cluster on this machine's CPUs; else e.g. ``"auto"`` or ``"ray://head:10001"``)."""
    from mgt.data.generate import ray_module  # (one message naming the extra, for both commands)

    ray = ray_module()
    if not ray.is_initialized():
        kwargs = {"log_to_driver": False}
        if address not in (None, "", "local"):
            kwargs["address"] = address
        ray.init(**kwargs)
    return ray


def _ray_task(items: list[BatchItem], out_dir: str, options: BatchOptions) -> list[dict]:
    """One Ray task: a chunk of inputs reconstructed in the worker's process (finished ones, e.g. by an earlier
    attempt of this task, are skipped)."""
    fp = options.fingerprint()
    rows: dict[int, dict] = {}
    todo = []
    for k, item in enumerate(items):
        mark = finished(Path(out_dir), item, fp)
        if mark is not None:  # done by an earlier attempt that died later: its row as it was
            rows[k] = mark["row"]
        else:
            todo.append(k)
    if todo:
        done, _ = run_items([items[k] for k in todo], out_dir, options, overlap=False)
        rows.update(zip(todo, done, strict=True))
    return [rows[k] for k in range(len(items))]


def ray_chunks(items: list[BatchItem], out_dir, options: BatchOptions, address: str | None, on_row=None,
               chunk: int | None = None, max_retries: int = 3) -> list[dict]:
    """Reconstruct ``items`` as Ray tasks of ``chunk`` inputs each (one CPU each, retried up to ``max_retries``
    times when a worker dies), writing into ``out_dir`` (shared storage on a cluster); ``on_row(k, row)`` as the
    chunks finish. Returns the rows in input order."""
    ray = ray_connect(address)
    cpus = max(1, int(ray.cluster_resources().get("CPU", 1)))
    size = chunk or max(1, -(-len(items) // (4 * cpus)))
    task = ray.remote(num_cpus=1, max_retries=max_retries)(_ray_task)
    starts = list(range(0, len(items), size))
    refs = {task.remote(items[s:s + size], str(out_dir), options): s for s in starts}
    rows: list[dict | None] = [None] * len(items)
    pending = list(refs)
    while pending:
        ready, pending = ray.wait(pending, num_returns=1)
        s = refs[ready[0]]
        for j, row in enumerate(ray.get(ready[0])):
            rows[s + j] = row
            if on_row is not None:
                on_row(s + j, row)
    return rows


__all__ = ["PHOTOS", "VIDEOS", "BatchItem", "BatchOptions", "BatchReport", "InputKind", "batch_over",
           "collect_inputs", "commit_item", "detect_batch", "finished", "is_batch", "mark_done",
           "options_fingerprint", "output_names", "plan", "ray_chunks", "ray_connect", "remove_leftovers",
           "run_batch", "run_items", "save_item", "unmark", "video_batch", "write_summary"]
