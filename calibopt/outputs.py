"""What calibopt writes, and how: output folders replaced whole (staged, published, locked while written, their
stale files removed only when provably calibopt's), files the user names (never an input, never replaced without
``--force``, written through an exclusive temporary), JSON that never carries a NaN."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from calibopt._version import __version__
from calibopt.errors import OutputError, ResultError

OUTPUT_MARKER = ".calibopt-output"


def plain_data(obj: Any) -> Any:
    """``obj`` as JSON-ready plain data: typed records through their ``to_dict``, mappings without their private
    ``_`` keys, tuples as lists, numpy values as Python numbers."""
    if dataclasses.is_dataclass(obj) and hasattr(obj, "to_dict"):  # a typed record (calibopt.results)
        return plain_data(obj.to_dict())
    if isinstance(obj, dict):
        return {k: plain_data(v) for k, v in obj.items() if not str(k).startswith("_")}
    if isinstance(obj, (list, tuple)):
        return [plain_data(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def finite_json(obj: Any, what: str) -> str:
    """JSON text of ``obj``; a NaN or infinity anywhere is a ResultError naming its key (nothing is written)."""
    data = plain_data(obj)
    try:
        return json.dumps(data, indent=2, allow_nan=False)
    except ValueError:
        raise ResultError(f"{what}: the result holds a non-finite value at {_first_non_finite(data)}; "
                          "nothing was written (check the study's gains, errors and noise)") from None


def _first_non_finite(obj: Any, path: str = "") -> str:
    if isinstance(obj, dict):
        for k, v in obj.items():
            if (p := _first_non_finite(v, f"{path}.{k}" if path else str(k))):
                return p
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            if (p := _first_non_finite(v, f"{path}[{i}]")):
                return p
    elif isinstance(obj, float) and not math.isfinite(obj):
        return path or "<top>"
    return ""


#: Output-folder locks this process holds (released when its command ends: :func:`main`).
_HELD_LOCKS: list[Any] = []


def lock_output(out: Path) -> bool:
    """Take the lock of ``out`` for this command (a file beside it, ``flock``): a second calibopt writing into the
    same folder at once is refused, naming the holder, instead of the last to publish winning. False when this
    process holds it already (or there are no locks here), True when taken now."""
    try:
        import fcntl
    except ImportError:  # not POSIX: no lock (the staging folder still keeps each output set whole)
        return False
    parent = out.resolve().parent
    parent.mkdir(parents=True, exist_ok=True)
    path = parent / f".{out.resolve().name}.calibopt-lock"
    if any(p == path for _, p in _HELD_LOCKS):
        return False
    fd = os.open(path, os.O_RDWR | os.O_CREAT | getattr(os, "O_NOFOLLOW", 0), 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        holder = os.read(fd, 64).decode(errors="replace").strip() or "another process"
        os.close(fd)
        raise OutputError(f"--out {out}: another calibopt ({holder}) is writing into this folder now; wait for it "
                          "to finish, or give another --out") from None
    os.ftruncate(fd, 0)
    os.write(fd, f"pid {os.getpid()}".encode())
    _HELD_LOCKS.append((fd, path))
    return True


def _release(fd: int, path: Path) -> None:
    try:
        path.unlink(missing_ok=True)  # nothing left beside the folder
        os.close(fd)  # closing releases the flock
    except OSError:
        pass


def release_locks() -> None:
    while _HELD_LOCKS:
        _release(*_HELD_LOCKS.pop())


def release_lock(out: Path) -> None:
    """Release this process's lock of ``out`` (a writer that took it, :func:`check_output_dir`)."""
    path = out.resolve().parent / f".{out.resolve().name}.calibopt-lock"
    for item in [h for h in _HELD_LOCKS if h[1] == path]:
        _HELD_LOCKS.remove(item)
        _release(*item)


def check_output_dir(out: Path, inputs: list[Path]) -> bool:
    """Refuse a folder that holds the user's inputs or files calibopt did not write, or that another calibopt is
    writing into now (:func:`lock_output`). True when this call took the folder's lock (the caller releases it,
    :func:`release_lock`), False when this process held it already."""
    out_r = out.resolve()
    for p in inputs:
        if p.resolve().parent == out_r or p.resolve() == out_r:
            raise OutputError(f"--out {out} holds the input {p}; choose a separate output folder")
    if out.exists() and not out.is_dir():
        raise OutputError(f"--out {out} is a file; give a folder")
    marker = out / OUTPUT_MARKER
    if out.is_dir() and any(out.iterdir()) and not (marker.is_file() and not marker.is_symlink()):
        raise OutputError(f"--out {out} is a non-empty folder that calibopt did not create; "
                          "give a new or empty folder")
    probe_writable(out.resolve().parent, f"--out {out}")
    return lock_output(out)


def probe_writable(folder: Path, what: str) -> None:
    """Refuse, before any computation, an output location that cannot be written: create and remove a hidden
    file in ``folder`` (or in its nearest existing ancestor when it is still to be made). A permission bit can
    say yes where the file system says no (read-only mounts, root on sysfs), so this writes."""
    probe_dir = folder
    while not probe_dir.exists() and probe_dir != probe_dir.parent:
        probe_dir = probe_dir.parent
    try:
        if not probe_dir.is_dir():
            raise NotADirectoryError(f"{probe_dir} is not a folder")
        fd, name = tempfile.mkstemp(dir=probe_dir, prefix=".calibopt-probe-")
        os.close(fd)
        os.unlink(name)
    except OSError as exc:
        raise OutputError(f"{what}: cannot write in {probe_dir} ({exc.strerror or exc}); choose a writable "
                          "location") from None


