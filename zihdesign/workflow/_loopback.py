"""``zihdesign loopback``: the exported agents as separate processes over UDP, through a jammer.

The design's C library is exported and built into ``OUT/agent``; one relay process
(:mod:`zihdesign.codegen._relay`) and N agent processes (``zih_agent_udp``, each with its
own plant model) exchange the protocol's datagrams on 127.0.0.1. The relay drops every
datagram of the attempts the DoS pattern jams — the pattern ``zihdesign simulate`` draws
for the same seed — and each agent decides whether an attempt got through only from the
symbols it received. The final states are compared with :func:`zihdesign.simulate` on
the same pattern and initial states. See docs/deploy.md, "Loopback".
"""

from __future__ import annotations

import ctypes
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from zihdesign._core.io import lock, prepare_out, read_json, to_jsonable, write_atomic
from zihdesign._core.warnings import ZihWarning
from zihdesign.codegen._c_udp import LOOPBACK_MAX_STEPS
from zihdesign.errors import SimulationError, SpecError, ZihError
from zihdesign.workflow._design import Design
from zihdesign.workflow._export import _problem as _recorded_problem
from zihdesign.workflow._export import export_design
from zihdesign.workflow._simulate import simulate

__all__ = [
    "LOOPBACK_JSON",
    "LOOPBACK_MAX_AGENTS",
    "LOOPBACK_MAX_STEPS",
    "LoopbackResult",
    "loopback",
]

#: The result file written into the output folder.
LOOPBACK_JSON = "loopback.json"

#: Agent processes one loopback run starts at most (each is a process and a socket).
LOOPBACK_MAX_AGENTS = 64

#: Relative difference (to the largest simulated state) below which the states are equal.
EQUALS_RTOL = 1e-9

#: Attempts a run makes when ``steps`` is not given.
DEFAULT_STEPS = 400

#: Seconds the relay waits for every agent's hello (start-up includes exec of N programs).
STARTUP_TIMEOUT = 30.0

#: Seconds the build of the agent program may take.
BUILD_TIMEOUT = 300.0


