"""Output folders of the commands: checked before any work, never mixed, never half-written.

A command *owns* some file names in its output folder ([`Owned`][dvr.io.rundir.Owned]: ``dvr fit`` its
report and checkpoint, `FIT_OWNED`; ``dvr render`` its ``view_NNN`` images,
`RENDER_OWNED`). The rules:

- [`writable_dir`][dvr.io.rundir.writable_dir] — before any work: the path is a folder, or can be created as one,
  and can be written (a probe folder is made and removed); else a ``ValueError`` naming
  the flag, the path and why (a file in the way, permission, read-only file system);
  [`writable_file`][dvr.io.rundir.writable_file] the same for an output file.
- [`claim`][dvr.io.rundir.claim] — a folder that holds anything is refused unless the command continues
  the run in it (``--resume``) or replaces it (``--overwrite``); ``--overwrite`` removes
  only what the command owns ([`clear`][dvr.io.rundir.clear]), other files stay.
- [`staging`][dvr.io.rundir.staging] + [`publish`][dvr.io.rundir.publish] — a run's files are written into a temporary folder
  inside the output folder, then moved into place (``os.replace``, atomic per file, on one
  file system): first every file the command owns there is removed, so two runs never
  mix, then the new files are moved in, the ``last`` ones (``metrics.json`` for a fit) at
  the very end. A crash while writing leaves the folder as it was; a crash in the short
  moving phase leaves a subset of the new files and no ``metrics.json``: a fit folder
  with a ``metrics.json`` holds one complete report.

- [`locked`][dvr.io.rundir.locked] — while a command writes a folder it holds a lock on it: an exclusive
  ``fcntl.flock`` on the file `LOCK_NAME` inside it, which holds the writer's pid. A
  second command on the same folder (started at the same time, or while the first one
  runs) is refused before any work with a ``ValueError`` naming the folder and the pid
  that holds it. The lock is taken *before* [`claim`][dvr.io.rundir.claim] looks at the folder, so of two
  commands started together exactly one writes; the other exits 2. The lock file is
  removed when the command ends (a killed process leaves it behind; its lock went with
  the process, and the file does not count as content of the folder).

Leftover staging folders of a crashed command (``.dvr-fit-*``, ``.dvr-render-*``) and
temporary files of interrupted atomic writes (``.NAME.tmp-*``) are owned too and are
removed when the folder is claimed.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import re
import shutil
import tempfile
from contextlib import contextmanager
from pathlib import Path

from dvr.errors import bad
from dvr.io.files import fsync_dir

__all__ = ["Owned", "FIT_OWNED", "FIT_REPORT", "RENDER_OWNED", "LOCK_NAME", "writable_dir",
           "writable_file", "claim", "clear", "staging", "publish", "owned_files", "locked"]

#: the lock file of a folder a command writes ([`locked`][dvr.io.rundir.locked])
LOCK_NAME = ".dvr-lock"


class Owned:
    """File names a command owns in its output folder: regular expressions on the path
    relative to the folder (``/``-separated, e.g. ``r"views/train_\\d{3,}\\.png"``), and
    the prefix of its staging folders."""

    def __init__(self, patterns, staging_prefix: str):
        self.patterns = tuple(re.compile(p) for p in patterns)
        self.staging_prefix = staging_prefix
        self.dirs = sorted({p.split("/")[0] for p in patterns if "/" in p})

    def matches(self, rel: str) -> bool:
        return any(p.fullmatch(rel) for p in self.patterns)

    def is_leftover(self, name: str) -> bool:
        """A staging folder or an atomic write's temporary file left by a crash."""
        return name.startswith(self.staging_prefix) or bool(_TMP.fullmatch(name))


def _entries(d: Path) -> list[str]:
    """The names in ``d`` that count as its content (not the lock file)."""
    return sorted(e.name for e in d.iterdir() if e.name != LOCK_NAME)


#: temporary files of [`dvr.io.atomic_path`][dvr.io.files.atomic_path] (``.STEM.tmp-HEX.SUFFIX``)
_TMP = re.compile(r"\..+\.tmp-[0-9a-f]{12}(\.[^/]*)?")

#: what [`fit.report.write_report`][fit.report.write_report] writes (published together by [`publish`][dvr.io.rundir.publish])
FIT_REPORT = Owned((r"transfer\.toml", r"metrics\.json", r"report\.html", r"fit_tf\.png", r"fit_loss\.png",
                    r"views/(train|heldout)_\d{3,}\.png", r"fitted/view_\d{3,}\.exr",
                    r"targets/view_\d{3,}\.exr"), ".dvr-fit-")
