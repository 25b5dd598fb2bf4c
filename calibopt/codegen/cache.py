"""The compiled-code cache: CasADi-generated C compiled by gcc, kept on disk, loaded once per process.

A :class:`CompiledCache` owns its directory (``$CALIBOPT_CACHE_DIR``, else
``$XDG_CACHE_HOME/calibopt``, else ``~/.cache/calibopt``), the compiler probe and the
libraries it has loaded. The key of a library hashes the complete C source, the compiler
and its flags, the casadi version and the platform/CPU, so a library built for another
processor or casadi is never loaded. A library is compiled in a temporary folder and
renamed into place (atomic on POSIX), so a reader sees no file or a complete one; a process
about to build a library another process is building waits for it (a lock file per library,
``.calibopt_<key>.lock``) and loads its result instead of compiling it twice. gcc is called
with ``-ffp-contract=off`` so results equal the CasADi virtual machine bit for bit
(docs/physics.md, "Numerics"), and without ``-march=native`` unless asked (the CPU is in the
key then).

No compiler is :class:`CompilerUnavailable` (callers fall back to the CasADi virtual machine
and warn once); gcc rejecting code calibopt generated is :class:`calibopt.errors.CompileError`
(a bug, never a silent fallback).
"""

from __future__ import annotations

import contextlib
import ctypes
import functools
import hashlib
import os
import platform
import shlex
import shutil
import subprocess
import sys
import tempfile
import threading
from dataclasses import dataclass
from pathlib import Path

import casadi as ca

try:
    import fcntl
except ImportError:  # not POSIX: builds stay atomic, a second process just compiles too
    fcntl = None

from calibopt.codegen.cbuf import declare
from calibopt.errors import CompileError
from calibopt.outputs import file_sha256

BASE_FLAGS = ("-O3", "-fPIC", "-shared", "-ffp-contract=off", "-fno-math-errno")
_LOCK = threading.Lock()
_WRITABLE = threading.Lock()

#: The file inside every build folder calibopt makes (``.build-*``): what ``cache clear`` may remove.
BUILD_MARKER = ".calibopt-build"


class CompilerUnavailable(RuntimeError):
    """No working C compiler (or no vector build possible); callers fall back to the CasADi VM."""


@functools.cache
def warn_once(message: str) -> None:
    """Print a one-line warning to stderr, once per process."""
    print(message, file=sys.stderr)


def default_directory() -> Path:
    """``$CALIBOPT_CACHE_DIR``, else ``$XDG_CACHE_HOME/calibopt``, else ``~/.cache/calibopt``."""
    env = os.environ.get("CALIBOPT_CACHE_DIR")
    if env:
        return Path(env)
    xdg = os.environ.get("XDG_CACHE_HOME")
    return (Path(xdg) if xdg else Path.home() / ".cache") / "calibopt"


def find_compiler() -> str | None:
    """The C compiler to use: ``$CC`` when it is set (None when that compiler is not there: calibopt does not swap
    the compiler a user named for another), else ``gcc`` or ``cc`` on PATH; None if there is none."""
    named = os.environ.get("CC")
    if named:
        return shutil.which(named)
    for name in ("gcc", "cc"):
        if shutil.which(name):
            return shutil.which(name)
    return None


def _cpu_id() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def extra_flags() -> tuple[str, ...]:
    """The compiler flags ``$CALIBOPT_CFLAGS`` adds after calibopt's own (split as a shell would)."""
    return tuple(shlex.split(os.environ.get("CALIBOPT_CFLAGS", "")))


def cache_key(source: str, compiler: str, flags: tuple[str, ...]) -> str:
    """SHA-256 over source, compiler, flags, casadi version, platform and CPU."""
    h = hashlib.sha256()
    for part in (source, compiler, " ".join(flags), ca.__version__, platform.platform(),
                 platform.machine(), _cpu_id()):
        h.update(part.encode())
        h.update(b"\0")
    return h.hexdigest()[:32]


@functools.cache
def _supports_openmp(compiler: str) -> bool:
    """Whether ``compiler`` builds OpenMP code (probed once per process, also on cache hits)."""
    with tempfile.TemporaryDirectory() as tmp:
        src = Path(tmp, "t.c")
        src.write_text("#include <omp.h>\nint f(void){return omp_get_max_threads();}\n")
        r = subprocess.run([compiler, "-fopenmp", "-shared", "-fPIC", str(src), "-o", str(Path(tmp, "t.so"))],
                           capture_output=True)
        return r.returncode == 0


@dataclass(frozen=True)
class CacheEntry:
    path: Path
    size_bytes: int


#: Suffix of the record written beside every library at build: ``<size> <sha256>`` (the cache's manifest).
SUM_SUFFIX = ".sum"
LOCK_SUFFIX = ".lock"