@dataclass(frozen=True)
class LoopbackResult:
    """What a loopback run did and whether it equals the simulation.

    Attributes
    ----------
    directory : str
        The output folder (``loopback.json``, the built library in ``agent/``).
    design : str
        The design's name.
    n_agents, order, steps : int
        Agent processes, plant order and attempts made.
    payload_bits, datagram_bytes : int
        Bits of the symbol in each datagram (the design's ``bits``) and the datagram's
        length with its header.
    dos : dict
        The attack model's table and the seeds (as ``zihdesign simulate`` records them).
    pattern : dict
        The DoS pattern's summary over attempts ``1..steps``: ``successes``,
        ``failures``, ``longest_failure_run``, ``first_success``.
    datagrams : dict
        The relay's counts ``sent`` (received from the agents), ``dropped``,
        ``delivered``, ``stale``, ``stray``, the counts ``expected_*`` computed from the
        pattern and the graph, and ``consistent``.
    agents : tuple of dict
        Per agent: ``id``, ``degree``, ``attempts``, ``sent``, ``received``, ``stale``,
        ``successes`` (attempts it decided got through), ``decisions_equal_pattern``,
        ``diverged``, ``beta``, ``chi``, ``final_state``.
    final_states, simulated_states : tuple of tuple of float
        ``(N, r)``: the agents' ``x(steps)`` (user coordinates) and the simulation's.
    max_relative_difference : float
        ``max |x - x_sim| / max |x_sim|`` over all agents and components.
    equals_simulation : bool
        Every agent decided the pattern, the counts are consistent and
        ``max_relative_difference <= 1e-9``.
    wall_time : float
        Seconds from the first process start to the last exit.
    limits : dict
        ``attempt_timeout``, ``grace``, ``total_timeout`` (seconds) of the run.
    agent_directory : str
        The folder of the library and the agent program that ran (``out/agent``, or
        the ``agent`` folder given).
    """

    directory: str
    design: str
    n_agents: int
    order: int
    steps: int
    payload_bits: int
    datagram_bytes: int
    dos: dict
    pattern: dict
    datagrams: dict
    agents: tuple
    final_states: tuple
    simulated_states: tuple
    max_relative_difference: float
    equals_simulation: bool
    wall_time: float
    limits: dict = field(default_factory=dict)
    agent_directory: str = ""

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (the content of ``loopback.json``)."""
        return {
            "loopback": "udp-127.0.0.1",
            "directory": self.directory,
            "design": self.design,
            "n_agents": self.n_agents,
            "order": self.order,
            "steps": self.steps,
            "payload_bits": self.payload_bits,
            "datagram_bytes": self.datagram_bytes,
            "dos": dict(self.dos),
            "pattern": dict(self.pattern),
            "datagrams": dict(self.datagrams),
            "agents": [dict(a) for a in self.agents],
            "final_states": [list(s) for s in self.final_states],
            "simulated_states": [list(s) for s in self.simulated_states],
            "max_relative_difference": self.max_relative_difference,
            "equals_simulation": self.equals_simulation,
            "wall_time": self.wall_time,
            "limits": dict(self.limits),
            "agent_directory": self.agent_directory,
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> LoopbackResult:
        """Inverse of :meth:`to_dict`."""
        try:
            return cls(
                directory=str(d["directory"]),
                design=str(d["design"]),
                n_agents=int(d["n_agents"]),
                order=int(d["order"]),
                steps=int(d["steps"]),
                payload_bits=int(d["payload_bits"]),
                datagram_bytes=int(d["datagram_bytes"]),
                dos=dict(d["dos"]),
                pattern=dict(d["pattern"]),
                datagrams=dict(d["datagrams"]),
                agents=tuple(dict(a) for a in d["agents"]),
                final_states=tuple(tuple(float(v) for v in s) for s in d["final_states"]),
                simulated_states=tuple(tuple(float(v) for v in s)
                                       for s in d["simulated_states"]),
                max_relative_difference=float(d["max_relative_difference"]),
                equals_simulation=bool(d["equals_simulation"]),
                wall_time=float(d["wall_time"]),
                limits=dict(d.get("limits") or {}),
                agent_directory=str(d.get("agent_directory", "")),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise SpecError(f"malformed loopback record ({exc})", field=LOOPBACK_JSON) from None

    @classmethod
    def from_json(cls, path: str | Path) -> LoopbackResult:
        """Read a ``loopback.json``."""
        return cls.from_dict(read_json(path, what=LOOPBACK_JSON))

    def summary(self) -> str:
        """One line: what ran and whether it equals the simulation."""
        dg = self.datagrams
        same = "yes" if self.equals_simulation else "NO"
        return (
            f"loopback: {self.n_agents} agent processes x {self.steps} attempts over UDP "
            f"127.0.0.1 ({self.pattern['successes']} got through, "
            f"{self.pattern['failures']} jammed); datagrams: {dg['sent']} sent, "
            f"{dg['dropped']} dropped, {dg['delivered']} delivered, {self.payload_bits} "
            f"payload bits each; equals the simulation: {same} (max relative difference "
            f"{self.max_relative_difference:.3g}); {self.wall_time:.2f} s"
        )

    def __repr__(self) -> str:
        return (
            f"LoopbackResult({self.design!r}, N={self.n_agents}, steps={self.steps}, "
            f"successes={self.pattern.get('successes')}, "
            f"equals_simulation={self.equals_simulation}, "
            f"max_rel_diff={self.max_relative_difference:.3g})"
        )


def _check_number(value: Any, name: str, lo: float, hi: float, *, integer: bool) -> Any:
    ok_type = isinstance(value, (int, np.integer)) if integer else isinstance(
        value, (int, float, np.integer, np.floating))
    if isinstance(value, bool) or not ok_type or not (lo <= value <= hi):
        kind = "an integer" if integer else "a number"
        raise SimulationError(f"must be {kind} in {lo:g}..{hi:g}, got {value!r}",
                              field=f"loopback.{name}")
    return int(value) if integer else float(value)


def _dos_table(dos: Any) -> dict | None:
    """``dos`` as a ``[dos]`` table: a mapping, or TOML inline-table text (braces optional),
    e.g. ``model = "bounded", max_consecutive = 4``."""
    if dos is None:
        return None
    if isinstance(dos, Mapping):
        return dict(dos)
    if isinstance(dos, str):
        import tomllib  # the standard library's parser: data only, nothing is evaluated

        text = dos.strip()
        if not (text.startswith("{") and text.endswith("}")):
            text = "{" + text + "}"
        try:
            return dict(tomllib.loads(f"dos = {text}")["dos"])
        except (tomllib.TOMLDecodeError, TypeError, ValueError) as exc:
            raise SpecError(
                f"not a TOML inline table ({exc}); e.g. "
                "'model = \"bounded\", max_consecutive = 4, mode = \"random\", p = 0.5'",
                field="loopback.dos",
            ) from None
    raise SpecError(f"must be a [dos] table or its TOML text, got {type(dos).__name__}",
                    field="loopback.dos")


def _spec_with(toml_text: str, dos: dict | None) -> str | dict:
    """The design's recorded spec, its ``[dos]`` table replaced by ``dos`` if given: what
    ``zihdesign simulate`` would run with that table in the file."""
    if dos is None:
        return toml_text
    import tomllib

    spec = tomllib.loads(toml_text)
    spec["dos"] = dos
    return spec


def _pattern_summary(ok: np.ndarray) -> dict[str, int]:
    """Summary of the flags of attempts 1..steps (a literal loop: runs of failures)."""
    longest = run = 0
    for s in ok:
        run = 0 if s else run + 1
        longest = max(longest, run)
    hits = np.flatnonzero(ok)
    return {
        "successes": int(ok.sum()),
        "failures": int(ok.size - ok.sum()),
        "longest_failure_run": int(longest),
        "first_success": int(hits[0]) + 1 if hits.size else -1,
    }


def _build(folder: Path, cc: str | None) -> None:
    cc = cc or os.environ.get("CC") or "cc"
    if shutil.which(cc) is None or shutil.which("make") is None:
        raise SimulationError(
            f"the agent program is built with a C compiler and make; {cc!r} or make is not "
            "on PATH (install gcc and make, or pass cc=)",
            field="loopback.compiler",
        )
    try:
        proc = subprocess.run(["make", "-s", f"CC={cc}", "zih_agent_udp", "libzih_agent.so"],
                              cwd=folder, capture_output=True, text=True,
                              timeout=BUILD_TIMEOUT)
    except subprocess.TimeoutExpired:
        raise SimulationError(f"make did not finish within {BUILD_TIMEOUT:g} s",
                              field="loopback.build") from None
    if proc.returncode != 0:
        tail = (proc.stderr.strip().splitlines() or ["(no message)"])[-1]
        raise SimulationError(f"make zih_agent_udp failed in {folder}: {tail}",
                              field="loopback.build")


def _same_export(design: Any, folder: Path, tmp: Path, allow_uncertified: bool) -> Any:
    """The export in ``folder``, after checking that its files are this design's."""
    ref = export_design(design, tmp / "export", allow_uncertified=allow_uncertified)
    for name in ref.files:
        mine = folder / name
        try:
            same = mine.read_bytes() == (tmp / "export" / name).read_bytes()
        except OSError:
            same = False
        if not same:
            how = "differs" if mine.exists() else "is missing"
            raise SpecError(f"{folder} is not this design's export ({name} {how}); export "
                            "it again with zihdesign export", field="loopback.agent")
    return ref


