"""Output files: the one atomic writer, staged output sets, sha256 indexes and the OUT lock.

Everything zihdesign writes to disk goes through this module, so that the guarantees
below hold for every command and for the Python API alike:

* **Atomic files.** :func:`write_atomic` writes a unique temporary name beside the
  target and renames it over the target; a reader sees the old file or the new one.
* **Consistent sets.** A command's outputs (e.g. simulation.json, trajectories.npz,
  consensus.png) are written into a staging folder ``OUT/.staging-<pid>-<random>/``
  (:func:`stage`) and published together by :meth:`Staging.publish`: the old index is
  moved aside first, the companions are renamed in, and the index JSON, which records
  the sha256 and size of every companion in its ``outputs`` block, is renamed in last.
  Any failure before that last rename rolls the folder back to the old set; SIGINT and
  SIGTERM are held off during the few renames so a publish is never cut in half.
  :func:`check_outputs` lets every loader verify that the files belong together.
* **One writer at a time.** :func:`lock` takes an advisory ``fcntl.flock`` on
  ``OUT/.zihdesign.lock`` (the holder's pid and command are written into it); a second
  run into the same OUT fails at once naming the holder, or waits.
* **Usual file modes.** Files get ``0o666 & ~umask`` (never mkstemp's 0600).

This module imports nothing from zihdesign except :mod:`zihdesign.errors`, so the
library (simulators, report) and the CLI can all use it.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import hashlib
import json
import math
import os
import secrets
import shutil
import signal
import sys
import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from zihdesign.errors import OutputError, ZihError

__all__ = [
    "LOCK_NAME",
    "STAGING_PREFIX",
    "Staging",
    "check_outputs",
    "decode_utf8",
    "file_digest",
    "lock",
    "parse_json",
    "prepare_out",
    "read_json",
    "read_text",
    "read_verified",
    "stage",
    "to_jsonable",
    "write_atomic",
]

#: The advisory lock file inside an output folder.
LOCK_NAME = ".zihdesign.lock"
#: Staging folders are ``OUT/<STAGING_PREFIX><pid>-<random>``.
STAGING_PREFIX = ".staging-"
_TMP_SUFFIX = ".tmp"
_CHUNK = 1 << 20
_SIGNALS = (signal.SIGINT, signal.SIGTERM)


# ============================================================================ files
def to_jsonable(value: Any, *, nan: str = "none") -> Any:
    """``value`` as JSON-ready Python objects: the one conversion every result uses.

    numpy arrays become nested lists, numpy scalars Python scalars, tuples lists and
    mapping keys strings. ``nan="none"`` turns NaN into ``None`` (strict JSON has no NaN);
    ``nan="keep"`` keeps it for files written with ``allow_nan=True``.
    """
    if nan not in ("none", "keep"):
        raise ValueError(f"nan must be 'none' or 'keep', got {nan!r}")
    if value is None or isinstance(value, (bool, int, str)):
        return value
    if isinstance(value, np.ndarray):
        if value.dtype.kind == "f" and nan == "none":
            obj = value.astype(object)
            obj[np.isnan(value)] = None
            return obj.tolist()
        return value.tolist()
    if isinstance(value, Mapping):
        return {str(k): to_jsonable(v, nan=nan) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [to_jsonable(v, nan=nan) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and nan == "none" and math.isnan(value):
        return None
    return value


def prepare_out(out: str | Path, *, what: str | None = None) -> Path:
    """Create the output folder ``out`` (and parents) or explain in one line why not.

    Raises
    ------
    OutputError
        ``out`` is an existing file, a dangling symlink, not writable, or cannot be
        created; the message names the path.
    """
    out = Path(out)
    if out.is_symlink() and not out.exists():
        raise OutputError(
            f"{out} is a dangling symlink (to {os.readlink(out)}); give a folder", field=what
        )
    if out.exists() and not out.is_dir():
        raise OutputError(f"{out} exists and is not a folder; give a folder", field=what)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"cannot create the folder {out} ({_reason(exc)})", field=what) from None
    if not os.access(out, os.W_OK | os.X_OK):
        raise OutputError(f"the folder {out} is not writable", field=what)
    return out


def _reason(exc: OSError) -> str:
    return exc.strerror or type(exc).__name__


def _umask() -> int:
    # os.umask can only be read by setting it; restore at once (single call site, no state)
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _temp_name(target: Path) -> Path:
    return target.with_name(f".{target.name}.{os.getpid()}-{secrets.token_hex(4)}{_TMP_SUFFIX}")


def _write_new(path: Path, data: bytes, *, fsync: bool) -> None:
    # os.open with 0o666 lets the umask decide the mode, as for any ordinary file
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    with os.fdopen(fd, "wb") as fh:
        fh.write(data)
        if fsync:
            fh.flush()
            os.fsync(fh.fileno())


def write_atomic(path: str | Path, data: str | bytes, *, fsync: bool = True) -> Path:
    """Write ``data`` to ``path`` so that a reader sees the old file or the new one.

    The data go to a unique temporary name beside ``path`` (mode ``0o666 & ~umask``),
    which is then renamed over ``path``; on any failure or interrupt the temporary file
    is removed.

    Parameters
    ----------
    path : path
        The target file; its folder must exist.
    data : str or bytes
        Text is encoded as UTF-8.
    fsync : bool
        Flush the data to disk before the rename.

    Returns
    -------
    Path
    """
    path = Path(path)
    if path.is_dir():
        raise OutputError(f"{path} is a folder; cannot write a file there", field=str(path))
    raw = data.encode("utf-8") if isinstance(data, str) else bytes(data)
    tmp = _temp_name(path)
    try:
        _write_new(tmp, raw, fsync=fsync)
        os.replace(tmp, path)
    except BaseException as exc:
        tmp.unlink(missing_ok=True)
        if isinstance(exc, OSError):
            raise OutputError(f"cannot write {path} ({_reason(exc)})", field=str(path)) from None
        raise
    return path


def file_digest(path: str | Path) -> dict[str, Any]:
    """``{"sha256": hex, "bytes": size}`` of a file."""
    h = hashlib.sha256()
    size = 0
    with open(path, "rb") as fh:
        while chunk := fh.read(_CHUNK):
            h.update(chunk)
            size += len(chunk)
    return {"sha256": h.hexdigest(), "bytes": size}


def check_outputs(folder: str | Path, index: Mapping[str, Any], index_name: str) -> None:
    """Check that the companions an index JSON lists are the files it was written with.

    Parameters
    ----------
    folder : path
        The folder holding the index and its companions.
    index : mapping
        The parsed index JSON; its ``outputs`` block maps file names to
        ``{"sha256", "bytes"}``. An index without ``outputs`` has no companions.
    index_name : str
        The index file's name, for messages.

    Raises
    ------
    OutputError
        A companion is missing, or its size or sha256 differs: the message names the
        file that does not belong.
    """
    outputs = index.get("outputs") or {}
    if not isinstance(outputs, Mapping):
        raise OutputError("the outputs block must be a table of file digests",
                          field=f"{index_name}: outputs")
    folder = Path(folder)
    for name, want in outputs.items():
        if not isinstance(want, Mapping) or "sha256" not in want or Path(name).name != name:
            raise OutputError(f"malformed outputs entry {name!r}", field=f"{index_name}: outputs")
        p = folder / name
        if not p.is_file():
            raise OutputError(
                f"{name} is missing from {folder} (listed in {index_name}); the set is "
                "incomplete, rerun the command",
                field=str(p),
            )
        if "bytes" in want and p.stat().st_size != want["bytes"]:
            got = {"bytes": p.stat().st_size, "sha256": None}
        else:
            got = file_digest(p)
        if got["sha256"] != want["sha256"]:
            raise OutputError(
                f"{name} does not belong to {index_name} (recorded sha256 "
                f"{str(want['sha256'])[:12]}…, {want.get('bytes')} bytes; on disk "
                f"{got['bytes']} bytes); the folder mixes files of two runs, rerun the command",
                field=str(p),
            )


def read_text(path: str | Path, *, what: str | None = None,
              max_bytes: int | None = None) -> str:
    """Read a UTF-8 text file, or fail in one line naming the file and the problem.

    Parameters
    ----------
    path : path
    what : str, optional
        The field of the error (default: the path).
    max_bytes : int, optional
        Refuse larger files before reading them.
    """
    path = Path(path)
    what = what or str(path)
    if path.is_dir():
        raise OutputError("is a folder, not a file", field=what)
    try:
        if max_bytes is not None and path.stat().st_size > max_bytes:
            raise OutputError(f"larger than {max_bytes} bytes", field=what)
        raw = path.read_bytes()
    except FileNotFoundError:
        raise OutputError("no such file", field=what) from None
    except OSError as exc:
        raise OutputError(f"cannot read it ({_reason(exc)})", field=what) from None
    return decode_utf8(raw, what=what)


def decode_utf8(raw: bytes, *, what: str, error: type[ZihError] | None = None) -> str:
    """``raw`` as UTF-8 text (a BOM is dropped); other encodings fail in one line.

    ``error`` is the exception class raised (default :class:`OutputError`; the spec
    loader passes ``SpecError``), with ``what`` as its field.
    """
    error = error or OutputError
    if raw.startswith((b"\xff\xfe", b"\xfe\xff")):
        raise error("UTF-16 encoded; save it as UTF-8", field=what)
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = raw[: exc.start].count(b"\n") + 1
        raise error(
            f"not UTF-8 (byte 0x{raw[exc.start]:02x} on line {line}; Latin-1 or another "
            "encoding?); save it as UTF-8",
            field=what,
        ) from None


def read_json(path: str | Path, *, what: str | None = None,
              max_bytes: int | None = None) -> dict:
    """Read a JSON object from a file, or fail in one line (missing, encoding, syntax,
    nesting too deep, not an object); the error's field is ``what`` or the path."""
    path = Path(path)
    what = what or str(path)
    return parse_json(read_text(path, what=what, max_bytes=max_bytes), what=what)


