"""Output folders that never lose data: checked first, written aside, renamed into place, cleaned by a manifest.

A command that writes several files into ``OUT`` (``mgt detect``, ``mgt reconstruct``, ``mgt video``) does so in
four steps, so that a failed or interrupted run leaves the previous outputs as they were:

1. ``check_output_paths``: every path it will write is checked before anything is written (a folder where a file
   goes, a file where a folder goes: an error naming the path);
2. ``StagedOutputs``: the files are written into a staging folder ``OUT/.mgt-stage.<pid>-<8 chars>/`` (same disk,
   so the final renames are atomic), removed on any error or interruption;
3. ``StagedOutputs.commit``: the paths are checked again, then each file is renamed over its final path;
4. the manifest ``OUT/.mgt-manifest.json`` lists which files each command wrote there. Files the same command wrote
   last time and did not write now (``mask_3.png`` when only three people are found) are deleted; nothing else is,
   so a user's own files in ``OUT`` stay.

``OutputLock`` keeps two runs from writing into one folder at once and tells a killed run (its pid is gone) from a
live one; ``mgt.io.remove_stale_temporaries`` removes what a killed run left (by the pid in the names, not by age).
Torch-free.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from pathlib import Path

from mgt.io import STAGE_PREFIX, atomic_write, pid_alive, remove_stale_temporaries

MANIFEST = ".mgt-manifest.json"
LOCK = ".mgt-lock"
_MANIFEST_FORMAT = "mgt output manifest"


# ---------------------------------------------------------------------------- checks before writing
def check_output_paths(out_dir: str | os.PathLike, relpaths) -> None:
    """Raise ``OSError`` naming the first path that cannot be written, before anything is written.

    Args:
        out_dir: the output folder (need not exist; none of its ancestors may be a file).
        relpaths: paths relative to ``out_dir`` (``"detect/mask_0.png"``); one ending in ``/`` is a folder.
    Raises:
        OSError: a folder (or a link to one) where a file goes, a file where a folder goes, or a folder that
            cannot be written into; the message names the path and what to do.
    """
    out_dir = Path(out_dir)
    _check_folder(out_dir, out_dir)
    seen: set[Path] = set()
    for rel in relpaths:
        rel = str(rel)
        parts = Path(rel).parts
        if not parts or Path(rel).is_absolute() or ".." in parts:
            raise ValueError(f"{rel!r}: an output path must be relative to the output folder")
        folder = out_dir
        for part in parts[:-1]:
            folder = folder / part
            if folder not in seen:
                _check_folder(folder, out_dir)
                seen.add(folder)
        target = out_dir / rel
        if rel.endswith("/"):
            _check_folder(target, out_dir)
        elif target.is_dir():
            raise OSError(f"{target}: is a folder where an output file goes; move it away or choose another --out "
                          "(nothing was written)")


def _check_folder(folder: Path, out_dir: Path) -> None:
    """``folder`` (or its nearest existing ancestor) must be a writable folder."""
    probe = folder
    while not probe.exists() and not probe.is_symlink() and probe != probe.parent:
        probe = probe.parent
    if not probe.is_dir():
        where = "is a file" if probe == folder else f"lies inside {probe}, which is a file"
        raise OSError(f"{folder}: {where}, where an output folder goes; move it away or choose another --out "
                      "(nothing was written)")
    if not os.access(probe, os.W_OK | os.X_OK):
        raise OSError(f"{probe}: the folder is not writable; choose another --out (nothing was written)")


# ---------------------------------------------------------------------------- the manifest
def read_manifest(out_dir: str | os.PathLike) -> dict[str, str]:
    """{relative path: the command that wrote it} from ``out_dir``'s manifest; {} when there is none or it is
    unreadable (then nothing counts as ours, and nothing is deleted)."""
    path = Path(out_dir) / MANIFEST
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError, UnicodeDecodeError):
        return {}
    files = data.get("files") if isinstance(data, dict) and data.get("format") == _MANIFEST_FORMAT else None
    if not isinstance(files, dict):
        return {}
    return {str(k): str(v) for k, v in files.items() if _safe_relpath(str(k))}


def _safe_relpath(rel: str) -> bool:
    parts = Path(rel).parts
    return bool(parts) and not Path(rel).is_absolute() and ".." not in parts and parts[0] != MANIFEST


def _write_manifest(out_dir: Path, files: dict[str, str]) -> None:
    text = json.dumps({"format": _MANIFEST_FORMAT, "version": 1,
                       "note": "the files mgt commands wrote here; a later run of the same command deletes only "
                               "files listed for it that it does not write again",
                       "files": dict(sorted(files.items()))}, indent=1) + "\n"
    atomic_write(out_dir / MANIFEST, lambda tmp: Path(tmp).write_text(text))


# ---------------------------------------------------------------------------- staging and commit
class StagedOutputs:
    """``with StagedOutputs(out, "detect") as st:`` write into ``st.stage``, then ``st.commit()``.

    The staging folder is removed when the block ends, whatever happens; files are in ``out`` only after a
    successful ``commit``. ``writer`` names the command in the manifest (its files from an earlier run that
    this run does not write again are deleted at commit; nobody else's).
    """

    def __init__(self, out_dir: str | os.PathLike, writer: str):
        self.out_dir = Path(out_dir)
        self.writer = str(writer)
        self.stage: Path | None = None
        self._created_out = False

    def __enter__(self) -> StagedOutputs:
        self._created_out = not self.out_dir.exists()
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.stage = Path(tempfile.mkdtemp(prefix=f"{STAGE_PREFIX}{os.getpid()}-", dir=os.path.abspath(self.out_dir)))
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if self.stage is not None:
            shutil.rmtree(self.stage, ignore_errors=True)
            self.stage = None
        if exc_type is not None and self._created_out:
            _remove_if_empty(self.out_dir)

    def final(self, staged: str | os.PathLike) -> Path:
        """The final path of a file written into the staging folder (or given relative to it)."""
        try:
            rel = Path(os.path.abspath(staged)).relative_to(self.stage)
        except ValueError:  # already relative to the staging folder
            rel = Path(staged)
        return self.out_dir / rel

    def adopt(self, src: str | os.PathLike, rel: str) -> Path:
        """Put the existing file ``src`` into the staging folder as ``rel`` (a hard link where the disk allows one,
        else a copy; ``src`` stays where it is). Returns the staged path."""
        dst = self.stage / rel
        dst.parent.mkdir(parents=True, exist_ok=True)
        try:
            os.link(src, dst)
        except OSError:
            shutil.copy2(src, dst)
        return dst

    def files(self) -> list[str]:
        """The staged files, as paths relative to the staging folder (sorted)."""
        out = []
        for root, dirs, names in os.walk(self.stage):
            dirs.sort()
            for name in sorted(names):
                out.append(Path(root, name).relative_to(self.stage).as_posix())
        return out

    def commit(self) -> list[Path]:
        """Check every final path, then rename each staged file over it and update the manifest. Returns the final
        paths. Raises ``OSError`` naming a path that is in the way (then nothing was moved)."""
        rels = self.files()
        check_output_paths(self.out_dir, rels)
        old = read_manifest(self.out_dir)
        written = set(rels)
        stale = [r for r, w in old.items() if w == self.writer and r not in written]
        union = {**old, **{r: self.writer for r in rels}}
        _write_manifest(self.out_dir, union)  # first: a kill during the renames leaves every file of ours listed
        final = []
        for rel in rels:
            target = self.out_dir / rel
            target.parent.mkdir(parents=True, exist_ok=True)
            os.replace(self.stage / rel, target)
            final.append(target)
        for rel in stale:
            _remove_ours(self.out_dir, rel)
        gone = set(stale)
        _write_manifest(self.out_dir, {r: w for r, w in union.items() if r not in gone})
        return final


def _remove_ours(out_dir: Path, rel: str) -> None:
    """Delete ``out_dir / rel`` (a file an earlier run of ours wrote) and the folders it leaves empty below
    ``out_dir``; a folder at that path (not ours) is left alone."""
    target = out_dir / rel
    try:
        if target.is_symlink() or target.is_file():
            target.unlink()
    except OSError:
        return
    folder = target.parent
    while folder != out_dir and out_dir in folder.parents:
        if not _remove_if_empty(folder):
            break
        folder = folder.parent


def _remove_if_empty(folder: Path) -> bool:
    try:
        folder.rmdir()
        return True
    except OSError:
        return False


# ---------------------------------------------------------------------------- one run per folder
def _start_time(pid: int) -> str | None:
    """The process's start time in clock ticks since boot (Linux ``/proc``), to tell a reused pid from the
    original process; None where unknown."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
        return stat.rsplit(")", 1)[1].split()[19]
    except (OSError, IndexError):
        return None


class OutputLock:
    """``with OutputLock(out, "video"):`` this process is the only mgt run writing into ``out``.

    The lock file ``out/.mgt-lock`` holds the pid, its start time and the command. A lock whose process is gone
    (a run killed with SIGKILL, a power loss) is stale: it is taken over, and the temporary files and staging
    folders that run left in ``out`` (``clean`` levels of sub-folders deep, ``OUT/detect/masks`` included) are
    removed. A live holder is an ``OSError`` naming the folder and the other run's pid. Re-entrant within one
    process. On exit the lock is removed, and so is ``out`` when this lock created it and nothing was written.
    """

    _held: dict[str, int] = {}  # lock path -> depth, for this process

    def __init__(self, out_dir: str | os.PathLike, command: str, clean: int = 2):
        self.out_dir = Path(out_dir)
        self.command = str(command)
        self.clean = int(clean)
        self.path = self.out_dir / LOCK
        self._created_out = False

    def __enter__(self) -> OutputLock:
        key = str(self.path.absolute())
        if self._held.get(key):
            self._held[key] += 1
            return self
        check_output_paths(self.out_dir, [])
        self._created_out = not self.out_dir.exists()
        self.out_dir.mkdir(parents=True, exist_ok=True)
        me = {"pid": os.getpid(), "start": _start_time(os.getpid()), "command": self.command}
        for _ in range(3):
            try:
                fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
            except FileExistsError:
                self._check_holder()
                continue
            with os.fdopen(fd, "w") as fh:
                fh.write(json.dumps(me) + "\n")
            break
        else:
            raise OSError(f"{self.out_dir}: could not take the lock {self.path} (another run keeps taking it)")
        self._held[key] = 1
        remove_stale_temporaries(self.out_dir, depth=self.clean)
        return self

    def _check_holder(self) -> None:
        """Raise when the lock's holder runs; else remove the stale lock (the caller takes it)."""
        try:
            holder = json.loads(self.path.read_text())
            pid, start = int(holder["pid"]), holder.get("start")
        except (OSError, ValueError, KeyError, TypeError):
            holder, pid, start = {}, -1, None  # half-written by a killed run: stale
        if pid == os.getpid() and start == _start_time(pid):
            pass  # ours from an earlier block that did not end (e.g. a test calling main twice): take it again
        elif pid_alive(pid) and (start is None or _start_time(pid) in (None, start)):
            raise OSError(f"{self.out_dir}: another run (`mgt {holder.get('command', '?')}`, pid {pid}) is writing "
                          f"into this folder; wait for it to end or choose another --out (if no such run exists, "
                          f"delete {self.path})")
        try:
            self.path.unlink()
        except FileNotFoundError:
            pass

    def __exit__(self, exc_type, exc, tb) -> None:
        key = str(self.path.absolute())
        self._held[key] -= 1
        if self._held[key] > 0:
            return
        del self._held[key]
        try:
            self.path.unlink()
        except OSError:
            pass
        if self._created_out:
            _remove_if_empty(self.out_dir)


# ---------------------------------------------------------------------------- all of it in one call
def write_outputs(out_dir: str | os.PathLike, writer: str, write, reports=()) -> dict:
    """Run ``write(stage) -> {kind: staged path}`` into a staging folder of ``out_dir`` and commit the files (under
    an ``OutputLock``). ``reports``: JSON files (relative to the stage) whose ``"files"`` entries name staged paths,
    rewritten to the final ones before the commit. Returns {kind: final path}."""
    with OutputLock(out_dir, writer), StagedOutputs(out_dir, writer) as st:
        staged = write(st.stage)
        final = {k: st.final(v) for k, v in staged.items()}
        for rel in reports:
            relocate_report(st, st.stage / rel)
        st.commit()
    return final


def relocate_report(staged: StagedOutputs, path: Path) -> None:
    """Rewrite the ``"files"`` paths of the JSON report ``path`` (in the staging folder) to their final places."""
    report = json.loads(Path(path).read_text())
    if not isinstance(report, dict) or not isinstance(report.get("files"), dict):
        return
    report["files"] = {k: str(staged.final(v)) for k, v in report["files"].items()}
    text = json.dumps(report, indent=2)
    atomic_write(path, lambda tmp: Path(tmp).write_text(text))