def _library_tables(so: Path, x0: np.ndarray) -> tuple[int, list[list[int]]]:
    """The resolution floor every agent uses and the neighbour lists, from the library
    itself: ``zih_resolution_nmax(max_i |zih_h_of_user(x_i(0))|)`` as ``zih_sim`` does."""
    lib = ctypes.CDLL(str(so))
    lib.zih_h_of_user.restype = ctypes.c_double
    lib.zih_h_of_user.argtypes = [ctypes.POINTER(ctypes.c_double)]
    lib.zih_resolution_nmax.restype = ctypes.c_long
    lib.zih_resolution_nmax.argtypes = [ctypes.c_double]
    lib.zih_agent_degree.restype = ctypes.c_int
    lib.zih_agent_degree.argtypes = [ctypes.c_int]
    lib.zih_agent_neighbour.restype = ctypes.c_int
    lib.zih_agent_neighbour.argtypes = [ctypes.c_int, ctypes.c_int]
    scale = 0.0
    for row in x0:
        buf = (ctypes.c_double * row.size)(*[float(v) for v in row])
        scale = max(scale, abs(lib.zih_h_of_user(buf)))
    nmax = int(lib.zih_resolution_nmax(scale))
    nbs = [[lib.zih_agent_neighbour(i, j) for j in range(lib.zih_agent_degree(i))]
           for i in range(x0.shape[0])]
    return nmax, nbs