#: all that ``dvr fit`` owns: the report and the checkpoint
FIT_OWNED = Owned([p.pattern for p in FIT_REPORT.patterns] + [r"checkpoint\.npz"], ".dvr-fit-")
#: what ``dvr render`` owns: its images
RENDER_OWNED = Owned((r"view_\d{3,}\.exr", r"view_\d{3,}\.png"), ".dvr-render-")


def _why_not_writable(p: Path) -> str | None:
    """Why no folder ``p`` can be written (None: it can): a file in the way, or the
    error of making a probe folder in ``p`` or its nearest existing parent."""
    try:
        if p.is_symlink() and not p.exists():
            return (f"{str(p)!r} is a symbolic link to {os.readlink(p)!r}, which does not exist; "
                    "make that folder or remove the link")
        if p.exists() and not p.is_dir():
            return f"{str(p)!r} is a file"
        anc = p.absolute()
        while not anc.exists() and anc != anc.parent:
            anc = anc.parent
        if not anc.is_dir():
            return f"{str(anc)!r} is a file, so no folder can be made under it"
    except OSError as e:  # e.g. a path under a folder we may not read
        return f"it cannot be read: {e.strerror or e}"
    try:
        os.rmdir(tempfile.mkdtemp(prefix=".dvr-probe-", dir=anc))
    except OSError as e:
        return f"{str(anc)!r} cannot be written: {e.strerror or e}"
    return None


def writable_dir(cmd: str, flag: str, path) -> Path:
    """``path`` as a ``Path`` if it is a folder, or can be created as one, that this
    process can write; else ``ValueError`` naming ``cmd``, ``flag``, the path and why.
    Nothing is left behind (the probe folder is removed; no folder is created)."""
    p = Path(path)
    why = _why_not_writable(p)
    if why is not None:
        raise bad(cmd, flag, str(path), f"a folder that can be written or created ({why})")
    return p


def writable_file(cmd: str, flag: str, path) -> Path:
    """``path`` as a ``Path`` if a file can be written there (not a folder; its folder
    is, or can be made, writable); else ``ValueError`` naming ``cmd``, ``flag``, the path
    and why. Nothing is created."""
    p = Path(path)
    why = "this path is a folder" if p.is_dir() else _why_not_writable(p.absolute().parent)
    if why is not None:
        raise bad(cmd, flag, str(path), f"a file path in a folder that can be written ({why})")
    return p


def owned_files(folder, owned: Owned) -> list[str]:
    """The files of ``folder`` (relative ``/`` paths, sorted) that ``owned`` matches."""
    d = Path(folder)
    if not d.is_dir():
        return []
    out = [e.name for e in d.iterdir() if e.is_file() and owned.matches(e.name)]
    for sub in owned.dirs:
        s = d / sub
        if s.is_dir():
            out += [f"{sub}/{e.name}" for e in s.iterdir()
                    if e.is_file() and owned.matches(f"{sub}/{e.name}")]
    return sorted(out)


def _remove_leftovers(d: Path, owned: Owned) -> None:
    for e in list(d.iterdir()):
        if owned.is_leftover(e.name):
            if e.is_dir():
                shutil.rmtree(e, ignore_errors=True)
            else:
                with contextlib.suppress(OSError):
                    e.unlink()


def claim(cmd: str, flag: str, folder, owned: Owned, *, overwrite: bool = False,
          resume: bool = False, resume_file: str | None = None) -> Path:
    """Check that ``folder`` may take this command's output (module docstring), before
    any work; returns it as a ``Path``. Nothing is removed here except leftovers of a
    crashed run ([`clear`][dvr.io.rundir.clear] removes the old run's files once the new one can start).

    ``resume``: the folder must hold ``resume_file`` (it continues that run);
    ``overwrite``: a folder with files is accepted (its owned files will be replaced)."""
    if overwrite and resume:
        raise bad(cmd, "--overwrite", True, "--resume (continue the run in the folder) or "
                                            "--overwrite (start it again), not both")
    d = writable_dir(cmd, flag, folder)
    if not d.exists():
        if resume:
            raise bad(cmd, "--resume", str(folder), "a run folder to continue (it does not "
                                                    "exist; run without --resume first)",
                      FileNotFoundError)
        return d
    _remove_leftovers(d, owned)
    if resume:
        if resume_file is not None and not (d / resume_file).is_file():
            raise bad(cmd, "--resume", str(folder),
                      f"a run folder holding {resume_file} (it has none; run without "
                      "--resume first)", FileNotFoundError)
        return d
    entries = _entries(d)
    if entries and not overwrite:
        show = ", ".join(entries[:4]) + (", …" if len(entries) > 4 else "")
        how = ("--resume to continue the run there or --overwrite to start it again"
               if resume_file is not None else "--overwrite to replace the images there")
        n = f"{len(entries)} {'entry' if len(entries) == 1 else 'entries'}"
        raise bad(cmd, flag, str(folder),
                  f"a new or empty folder (it holds {n}: {show}); use "
                  f"{how} (--overwrite removes only the files {cmd} writes, others stay)")
    return d