class CompiledCache:
    """A directory of compiled libraries, with the compiler probe and the libraries loaded from it.

    Every library has a record beside it (size and SHA-256, written at build): a library is
    verified against it before it is loaded, and a damaged or unrecorded one is rebuilt with a
    one-line warning. ``clear`` removes what the records name (and killed builds), nothing else.
    """

    def __init__(self, directory: str | Path):
        self.directory = Path(directory)
        self._loaded: dict[str, ctypes.CDLL] = {}
        self._verified: set[str] = set()

    def __repr__(self) -> str:
        return f"CompiledCache({str(self.directory)!r})"

    @property
    def compiler(self) -> str | None:
        return find_compiler()

    def flags(self, native: bool = False) -> tuple[str, ...]:
        """The compiler's flags: :data:`BASE_FLAGS`, OpenMP where the compiler has it, ``-march=native`` when asked,
        then ``$CALIBOPT_CFLAGS`` (e.g. ``-O1``: the libraries build in about half the time and run about 10 %
        slower; the flags are in the cache key, so each set of flags has its own libraries)."""
        compiler = self.compiler
        omp = ("-fopenmp",) if compiler and _supports_openmp(compiler) else ()
        return BASE_FLAGS + omp + (("-march=native",) if native else ()) + extra_flags()

    def build(self, source: str, native: bool = False, libs: tuple[str, ...] = ()) -> Path:
        """Compile ``source`` into the cache (if not there yet) and return the library path."""
        compiler = self.compiler
        if compiler is None:
            named = os.environ.get("CC")
            raise CompilerUnavailable(f"the C compiler CC={named} is not there (fix CC, or unset it to use gcc)"
                                      if named else "no C compiler found (set CC or install gcc)")
        flags = self.flags(native)
        key = cache_key(source, compiler, flags + libs)
        lib = self.directory / f"calibopt_{key}.so"
        if str(lib) in self._verified:
            return lib
        if lib.exists():
            problem = self._check(lib)
            if problem is None:
                self._verified.add(str(lib))
                return lib
            warn_once(f"calibopt: warning: the cached library {lib.name} {problem}; rebuilding it")
            lib.unlink(missing_ok=True)
        self._ensure_writable()
        lib = self.directory / lib.name  # the directory may have fallen back to a temporary one
        with _held(self.directory / f".calibopt_{key}{LOCK_SUFFIX}"):
            if lib.exists() and self._check(lib) is None:  # built by another process while this one waited
                self._verified.add(str(lib))
                return lib
            self._compile(compiler, flags, libs, source, lib)
        self._verified.add(str(lib))
        return lib

    def _compile(self, compiler: str, flags: tuple[str, ...], libs: tuple[str, ...], source: str, lib: Path) -> None:
        with tempfile.TemporaryDirectory(dir=self.directory, prefix=".build-") as tmp:
            Path(tmp, BUILD_MARKER).write_text("a calibopt build (cache clear removes it when a build was killed)\n")
            src = Path(tmp, lib.with_suffix(".c").name)
            src.write_text(source)
            tmp_lib = Path(tmp, lib.name)
            r = subprocess.run([compiler, *flags, str(src), "-o", str(tmp_lib), *libs, "-lm"],
                               capture_output=True, text=True)
            if r.returncode != 0:
                last = (r.stderr.strip().splitlines() or ["no message"])[-1]
                raise CompileError(f"{compiler} rejected code generated by calibopt ({last}); this is a bug in "
                                   "calibopt, please report it with the output of 'calibopt cache info'")
            os.replace(src, self.directory / src.name)  # keep the source next to the library
            record = Path(tmp, lib.name + SUM_SUFFIX)
            record.write_text(f"{tmp_lib.stat().st_size} {file_sha256(tmp_lib)}\n")
            os.replace(record, self.directory / record.name)  # the record first: a library never lacks one
            os.replace(tmp_lib, lib)  # atomic: readers see no file or a complete one

    def _check(self, lib: Path) -> str | None:
        """Why ``lib`` must not be loaded (damaged, substituted, unrecorded), or None."""
        record = lib.with_name(lib.name + SUM_SUFFIX)
        try:
            size, digest = record.read_text().split()
        except (OSError, ValueError):
            return "has no build record"
        try:
            if lib.stat().st_size != int(size):
                return f"is {lib.stat().st_size} bytes, {size} when it was built (damaged)"
            if file_sha256(lib) != digest:
                return "does not match its build record (damaged or replaced)"
        except OSError as exc:
            return f"cannot be read ({exc.strerror})"
        return None

    def _ensure_writable(self) -> None:
        """Create the directory, or fall back to a temporary one (with a warning) where it cannot be written.

        Under a lock, with a probe named by process and thread: the design's stages build from threads of one process,
        and two threads' probes of one name (one unlinking the other's) sent a new cache to a temporary directory."""
        with _WRITABLE:
            self._ensure_writable_locked()

    def _ensure_writable_locked(self) -> None:
        try:
            self.directory.mkdir(parents=True, exist_ok=True)
            probe = self.directory / f".write-test-{os.getpid()}-{threading.get_ident()}"
            probe.write_text("")
            probe.unlink()
        except OSError as exc:
            fallback = Path(tempfile.mkdtemp(prefix="calibopt-cache-"))
            warn_once(f"calibopt: warning: the compiled-code cache {self.directory} cannot be written "
                      f"({exc.strerror or exc}); using {fallback} for this run (set CALIBOPT_CACHE_DIR)")
            self.directory = fallback

    def load(self, path: Path) -> ctypes.CDLL:
        """Load a library of this cache once per process."""
        with _LOCK:
            if str(path) not in self._loaded:
                self._loaded[str(path)] = ctypes.CDLL(str(path))
            return self._loaded[str(path)]

    def library(self, source: str, signatures: dict[str, tuple[str, str]], native: bool = False,
                libs: tuple[str, ...] = ()) -> ctypes.CDLL:
        """Build (or find) and load ``source``, declaring ``signatures`` (:func:`calibopt.codegen.cbuf.declare`)."""

        lib = self.load(self.build(source, native, libs))
        for name, (args, ret) in signatures.items():
            declare(lib, name, args, ret)
        return lib

    def entries(self) -> list[CacheEntry]:
        """What calibopt wrote here: each recorded library, its source and its record."""
        if not self.directory.is_dir():
            return []
        out = []
        for record in sorted(self.directory.glob(f"calibopt_*.so{SUM_SUFFIX}")):
            lib = record.with_name(record.name[: -len(SUM_SUFFIX)])
            for f in (lib, lib.with_suffix(".c"), record):
                if f.is_file():
                    out.append(CacheEntry(f, f.stat().st_size))
        return out

    def damaged(self) -> list[tuple[Path, str]]:
        """Recorded libraries that would be rebuilt, with the reason."""
        return [(e.path, p) for e in self.entries() if e.path.suffix == ".so" and (p := self._check(e.path))]

    def clear(self) -> int:
        """Delete what :meth:`entries` lists and any killed build (``.build-*``); return how many of those it removed
        (the empty build locks, ``.calibopt_*.lock``, go too, uncounted)."""
        entries = self.entries()
        for e in entries:
            e.path.unlink(missing_ok=True)
        # only a folder calibopt's build made (its marker inside, not through a link): a user's .build-notes/ stays
        builds = [d for d in self.directory.glob(".build-*")
                  if d.is_dir() and not d.is_symlink() and (d / BUILD_MARKER).is_file()
                  and not (d / BUILD_MARKER).is_symlink()] if self.directory.is_dir() else []
        for d in builds:
            shutil.rmtree(d, ignore_errors=True)
        locks = [f for f in self.directory.glob(f".calibopt_*{LOCK_SUFFIX}") if f.is_file() and not f.is_symlink()
                 ] if self.directory.is_dir() else []
        for f in locks:
            f.unlink(missing_ok=True)
        self._verified.clear()
        return len(entries) + len(builds)