def _parse_agent(text: str, r: int) -> dict[str, Any]:
    rec: dict[str, Any] = {}
    for line in text.splitlines():
        key, _, rest = line.partition(" ")
        rec[key] = rest
    try:
        state = [float(v) for v in rec["state"].split()]
        if len(state) != r:
            raise ValueError(f"{len(state)} state components")
        return {
            "id": int(rec["agent"]),
            "attempts": int(rec["attempts"]),
            "sent": int(rec["sent"]),
            "received": int(rec["received"]),
            "stale": int(rec["stale"]),
            "successes": int(rec["successes"]),
            "diverged": bool(int(rec["diverged"])),
            "beta": float(rec["beta"]),
            "chi": float(rec["chi"]),
            "final_state": state,
            "decisions": rec["decisions"].strip(),
        }
    except (KeyError, ValueError) as exc:
        raise SimulationError(f"an agent's report is malformed ({exc})",
                              field="loopback.agent") from None


def _last_line(path: Path) -> str:
    try:
        lines = path.read_text(errors="replace").strip().splitlines()
    except OSError:
        return ""
    return lines[-1] if lines else ""


class _Processes:
    """The relay and the agents: started in their own sessions, killed and reaped on exit."""

    def __init__(self) -> None:
        self.procs: list[tuple[str, subprocess.Popen, Path]] = []

    def start(self, name: str, argv: list[str], log: Path, **kw: Any) -> subprocess.Popen:
        with open(log.with_suffix(".out"), "wb") as out, open(log, "wb") as err:
            p = subprocess.Popen(argv, stdout=out, stderr=err, start_new_session=True, **kw)
        self.procs.append((name, p, log))
        return p

    def close(self) -> None:
        for _, p, _ in self.procs:
            if p.poll() is None:
                try:
                    os.killpg(p.pid, signal.SIGKILL)  # its own session: the group is p's
                except (ProcessLookupError, PermissionError):
                    p.kill()
        for _, p, _ in self.procs:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:  # pragma: no cover - SIGKILL cannot be ignored
                pass


def _child_env() -> dict[str, str]:
    """The relay's environment: this very zihdesign first on its path, however the parent
    found it (an installed package, a checkout on PYTHONPATH, a test's sys.path)."""
    env = dict(os.environ)
    root = str(Path(__file__).resolve().parents[2])  # the folder holding zihdesign/
    env["PYTHONPATH"] = os.pathsep.join([root, *filter(None, [env.get("PYTHONPATH")])])
    return env


def _on_sigterm(signum: int, frame: Any) -> None:
    raise SystemExit(128 + signum)