def publish(tmp: Path, out: Path) -> None:
    """Move the finished files from ``tmp`` into ``out`` (created if needed), replacing the previous output set.

    The marker file lists what calibopt wrote; files of an earlier run that this one does not write again (a
    2-pass run's ``telemetry_pass2.csv`` under a 1-pass rerun) are removed, anything else in the folder is kept.
    """
    out.mkdir(parents=True, exist_ok=True)
    new = sorted(f.name for f in tmp.iterdir())
    old = manifest(out)
    (tmp / OUTPUT_MARKER).write_text(f"written by calibopt {__version__}\n"
                                     + "".join(f"{n} {file_sha256(tmp / n)}\n" for n in new))
    for f in tmp.iterdir():
        os.replace(f, out / f.name)
    for name, digest in old.items():  # only what it can prove it wrote: a regular file with the recorded content
        p = out / name
        if name in new or name == OUTPUT_MARKER or "/" in name or name in ("", ".", ".."):
            continue
        if p.is_file() and not p.is_symlink() and file_sha256(p) == digest:
            p.unlink()


def file_sha256(path: Path) -> str:
    """SHA-256 of a file's bytes (hex), read in 1 MB blocks (the output manifests, the compiled-code cache's
    records)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def manifest(out: Path) -> dict[str, str]:
    """``{name: sha256}`` of the files the previous run wrote into ``out`` (its marker: a regular file, not a
    link; an old marker without hashes proves nothing, so nothing of it is deleted)."""
    marker = out / OUTPUT_MARKER
    if not marker.is_file() or marker.is_symlink():
        return {}
    found = {}
    for line in marker.read_text(errors="replace").splitlines()[1:]:
        name, _, digest = line.rpartition(" ")
        if name and len(digest) == 64:
            found[name] = digest
    return found


def staging(out: Path) -> tempfile.TemporaryDirectory:
    parent = out.resolve().parent
    parent.mkdir(parents=True, exist_ok=True)
    return tempfile.TemporaryDirectory(dir=parent, prefix=".calibopt-tmp-")


def check_user_file(target: str | Path | None, inputs: list[Path], flag: str, force: bool,
                     example: str = "result.json") -> None:
    """The one rule for a file the user names (``--json``, ``--csv``, ``--yaml``, ``--plot``), checked before any
    computation: never an input file or a folder; its folder must exist and be writable; an existing file is
    replaced only with ``--force`` (calibopt's own output folders are replaced whole, atomically)."""
    if not target:
        return
    out = Path(target)
    for p in inputs:
        if p.resolve() == out.resolve():
            raise OutputError(f"{flag} {out} is an input file; choose another name")
    if out.is_dir():
        raise OutputError(f"{flag} {out} is a folder; give a file name, e.g. {out / example}")
    if out.exists() and not force:
        raise OutputError(f"{flag} {out} exists; calibopt never overwrites a file you name (choose a new name, or "
                          "add --force to replace it)")
    parent = out.resolve().parent
    if not parent.is_dir():
        raise OutputError(f"{flag} {out}: the folder {parent} does not exist; create it or choose another path")
    probe_writable(parent, f"{flag} {out}")


def check_json_target(target: str | None, inputs: list[Path], force: bool = False) -> None:
    """:func:`_check_user_file` for ``--json``."""
    check_user_file(target, inputs, "--json", force)


def write_json(result: dict, target: str | None, inputs: list[Path], force: bool = False) -> None:
    """Write ``result`` to ``target`` atomically (or print it); never over an input file, nor over any file
    without ``--force``."""
    text = finite_json(result, target or "the result")
    if not target:
        print(text)
        return
    check_json_target(target, inputs, force)
    write_text(Path(target), text)


def temporary_beside(target: Path, suffix: str = ".tmp") -> Path:
    """A new, empty file in ``target``'s folder with an unpredictable name, created exclusively (``mkstemp``:
    ``O_EXCL``, so a planted file or symlink at a guessable name is never written through), with the permissions a
    new file gets (mkstemp's are 0600)."""
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=suffix)
    os.close(fd)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(name, 0o666 & ~umask)
    return Path(name)


def write_text(target: Path, text: str) -> None:
    """Write ``text`` to ``target`` atomically: a temporary file beside it (:func:`_temporary_beside`), then a
    rename over the target (which replaces a symlink there, never what it points to)."""
    tmp = temporary_beside(target)
    try:
        tmp.write_text(text)
        os.replace(tmp, target)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_together(files: list[tuple[Path, Any]]) -> None:
    """Write several files the user named so that they appear together or not at all: each made beside its target
    first (:func:`temporary_beside`), then all renamed. A file's content is its text, or a ``writer(path)`` that
    writes it (a plot)."""
    made: list[tuple[Path, Path]] = []
    try:
        for target, content in files:
            tmp = temporary_beside(Path(target), Path(target).suffix or ".tmp")
            made.append((tmp, Path(target)))
            if callable(content):
                content(tmp)
            else:
                tmp.write_text(content)
        for tmp, dest in made:
            os.replace(tmp, dest)
    except BaseException:
        for tmp, _ in made:
            tmp.unlink(missing_ok=True)
        raise


def safe_name(name: str) -> str:
    """A study name as a folder name: no path separators, no leading dots, printable characters only."""
    import re

    safe = re.sub(r"[^A-Za-z0-9._-]+", "_", name).lstrip(".") or "study"
    return safe[:100]