def parse_json(text: str, *, what: str) -> dict:
    """JSON text as a dict, with one-line errors whose field is ``what``."""
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise OutputError(f"not valid JSON ({exc})", field=what) from None
    except RecursionError:
        raise OutputError("JSON nested too deeply to be a zihdesign file", field=what) from None
    if not isinstance(data, dict):
        raise OutputError(f"must hold a JSON object, got {type(data).__name__}", field=what)
    return data


def read_verified(folder: str | Path, index: Mapping[str, Any], index_name: str,
                  name: str) -> bytes:
    """The bytes of the companion ``name``, checked against the index in the same read.

    Hashing the very bytes that are then used closes the gap between a check and a
    later read, in which another run could publish a new file.

    Raises
    ------
    OutputError
        ``name`` is not listed, missing, or its sha256 differs.
    """
    want = (index.get("outputs") or {}).get(name)
    p = Path(folder) / name
    if not isinstance(want, Mapping) or "sha256" not in want:
        raise OutputError(f"{name} is not listed in the outputs of {index_name}", field=str(p))
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise OutputError(f"{name} is missing or unreadable ({_reason(exc)})",
                          field=str(p)) from None
    if hashlib.sha256(data).hexdigest() != want["sha256"]:
        raise OutputError(
            f"{name} does not belong to {index_name} (recorded sha256 "
            f"{str(want['sha256'])[:12]}…); the folder mixes files of two runs, rerun the "
            "command",
            field=str(p),
        )
    return data