def _run(procs: _Processes, tmp: Path, label: str, exe: Path, n: int, steps: int,
         nmax: int, x0: np.ndarray, nbs: list[list[int]], ok: np.ndarray, datagram_bytes: int,
         attempt_timeout: float, grace: float, total: float) -> tuple[dict, list[str], float]:
    t0 = time.monotonic()
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.bind(("127.0.0.1", 0))  # loopback only; the system picks the port
        port = sock.getsockname()[1]
        cfg = {"n": n, "steps": steps, "neighbours": nbs, "datagram_bytes": datagram_bytes,
               "pattern": "".join("1" if s else "0" for s in ok),
               "attempt_timeout": attempt_timeout, "startup_timeout": STARTUP_TIMEOUT,
               "total_timeout": total}
        relay = procs.start("relay", [sys.executable, "-m", "zihdesign.codegen._relay",
                                      str(sock.fileno()), label], tmp / "relay.err",
                            stdin=subprocess.PIPE, pass_fds=(sock.fileno(),), env=_child_env())
        assert relay.stdin is not None
        try:
            relay.stdin.write(json.dumps(cfg).encode())
            relay.stdin.close()
        except OSError:  # it died before reading its configuration
            relay.wait(timeout=10)
            raise SimulationError(
                f"the relay did not start (exit {relay.returncode}: "
                f"{_last_line(tmp / 'relay.err') or 'no message'})", field="loopback.process",
            ) from None
    finally:
        sock.close()  # the relay holds its copy
    ms = [str(max(1, round(1e3 * attempt_timeout))), str(round(1e3 * grace)),
          str(max(1, round(1e3 * total)))]
    agents = []
    for i in range(n):
        argv = [str(exe), str(i), str(port), str(nmax), str(steps), *ms,
                *[repr(float(v)) for v in x0[i]]]
        agents.append(procs.start(f"agent {i}", argv, tmp / f"agent{i}.err"))
    end = t0 + total + 5.0  # the processes bound themselves by `total`; this is the backstop
    while True:
        for name, p, log in procs.procs:
            rc = p.poll()
            if rc is None or rc == 0:
                continue
            why = (f"killed by {signal.Signals(-rc).name}" if rc < 0
                   else f"exit {rc}: {_last_line(log) or 'no message'}")
            raise SimulationError(f"{name} (pid {p.pid}) stopped: {why}; every process "
                                  "of the run was stopped", field="loopback.process")
        if all(p.poll() == 0 for _, p, _ in procs.procs):
            break
        if time.monotonic() > end:
            raise SimulationError(f"the run did not finish within {total:g} s; every "
                                  "process was stopped", field="loopback.timeout")
        time.sleep(0.01)
    wall = time.monotonic() - t0
    try:
        counts = json.loads((tmp / "relay.out").read_text())
    except (OSError, ValueError) as exc:
        raise SimulationError(f"the relay's report is malformed ({exc})",
                              field="loopback.relay") from None
    outs = [(tmp / f"agent{i}.out").read_text() for i in range(n)]
    return counts, outs, wall


