"""C code generation and the on-disk cache of compiled nonlinear-simulator libraries.

The generated source is keyed by its SHA-256 (with the compiler flags and the CasADi
version); the library is compiled in a temporary directory next to the cache and moved
into place with one ``os.replace`` (atomic: concurrent builders are safe).  This is the
only module of the package that renames files outside :mod:`zihdesign._core.io`.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
import time
from pathlib import Path
from typing import Any

import casadi as ca

from zihdesign._core.warnings import warn
from zihdesign.errors import SimulationError

__all__ = ["default_cache_dir"]

# --------------------------------------------------------------------------------------
# compilation and caching
# --------------------------------------------------------------------------------------


def default_cache_dir() -> Path:
    """``$ZIHDESIGN_CACHE_DIR`` or ``$XDG_CACHE_HOME/zihdesign/casadi`` (``~/.cache``)."""
    env = os.environ.get("ZIHDESIGN_CACHE_DIR")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "zihdesign" / "casadi"


def _find_compiler() -> str | None:
    for cand in (os.environ.get("CC"), "gcc", "cc", "clang"):
        if cand and shutil.which(cand):
            return shutil.which(cand)
    return None


_CFLAGS = ["-O2", "-shared", "-fPIC", "-fno-math-errno"]
_PROCESS_CACHE: dict[tuple, dict[str, Any]] = {}


def _compile_functions(
    funcs: list[ca.Function], backend: str, cache_dir: Path | None
) -> dict[str, Any]:
    """Return {"funcs": {name: Function}, "backend", "cache_path", "cache_hit", ...}."""
    info: dict[str, Any] = {"casadi_version": ca.__version__}
    names = [f.name() for f in funcs]
    if backend == "vm":
        info.update(backend="casadi-vm", reason="backend='vm' requested")
        info["funcs"] = dict(zip(names, funcs, strict=True))
        return info
    t0 = time.perf_counter()
    cg = ca.CodeGenerator("zih_nl.c", {"with_header": False})
    for fn in funcs:
        cg.add(fn)
    src = cg.dump()
    compiler = _find_compiler()
    key = hashlib.sha256(
        (src + "\n" + " ".join(_CFLAGS) + "\n" + ca.__version__).encode()
    ).hexdigest()
    info["source_sha256"] = key
    info["codegen_seconds"] = time.perf_counter() - t0

    def fallback(reason: str) -> dict[str, Any]:
        if backend == "c":
            raise SimulationError(f"C backend unavailable: {reason}", field="backend")
        warn(f"zihdesign nonlinear simulator: {reason}; falling back to the CasADi virtual "
             "machine (much slower)")
        info.update(backend="casadi-vm", reason=reason)
        info["funcs"] = dict(zip(names, funcs, strict=True))
        return info

    if compiler is None:
        return fallback("no C compiler found (gcc, cc, clang or $CC)")
    cdir = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    so_path = cdir / f"zih_nl_{key[:24]}.so"
    info["cache_path"] = str(so_path)
    info["compiler"] = compiler
    t1 = time.perf_counter()
    if so_path.exists():
        info["cache_hit"] = True
    else:
        info["cache_hit"] = False
        try:
            cdir.mkdir(parents=True, exist_ok=True)
            with tempfile.TemporaryDirectory(dir=cdir) as tmp:
                c_file = Path(tmp) / "zih_nl.c"
                c_file.write_text(src)
                tmp_so = Path(tmp) / "out.so"
                proc = subprocess.run(
                    [compiler, *_CFLAGS, "-o", str(tmp_so), str(c_file), "-lm"],
                    capture_output=True,
                    text=True,
                    timeout=600,
                )
                if proc.returncode != 0:
                    return fallback(f"compilation failed: {proc.stderr.strip()[:500]}")
                os.replace(tmp_so, so_path)  # atomic: concurrent builders are safe
        except (OSError, subprocess.SubprocessError) as exc:
            return fallback(f"compilation failed: {exc}")
    info["compile_seconds"] = time.perf_counter() - t1
    try:
        info["funcs"] = {nm: ca.external(nm, str(so_path)) for nm in names}
    except Exception as exc:  # pragma: no cover - broken cache entry
        return fallback(f"could not load {so_path}: {exc}")
    info["backend"] = "c"
    return info
