"""C code generation, the on-disk cache of compiled nonlinear-simulator libraries, and
the direct (ctypes) calls of the compiled functions on numpy buffers.

The generated source is keyed by its SHA-256 (with the compiler flags and the CasADi
version); the library is compiled in a temporary directory next to the cache and moved
into place with one ``os.replace`` (atomic: concurrent builders are safe).  This is the
only module of the package that renames files outside :mod:`zihdesign._core.io`.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import subprocess
import tempfile
import time
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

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
        lib = _load_library(so_path)
        info["funcs"] = {
            fn.name(): _DirectFunction(lib, fn) if _dense(fn) else ca.external(fn.name(), str(so_path))
            for fn in funcs
        }
    except Exception as exc:  # pragma: no cover - broken cache entry
        return fallback(f"could not load {so_path}: {exc}")
    info["backend"] = "c"
    return info


# --------------------------------------------------------------------------------------
# calling the compiled functions on numpy buffers
# --------------------------------------------------------------------------------------

_CASADI_INT = ctypes.c_longlong  # the generated code's casadi_int (checked on loading)
_PTRS = ctypes.POINTER(ctypes.c_void_p)


def _load_library(so_path: Path) -> ctypes.CDLL:
    lib = ctypes.CDLL(str(so_path))
    # the sizes the C file was generated with: casadi_int = long long, casadi_real = double
    for what, want in (("casadi_int_size", ctypes.sizeof(_CASADI_INT)), ("casadi_real_size", 8)):
        fn = getattr(lib, f"zih_nl_{what}", None)
        if fn is not None:
            fn.restype = ctypes.c_int
            got = fn()
            if got != want:
                raise SimulationError(f"{so_path}: {what} {got}, expected {want}", field="backend")
    return lib


def _dense(fn: ca.Function) -> bool:
    return all(fn.sparsity_in(i).is_dense() for i in range(fn.n_in())) and all(
        fn.sparsity_out(i).is_dense() for i in range(fn.n_out())
    )


class _DirectFunction:
    """A compiled CasADi function called through ctypes on numpy buffers.

    ``casadi.external`` converts every numpy argument to a ``DM`` and every result back
    to numpy on each call, which cost 28 % of the simulation loop (issue 15) and three
    to eight times the C code's own time for the small per-interval functions (measured
    on the Section V-A model: ``zih_records0`` 40 us direct against 170 us, ``zih_update``
    90 against 350, ``zih_piece`` 150 against 240).  Here each argument is handed to the
    generated C entry point ``name(arg, res, iw, w, mem)`` as a pointer to its
    column-major float64 buffer and each result is written straight into a new
    Fortran-ordered numpy array of the function's output shape.  Only functions whose
    inputs and outputs are all dense are wrapped (their buffers are the matrices
    themselves); the work vectors are allocated per call, so threads may share one.
    Called like the CasADi function: positional arguments, one array for one output,
    else a tuple.
    """

    def __init__(self, lib: ctypes.CDLL, fn: ca.Function) -> None:
        name = fn.name()
        self.name = name
        self._fn = getattr(lib, name)
        self._fn.restype = ctypes.c_int
        self._fn.argtypes = [_PTRS, _PTRS, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int]
        work = getattr(lib, f"{name}_work")
        work.restype = ctypes.c_int
        sizes = [_CASADI_INT() for _ in range(4)]
        if work(*(ctypes.byref(v) for v in sizes)) != 0:
            raise SimulationError(f"{name}_work failed", field="backend")
        self._n_arg, self._n_res, self._n_iw, self._n_w = (int(v.value) for v in sizes)
        self._in = [(fn.size1_in(i), fn.size2_in(i)) for i in range(fn.n_in())]
        self._out = [(fn.size1_out(i), fn.size2_out(i)) for i in range(fn.n_out())]

    def _buffer(self, i: int, a: Any) -> np.ndarray:
        n1, n2 = self._in[i]
        arr = np.asarray(a, dtype=float)
        if arr.size == n1 * n2 and (arr.ndim < 2 or n1 == 1 or n2 == 1 or arr.shape == (n1, n2)):
            return np.asfortranarray(arr.reshape(n1, n2))  # vectors in either orientation
        raise SimulationError(
            f"internal: argument {i} of {self.name} has shape {arr.shape}, expected {(n1, n2)}",
            field="backend",
        )

    def __call__(self, *args: Any) -> Any:
        if len(args) != len(self._in):
            raise SimulationError(
                f"internal: {self.name} takes {len(self._in)} arguments, got {len(args)}",
                field="backend",
            )
        bufs = [self._buffer(i, a) for i, a in enumerate(args)]  # kept alive during the call
        outs = [np.empty(shape, order="F") for shape in self._out]
        arg = (ctypes.c_void_p * max(1, self._n_arg))()
        res = (ctypes.c_void_p * max(1, self._n_res))()
        for i, b in enumerate(bufs):
            arg[i] = b.ctypes.data
        for j, o in enumerate(outs):
            res[j] = o.ctypes.data
        iw = np.empty(max(1, self._n_iw), dtype=np.int64)
        w = np.empty(max(1, self._n_w))
        rc = self._fn(
            ctypes.cast(arg, _PTRS), ctypes.cast(res, _PTRS), iw.ctypes.data, w.ctypes.data, 0
        )
        if rc != 0:
            raise SimulationError(f"compiled {self.name} returned {rc}", field="backend")
        return outs[0] if len(outs) == 1 else tuple(outs)