def clear(folder, owned: Owned) -> list[str]:
    """Remove the files ``owned`` matches in ``folder`` (and its owned subfolders once
    empty) and any leftovers; other files stay. Returns the relative paths removed."""
    d = Path(folder)
    if not d.is_dir():
        return []
    gone = owned_files(d, owned)
    for rel in gone:
        with contextlib.suppress(FileNotFoundError):
            (d / rel).unlink()
    _remove_leftovers(d, owned)
    for sub in owned.dirs:
        with contextlib.suppress(OSError):  # only when empty
            (d / sub).rmdir()
    return gone


@contextmanager
def staging(folder, owned: Owned):
    """A fresh temporary folder inside ``folder`` (created) for a run's files; removed
    with whatever is left in it when the block ends, however it ends."""
    d = Path(folder)
    d.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=owned.staging_prefix, dir=d))
    try:
        yield tmp
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def publish(stage, folder, owned: Owned, *, last=(), keep=()) -> list[Path]:
    """Move every file under ``stage`` to the same relative path in ``folder``, after
    removing every file of ``folder`` that ``owned`` matches except ``keep`` (relative
    paths); the ``last`` relative paths are moved at the very end. Returns the paths
    now in ``folder``, in the order moved (module docstring)."""
    s, d = Path(stage), Path(folder)
    new = sorted(p.relative_to(s).as_posix() for p in s.rglob("*") if p.is_file())
    for rel in owned_files(d, owned):
        if rel not in keep:
            with contextlib.suppress(FileNotFoundError):
                (d / rel).unlink()
    order = [r for r in new if r not in last] + [r for r in last if r in new]
    done = []
    for rel in order:
        target = d / rel
        target.parent.mkdir(parents=True, exist_ok=True)
        os.replace(s / rel, target)
        done.append(target)
    for sub in owned.dirs:
        with contextlib.suppress(OSError):  # an owned subfolder the new run left empty
            (d / sub).rmdir()
    for sub in {Path(r).parent for r in order if "/" in r}:
        fsync_dir(d / sub)
    fsync_dir(d)
    return done


def _holder(fd: int) -> str:
    try:
        text = os.pread(fd, 64, 0).decode("ascii", "replace").strip()
    except OSError:
        text = ""
    return text if text.isdigit() else "unknown"


@contextmanager
def locked(cmd: str, flag: str, folder):
    """Hold the lock of ``folder`` for the block (module docstring): the folder is created
    if need be (and removed at the end if it is still empty then), the lock file
    `LOCK_NAME` in it is locked with ``fcntl.flock`` and holds this process's pid.
    Another process holding it: ``ValueError`` naming ``cmd``, ``flag``, the folder and
    that process's pid. Yields the folder as a ``Path``."""
    d = writable_dir(cmd, flag, folder)
    created = not d.exists()
    d.mkdir(parents=True, exist_ok=True)
    lock = d / LOCK_NAME
    fd = None
    try:
        for _ in range(100):  # the file may be removed by its holder between open and flock
            fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                pid = _holder(fd)
                os.close(fd)
                fd = None
                raise bad(cmd, flag, str(folder),
                          f"a folder no other dvr command is writing (process {pid} is writing "
                          f"it now; wait for it to end, or use another folder)") from None
            try:
                same = os.fstat(fd).st_ino == os.stat(lock).st_ino
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)
            fd = None
        else:  # pragma: no cover - a lock file replaced 100 times in a row
            raise bad(cmd, flag, str(folder), "a folder whose lock file stays in place")
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        yield d
    finally:
        if fd is not None:
            with contextlib.suppress(OSError):
                lock.unlink()
            os.close(fd)
        if created:
            with contextlib.suppress(OSError):  # only if still empty
                d.rmdir()