# ============================================================================ staging
@dataclass(frozen=True)
class Staging:
    """A staging folder inside OUT; see :func:`stage`.

    Attributes
    ----------
    out : Path
        The output folder.
    folder : Path
        The staging folder ``OUT/.staging-<pid>-<random>``.
    index_name : str
        The index JSON written last (e.g. ``simulation.json``).
    """

    out: Path
    folder: Path
    index_name: str
    #: Companions registered by :meth:`path`, in order (the list, not the field, grows).
    _names: list[str] = field(default_factory=list, repr=False)

    def path(self, name: str) -> Path:
        """Where to write the companion ``name`` (a plain file name) in the staging folder."""
        if Path(name).name != name or name in ("", ".", "..") or name == self.index_name:
            raise OutputError(f"not a companion file name: {name!r}", field="outputs")
        if name not in self._names:
            self._names.append(name)
        return self.folder / name

    def write(self, name: str, data: str | bytes) -> Path:
        """Write the companion ``name`` into the staging folder."""
        p = self.path(name)
        _write_new(p, data.encode("utf-8") if isinstance(data, str) else data, fsync=False)
        return p

    def publish(self, index: Mapping[str, Any], *,
                replaces: tuple[str, ...] = ()) -> dict[str, Path]:
        """Write the index with an ``outputs`` block and move the whole set into OUT.

        Parameters
        ----------
        index : mapping
            The index JSON content; ``outputs`` (sha256 and bytes of every staged
            companion) is added.
        replaces : tuple of str
            Further file names of the old set to remove (e.g. report figures the new
            set does not have), so that no stale companion is left behind.

        Returns
        -------
        dict
            ``{name: final path}`` for the index and every companion.
        """
        names = [n for n in self._names if (self.folder / n).is_file()]
        for n in (*names, self.index_name):
            _refuse_folder(self.out, n)
        content = dict(index)
        content["outputs"] = {n: file_digest(self.folder / n) for n in names}
        text = json.dumps(content, indent=2, allow_nan=True) + "\n"
        _write_new(self.folder / self.index_name, text.encode("utf-8"), fsync=True)
        for n in names:  # the data must be on disk before the index that vouches for it
            _fsync_file(self.folder / n)
        order = [*names, self.index_name]
        old = [*_listed_outputs(self.out / self.index_name), *replaces]
        stale = list(dict.fromkeys(n for n in old if n not in order))
        with _signals_held():
            _swap(self.out, self.folder, order, stale)
        return {n: self.out / n for n in order}


