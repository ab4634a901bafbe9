"""CasADi functions as generated C, compiled once and cached on disk, else left as they are.

:func:`compiled` turns a CasADi function into the same function evaluated by compiled
code: its C source (``casadi.CodeGenerator``) is compiled to a shared library in a cache
directory keyed by a hash of the source, the compiler and its flags, and loaded with
``casadi.external``; a later call (in this process or another) with the same source
loads the library without compiling. Without a compiler, or when compiling or loading
fails, the function itself comes back with a status saying why: never an exception.

The waypoint NLP's pf stage functions take the network as data (one programme per shape:
sizes, physics options), so their code is per shape, not per network (sum and p5 still
embed it); the compilation (seconds to a minute per function with ``gcc -O1``) is still
long against one solve, which is why the waypoint NLP compiles only when asked
(:data:`ENABLE_ENV`). Processes that ask for one library at once (a sweep's workers)
compile it once: the others wait on a lock file beside it, then load it.

Environment:

* :data:`ENABLE_ENV` (``TRAJOPT_NLP_CODEGEN``): ``1`` compiles the waypoint NLP's
  stage functions where they are shared per shape (pf), and the OCP's mapped stage
  Hessian per network (default off: the CasADi virtual machine evaluates them);
* :data:`CACHE_ENV` (``TRAJOPT_CACHE_DIR``): the cache directory (default
  ``~/.cache/trajopt``; the libraries go in its ``codegen`` subdirectory);
* ``CC``: the C compiler (default ``gcc``, else ``cc``).
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
import threading
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
from filelock import FileLock

__all__ = [
    "CACHE_ENV",
    "ENABLE_ENV",
    "FLAGS",
    "Compiled",
    "cache_dir",
    "compiled",
    "enabled",
    "find_compiler",
]

ENABLE_ENV = "TRAJOPT_NLP_CODEGEN"
CACHE_ENV = "TRAJOPT_CACHE_DIR"
#: Compiler flags: -O1 compiled the NLP's stage functions about twice as fast as -O2 and
#: the code ran as fast or faster (a few very long straight-line functions).
FLAGS: tuple[str, ...] = ("-O1", "-fPIC", "-shared")
#: Seconds one compilation may take before it counts as failed.
TIMEOUT_S = 600.0

# One compilation at a time per process (threads building transcriptions concurrently).
_LOCK = threading.Lock()


@dataclass(frozen=True, eq=False)
class Compiled:
    """A function and how it is evaluated.

    Attributes
    ----------
    function : casadi.Function
        The compiled function (``casadi.external``), or the original one.
    status : str
        ``"compiled"`` (compiled now), ``"cached"`` (loaded from the cache),
        ``"no-compiler"``, or ``"failed: <why>"`` (the original function is returned).
    path : Path or None
        The shared library, when there is one.
    """

    function: ca.Function
    status: str
    path: Path | None = None

    @property
    def native(self) -> bool:
        """Whether the function runs compiled code."""
        return self.status in ("compiled", "cached")


def enabled() -> bool:
    """Whether :data:`ENABLE_ENV` asks for compiled NLP functions."""
    return os.environ.get(ENABLE_ENV, "").strip().lower() in ("1", "true", "yes", "on")


def _file_lock(path: Path) -> FileLock:
    """An exclusive lock on ``path`` shared with other processes, so that two processes
    asking for the same library compile it once: the others wait, then load it.

    The operating system's lock (``flock``, Windows' ``msvcrt.locking``), which it drops
    when its process dies: a killed compiler blocks no one. Never a lock file whose
    existence is the lock (a killed holder would leave it behind): where the file system
    has no such lock, taking it raises and the function is left uncompiled.
    """
    return FileLock(path, thread_local=False, fallback_to_soft=False)


def cache_dir() -> Path:
    """The directory of the compiled libraries (:data:`CACHE_ENV`, else ``~/.cache/trajopt``)."""
    root = os.environ.get(CACHE_ENV) or os.path.join(Path.home(), ".cache", "trajopt")
    return Path(root) / "codegen"


def find_compiler() -> str | None:
    """The C compiler's path: ``$CC``, else ``gcc``, else ``cc``; None if there is none."""
    cc = os.environ.get("CC")
    if cc:
        return shutil.which(cc)
    return shutil.which("gcc") or shutil.which("cc")


def _source(fun: ca.Function, reverse: bool) -> str:
    cg = ca.CodeGenerator(f"{fun.name()}.c", {"with_header": False, "verbose": False})
    cg.add(fun)
    if reverse:
        # ``adj1_<name>``: what casadi.external looks up for the reverse derivative
        cg.add(fun.reverse(1))
    return cg.dump()


def compiled(fun: ca.Function, flags: tuple[str, ...] = FLAGS, reverse: bool = False) -> Compiled:
    """``fun`` as compiled code, from the disk cache if it is there (see the module docstring).

    ``reverse`` also compiles its first-order reverse derivative (CasADi's ``nlpsol``
    differentiates the objective once when it builds a solver; an external function
    without it has no derivative). Never raises: any failure returns ``fun`` itself
    with the reason as its status.
    """
    compiler = find_compiler()
    if compiler is None:
        return Compiled(fun, "no-compiler")
    try:
        source = _source(fun, reverse)
        key = hashlib.sha256(
            "\0".join([source, compiler, *flags, ca.__version__]).encode()
        ).hexdigest()[:24]
        directory = cache_dir()
        lib = directory / f"{fun.name()}_{key}.so"
        with _LOCK:
            if lib.is_file():
                return Compiled(ca.external(fun.name(), str(lib)), "cached", lib)
            directory.mkdir(parents=True, exist_ok=True)
            with _file_lock(lib.with_suffix(".lock")):
                return _compile_locked(fun, source, compiler, flags, lib)
    except Exception as exc:  # no cache directory, a broken library, a timeout...
        return Compiled(fun, f"failed: {type(exc).__name__}: {exc}"[:300])


def _compile_locked(
    fun: ca.Function, source: str, compiler: str, flags: tuple[str, ...], lib: Path
) -> Compiled:
    """Compile ``source`` to ``lib`` (the file lock held), unless another process just did."""
    if lib.is_file():
        return Compiled(ca.external(fun.name(), str(lib)), "cached", lib)
    with tempfile.TemporaryDirectory(dir=lib.parent) as tmp:
        src = Path(tmp) / f"{fun.name()}.c"
        src.write_text(source, encoding="utf-8")
        out = Path(tmp) / lib.name
        run = subprocess.run(
            [compiler, *flags, str(src), "-o", str(out), "-lm"],
            capture_output=True,
            text=True,
            timeout=TIMEOUT_S,
            check=False,
        )
        if run.returncode != 0:
            tail = (run.stderr or run.stdout).strip().splitlines()[-1:] or ["?"]
            return Compiled(
                fun, f"failed: {Path(compiler).name} exit {run.returncode}: {tail[0][:200]}"
            )
        # Atomic: no reader sees half a file (and a process that compiled the same source
        # wrote the same library: either copy is fine).
        os.replace(out, lib)
    return Compiled(ca.external(fun.name(), str(lib)), "compiled", lib)