@contextlib.contextmanager
def _held(lock_path: Path):
    """Hold an exclusive lock on ``lock_path`` (created if needed) across processes and threads (``flock`` locks
    an open file: two opens conflict even in one process); without ``fcntl`` (not POSIX) nothing is held."""
    if fcntl is None:
        yield
        return
    with open(lock_path, "a") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


_CACHES: dict[Path, CompiledCache] = {}


def default_cache() -> CompiledCache:
    """The cache of :func:`default_directory` (one object per directory and process)."""
    d = default_directory()
    if d not in _CACHES:
        _CACHES[d] = CompiledCache(d)
    return _CACHES[d]


@functools.cache
def _external_cached(fn_name: str, source: str) -> ca.Function:
    return ca.external(fn_name, str(default_cache().build(source)))


def external(fn: ca.Function, derivatives: bool = False) -> ca.Function:
    """``fn`` as CasADi-generated C compiled by gcc (cached on disk), loaded with ``casadi.external``.

    ``derivatives``: its forward and reverse derivatives in the same library (``fwd1_<name>``, ``adj1_<name>``,
    which ``casadi.external`` finds by name), so graphs built on it differentiate in C too.
    Falls back to ``fn`` itself (the virtual machine, with a warning) when there is no C compiler.
    """
    cg = ca.CodeGenerator(f"{fn.name()}.c", {"with_header": False, "verbose": False})
    cg.add(fn)
    if derivatives:
        cg.add(fn.forward(1))
        cg.add(fn.reverse(1))
    try:
        return _external_cached(fn.name(), cg.dump())
    except CompilerUnavailable as exc:
        warn_once(f"calibopt: warning: {exc}; {fn.name()} runs on the CasADi virtual machine (slower)")
        return fn