def loopback(
    design: Any,
    out: str | Path,
    *,
    steps: int | None = None,
    dos: Mapping | str | None = None,
    seed: int | None = None,
    attempt_timeout: float = 5.0,
    grace: float = 0.005,
    timeout: float | None = None,
    cc: str | None = None,
    agent: str | Path | None = None,
    allow_uncertified: bool = False,
) -> LoopbackResult:
    """Run the exported agents as separate processes over UDP on 127.0.0.1, through a jammer.

    The design's C library is exported into ``out/agent`` and its agent program
    ``zih_agent_udp`` built there (``make``; a C compiler is needed). One relay process
    and one process per agent (each with its own plant model) are started; the relay
    drops every datagram of the attempts that the DoS pattern jams and forwards the
    others to the sender's neighbours. The pattern and the initial states are those
    :func:`zihdesign.simulate` uses for the same spec, ``dos``, ``seed`` and ``steps``;
    the final states are compared with that simulation. ``out/loopback.json`` is
    written atomically. Every process is killed and reaped on any error, on Ctrl-C and
    on SIGTERM.

    Parameters
    ----------
    design : Design, str or Path
        A linear design, or the path of its design.json.
    out : str or Path
        Output folder (``loopback.json`` and ``agent/``).
    steps : int, optional
        Attempts, ``1..100000`` (default 400).
    dos : mapping or str, optional
        A ``[dos]`` table replacing the spec's (e.g. ``{"model": "bounded", ...}``), or
        its TOML inline-table text (``'model = "bounded", max_consecutive = 4'``).
    seed : int, optional
        Seed of the DoS pattern and the initial states, as ``zihdesign simulate --seed``.
    attempt_timeout : float
        Seconds an agent or the relay waits for the next message before the run stops
        (``0.01..600``).
    grace : float
        Seconds an agent still waits, once the relay has closed an attempt, for a
        neighbour's datagram in flight (``0..1``).
    timeout : float, optional
        Seconds the whole run may take once its processes start (default
        ``60 + steps * (grace + 0.05)``).
    cc : str, optional
        The C compiler (default ``$CC`` or ``cc``).
    agent : str or Path, optional
        Use this folder's export (``zihdesign export`` of the same design, built or
        not: ``make`` brings it up to date) instead of exporting into ``out/agent``. Its
        files must be the ones this design exports, byte for byte.
    allow_uncertified : bool
        Run a design whose certificate does not hold.

    Returns
    -------
    LoopbackResult
        The counts, the final states and ``equals_simulation``.

    Raises
    ------
    SpecError
        The design is not certified (``loopback.status``) or not linear
        (``loopback.plant``).
    SimulationError
        A limit is out of range (``loopback.steps``, ``loopback.agents``, ...) — checked
        before any process starts —, no compiler (``loopback.compiler``), a process
        stopped (``loopback.process``, naming it) or the run overran
        (``loopback.timeout``).
    OutputError
        ``out`` cannot be written.
    """
    steps = DEFAULT_STEPS if steps is None else steps
    steps = _check_number(steps, "steps", 1, LOOPBACK_MAX_STEPS, integer=True)
    attempt_timeout = _check_number(attempt_timeout, "attempt_timeout", 0.01, 600.0,
                                    integer=False)
    grace = _check_number(grace, "grace", 0.0, 1.0, integer=False)
    total = 60.0 + steps * (grace + 0.05) if timeout is None else timeout
    total = _check_number(total, "timeout", 0.1, 86400.0, integer=False)
    dos = _dos_table(dos)
    agent_dir = None if agent is None else Path(agent)
    if agent_dir is not None and not (agent_dir / "export.json").is_file():
        raise SpecError(f"{agent_dir} holds no export.json: give a folder written by "
                        "zihdesign export", field="loopback.agent")
    if not isinstance(design, Design):
        design = Design.from_json(design)
    if not allow_uncertified and (not design.certified or design.trust.forged):
        status = "forged" if design.trust.forged else design.status
        raise SpecError(
            f"the design is {status} ({design.trust.reason or design.certificate.theorem}); "
            "run it anyway with allow_uncertified=True (--allow-uncertified)",
            field="loopback.status",
        )
    problem = _recorded_problem(design)
    if problem.canonical is None:
        raise SpecError(
            "loopback runs linear designs (each agent process carries its plant model); "
            "a strict-feedback agent needs a plant to measure: use Design.export_c and "
            "the README's call sequence",
            field="loopback.plant",
        )
    n = int(problem.graph.n)
    if n > LOOPBACK_MAX_AGENTS:
        raise SimulationError(f"{n} agents; a loopback run starts at most "
                              f"{LOOPBACK_MAX_AGENTS} agent processes", field="loopback.agents")
    out = prepare_out(out)
    with lock(out, command="loopback"):
        with warnings.catch_warnings():
            # "consensus not reached": a short run is the point here, not a finding
            warnings.simplefilter("ignore", ZihWarning)
            try:
                v = simulate(_spec_with(design.spec_toml(), dos), design=design, steps=steps,
                             runs=1, seed=seed, record="final")
            except ZihError as exc:
                if dos is None or not str(exc.field or "").startswith("dos"):
                    raise
                # the table came from the caller: name the option, then the spec's field
                raise SpecError(str(exc), field="loopback.dos") from None
        res = v.result
        success = np.asarray(res.success, dtype=bool)[0]
        ok = success[1 : steps + 1]
        x0 = np.asarray(res.x, dtype=float)[0, 0]
        ref = np.asarray(res.final_state, dtype=float)[0]
        agent = out / "agent" if agent_dir is None else agent_dir
        fresh = agent_dir is None and not agent.exists()
        procs = _Processes()
        previous = None
        if threading.current_thread() is threading.main_thread():
            if signal.getsignal(signal.SIGTERM) in (signal.SIG_DFL, None):
                # the CLI installs its own; a library caller gets the cleanup too
                previous = signal.signal(signal.SIGTERM, _on_sigterm)
        tmp = Path(tempfile.mkdtemp(prefix="zih-loopback-"))
        done = False
        try:
            if agent_dir is None:
                ex = export_design(design, agent, allow_uncertified=allow_uncertified)
            else:
                ex = _same_export(design, agent, tmp, allow_uncertified)
            _build(agent, cc)
            nmax, nbs = _library_tables(agent / "libzih_agent.so", x0)
            counts, outs, wall = _run(procs, tmp, str(out), agent / "zih_agent_udp", n, steps,
                                      nmax, x0, nbs, ok, ex.datagram_bytes, attempt_timeout,
                                      grace, total)
            procs.close()
            result = _result(out, design, ex, steps, v.dos, ok, nbs, counts, outs, ref, wall,
                             {"attempt_timeout": attempt_timeout, "grace": grace,
                              "total_timeout": total}, agent)
            write_atomic(out / LOOPBACK_JSON, json.dumps(result.to_dict(), indent=2) + "\n")
            done = True
        finally:
            procs.close()  # kill and reap whatever still runs, on any exit from the block
            shutil.rmtree(tmp, ignore_errors=True)
            if not done and fresh:  # a failed run leaves no half-made folder behind
                shutil.rmtree(agent, ignore_errors=True)
            if previous is not None:
                signal.signal(signal.SIGTERM, previous)
    return result


