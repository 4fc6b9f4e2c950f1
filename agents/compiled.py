"""CasADi functions compiled to machine code once, and shared by every process.

CasADi evaluates an SX function on its virtual machine: the SQP's oracle for the marine
problem is 27,000 instructions, about 0.9 MB that every agent's process holds and walks
through each iteration. With many agents on few cores those instructions fall out of
the cache between one agent's turns, and solves slow down with the fleet's size.
Generated C, compiled with the system's C compiler, evaluates about eight times faster
and, loaded from one shared library file, is the same physical memory in every process.

The library is cached under the source's hash, so a problem's structure is compiled
once per machine; a lock makes the agents that start together wait for the first one
rather than compile it six times, and the one that compiles says so and how long it
took. Without a compiler, or when compiling fails, the function stays on the virtual
machine, with one warning.
"""

from __future__ import annotations

import fcntl
import hashlib
import logging
import os
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

import casadi as ca

log = logging.getLogger("flotilla.compiled")


def cache_dir() -> Path:
    """$FLOTILLA_CACHE, or flotilla/ under the user's cache folder."""
    if env := os.environ.get("FLOTILLA_CACHE"):
        return Path(env)
    return Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "flotilla"


def compiled(f: ca.Function, cache: Path | None = None) -> ca.Function:
    """`f` as compiled code with the same inputs and outputs, or `f` itself if it cannot
    be compiled here."""
    compiler = shutil.which(os.environ.get("CC", "cc"))
    if compiler is None:
        log.warning(
            "no C compiler: %s stays on CasADi's virtual machine, and solves take 3 to 4 "
            "times as long; install one (apt-get install gcc, or set CC) or set "
            "solver.compile=false",
            f.name(),
        )
        return f
    cache = cache or cache_dir()
    with tempfile.TemporaryDirectory() as tmp:
        source = Path(tmp) / f"{f.name()}.c"
        gen = ca.CodeGenerator(source.name, {"with_header": False})
        gen.add(f)
        gen.generate(f"{tmp}/")
        digest = hashlib.sha256(source.read_bytes()).hexdigest()[:20]
        library = cache / f"{f.name()}-{digest}.so"
        try:
            cache.mkdir(parents=True, exist_ok=True)
            with open(cache / f"{library.name}.lock", "w") as lock:
                fcntl.flock(lock, fcntl.LOCK_EX)
                if not library.exists():
                    # Once per machine and problem: say so, it takes a while.
                    log.info(
                        "compiling %s with %s, once for this machine (cached in %s)",
                        f.name(),
                        compiler,
                        cache,
                    )
                    t0 = time.perf_counter()
                    _compile(compiler, source, library)
                    log.info("compiled %s in %.1f s", f.name(), time.perf_counter() - t0)
        except (OSError, subprocess.CalledProcessError) as e:
            log.warning("%s stays on CasADi's virtual machine: %s", f.name(), e)
            return f
    return ca.external(f.name(), str(library))


def _compile(compiler: str, source: Path, library: Path) -> None:
    # -O1: an eighth of the virtual machine's time, at a fifth of -O2's compile time.
    partial = library.with_suffix(f".{os.getpid()}.tmp")
    subprocess.run(
        [compiler, "-O1", "-fPIC", "-shared", str(source), "-o", str(partial), "-lm"],
        check=True,
        capture_output=True,
    )
    os.replace(partial, library)  # whole or not at all, for whoever looks next