def _refuse_folder(out: Path, name: str) -> None:
    p = out / name
    if p.is_dir() and not p.is_symlink():
        raise OutputError(
            f"{p} is a folder, so the file {name} cannot be written there; remove it or "
            "choose another output folder"
        )


def _listed_outputs(index: Path) -> list[str]:
    """The companions the old index lists (its set is replaced as a whole)."""
    try:
        outputs = json.loads(index.read_text(encoding="utf-8")).get("outputs") or {}
    except (OSError, ValueError, RecursionError, AttributeError):
        return []
    if not isinstance(outputs, dict):
        return []
    return [n for n in outputs if isinstance(n, str) and n and Path(n).name == n
            and n not in (".", "..", LOCK_NAME)]


def _fsync_file(p: Path) -> None:
    fd = os.open(p, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _swap(out: Path, staged: Path, order: list[str], stale: list[str]) -> None:
    """Move ``order`` (index last) from ``staged`` into ``out``; roll back on failure."""
    backup = staged / ".old"
    backup.mkdir()
    index = order[-1]
    moved_aside: list[str] = []
    moved_in: list[str] = []
    try:
        # the old index goes first: from here on no reader can take the folder for a set
        for n in (index, *order[:-1], *stale):
            if (out / n).is_file() or (out / n).is_symlink():
                os.replace(out / n, backup / n)
                moved_aside.append(n)
        for n in order:
            os.replace(staged / n, out / n)
            moved_in.append(n)
    except BaseException:
        for n in reversed(moved_in):
            with contextlib.suppress(OSError):
                os.replace(out / n, staged / n)
        for n in reversed(moved_aside):
            with contextlib.suppress(OSError):
                os.replace(backup / n, out / n)
        raise


@contextlib.contextmanager
def _signals_held() -> Iterator[None]:
    """Hold SIGINT/SIGTERM for the few renames of a publish (main thread only)."""
    if not hasattr(signal, "pthread_sigmask"):  # pragma: no cover - POSIX only
        yield
        return
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.pthread_sigmask(signal.SIG_BLOCK, _SIGNALS)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


@contextlib.contextmanager
def stage(out: str | Path, index_name: str) -> Iterator[Staging]:
    """A staging folder in ``out`` for one output set; removed on exit.

    Write companions with :meth:`Staging.path` / :meth:`Staging.write` and finish with
    :meth:`Staging.publish`. If the block is left without publishing (an error, an
    interrupt), the staging folder and everything in it are removed and ``out`` keeps
    its old set.
    """
    out = prepare_out(out)
    _refuse_folder(out, index_name)
    _remove_stale(out)
    folder = Path(os.path.realpath(out)) / f"{STAGING_PREFIX}{os.getpid()}-{secrets.token_hex(4)}"
    # mkdir is inside the try: an interrupt right after it must still remove the folder
    try:
        try:
            folder.mkdir()
        except OSError as exc:
            raise OutputError(f"cannot write into {out} ({_reason(exc)})") from None
        try:
            yield Staging(out, folder, index_name)
        except OSError as exc:
            raise OutputError(f"cannot write into {out} ({_reason(exc)})",
                              field=str(out)) from exc
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _remove_stale(out: Path) -> None:
    """Remove staging folders and temp files left by processes that were SIGKILLed."""
    try:
        entries = list(out.iterdir())
    except OSError:
        return
    for p in entries:
        name = p.name
        if name.startswith(STAGING_PREFIX):
            pid = name[len(STAGING_PREFIX):].split("-", 1)[0]
        elif name.startswith(".") and name.endswith(_TMP_SUFFIX):
            pid = name.rsplit(".", 2)[-2].split("-", 1)[0] if name.count(".") >= 3 else ""
        else:
            continue
        if pid.isdigit() and int(pid) != os.getpid() and not _alive(int(pid)):
            if p.is_dir():
                shutil.rmtree(p, ignore_errors=True)
            else:
                p.unlink(missing_ok=True)


# ============================================================================ the lock
def _holder(fd: int) -> str:
    try:
        os.lseek(fd, 0, os.SEEK_SET)
        return os.read(fd, 4096).decode("utf-8", "replace").strip()
    except OSError:
        return ""


@contextlib.contextmanager
def lock(out: str | Path, *, command: str | None = None, wait: bool = False,
         poll: float = 0.1, on_wait: Callable[[str], None] | None = None,
         hint: str = "wait for it, write elsewhere, or lock with wait=True") -> Iterator[Path]:
    """Hold the advisory lock ``OUT/.zihdesign.lock`` for the block.

    Parameters
    ----------
    out : path
        The output folder (created if needed).
    command : str, optional
        Written into the lock file with the pid, so a second run can name the holder.
    wait : bool
        Wait for the holder to finish instead of failing at once.
    poll : float
        Seconds between attempts while waiting.
    on_wait : callable, optional
        Called once with the holder's description when the lock is busy and ``wait``.
    hint : str
        What the error message suggests (the CLI names its own options).

    Raises
    ------
    OutputError
        The lock is held by another process and ``wait`` is false.

    Notes
    -----
    The lock is re-entrant within one process (the lock file names our pid while it is
    held), so a library call that locks inside a CLI command that already holds it
    does not deadlock.
    """
    out = prepare_out(out)
    path = out / LOCK_NAME
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
    except OSError as exc:
        raise OutputError(f"cannot create the lock {path} ({_reason(exc)})") from None
    try:
        told = False
        while True:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except OSError as exc:
                if exc.errno not in (errno.EAGAIN, errno.EACCES, errno.EWOULDBLOCK):
                    raise
            holder = _holder(fd)
            if holder.split(" ", 1)[0] == str(os.getpid()):
                yield path  # our own lock, taken further up this process
                return
            if not wait:
                raise OutputError(
                    f"{out} is in use by another zihdesign run ({holder or 'unknown holder'}); "
                    + hint
                )
            if not told and on_wait is not None:
                on_wait(holder)
                told = True
            time.sleep(poll)
        os.ftruncate(fd, 0)
        cmd = command if command is not None else " ".join(sys.argv)
        os.pwrite(fd, f"{os.getpid()} {cmd}\n".encode("utf-8", "replace"), 0)
        try:
            yield path
        finally:
            with contextlib.suppress(OSError):
                os.ftruncate(fd, 0)
    finally:
        os.close(fd)  # closing the descriptor releases the flock