def _result(out: Path, design: Any, ex: Any, steps: int, dos: dict, ok: np.ndarray,
            nbs: list[list[int]], counts: dict, outs: list[str], ref: np.ndarray,
            wall: float, limits: dict, agent: Path) -> LoopbackResult:
    n, r = ref.shape
    flags = "".join("1" if s else "0" for s in ok)
    agents = []
    for i, text in enumerate(outs):
        a = _parse_agent(text, r)
        a["degree"] = len(nbs[i])
        a["decisions_equal_pattern"] = a.pop("decisions") == flags
        agents.append(a)
    states = np.array([a["final_state"] for a in agents])
    wins = int(ok.sum())
    links = sum(len(nb) for nb in nbs)
    expected = {"expected_sent": n * steps, "expected_dropped": n * (steps - wins),
                "expected_delivered": links * wins}
    consistent = (counts.get("received") == expected["expected_sent"]
                  and counts.get("dropped") == expected["expected_dropped"]
                  and counts.get("delivered") == expected["expected_delivered"]
                  and all(a["sent"] == steps and a["received"] == wins * a["degree"]
                          for a in agents))
    scale = float(np.max(np.abs(ref))) if ref.size else 0.0
    diff = float(np.max(np.abs(states - ref))) if ref.size else 0.0
    rel = diff / scale if scale > 0 else diff
    if not np.all(np.isfinite(states)):
        rel = float("inf")
    equal = (bool(rel <= EQUALS_RTOL) and consistent
             and all(a["decisions_equal_pattern"] for a in agents))
    return LoopbackResult(
        directory=str(out),
        design=design.name or "unnamed",
        n_agents=n,
        order=r,
        steps=steps,
        payload_bits=int(ex.bits),
        datagram_bytes=int(ex.datagram_bytes),
        dos=to_jsonable(dict(dos)),
        pattern=_pattern_summary(ok),
        datagrams={"sent": int(counts.get("received", -1)),
                   "dropped": int(counts.get("dropped", -1)),
                   "delivered": int(counts.get("delivered", -1)),
                   "stale": int(counts.get("stale", -1)),
                   "stray": int(counts.get("stray", -1)),
                   **expected, "consistent": bool(consistent)},
        agents=tuple(agents),
        final_states=tuple(tuple(float(v) for v in row) for row in states),
        simulated_states=tuple(tuple(float(v) for v in row) for row in ref),
        max_relative_difference=rel,
        equals_simulation=equal,
        wall_time=wall,
        limits=limits,
        agent_directory=str(agent),
    )
