"""``zihdesign loopback`` (issue 13, items 3-4): the exported agents as separate processes
over UDP on 127.0.0.1 through a jammer.

The 5-agent AUV design runs a few hundred attempts under the spec's sustained DoS and
under a bounded model; the final states are compared with the engine run independently
here on the pattern ``zihdesign simulate`` draws, and the datagram counts with the counts
computed from that pattern and the spec's edge list. An agent killed with SIGKILL stops
the run with a typed error (exit 2 and one line from the CLI); SIGTERM and SIGINT of the
command stop it too; in every case no process of the run and none of its sockets is
left. Bad inputs are refused in one line before any process starts.
"""

from __future__ import annotations

import ctypes
import json
import os
import shutil
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
import warnings
from pathlib import Path

import numpy as np
import psutil  # a test dependency (pyproject [test]; distributed needs it too)
import pytest
from _cli import EXAMPLES, ROOT, env, run_inprocess
from ring_data import fourth_order_ring

import zihdesign as z
from zihdesign._core.warnings import ZihWarning
from zihdesign.dos import BoundedLosses
from zihdesign.errors import SimulationError, SpecError
from zihdesign.sim import simulate_zih_linear

STEPS = 300
#: The spec's edges (1-based), read here from the file rather than from the library.
AUV_EDGES = [[1, 2], [1, 3], [1, 4], [1, 5]]
BOUNDED = {"model": "bounded", "max_consecutive": 4, "mode": "random", "p": 0.5}


@pytest.fixture(scope="module")
def auv_json(tmp_path_factory):
    if shutil.which("cc") is None or shutil.which("make") is None:
        pytest.skip("no C compiler or make: .ci/run installs gcc and make")
    folder = tmp_path_factory.mktemp("auv")
    d = z.design(EXAMPLES / "auv_k1.toml")
    assert d.certified
    d.to_json(folder / "design.json")
    return folder / "design.json"


def _ours(marker: str) -> list:
    """Live processes whose command line mentions ``marker`` (this test's folder)."""
    found = []
    for p in psutil.process_iter(["cmdline", "status"]):
        try:
            if p.info["status"] == psutil.STATUS_ZOMBIE:
                continue
            if any(marker in part for part in (p.info["cmdline"] or [])):
                found.append(p)
        except (psutil.NoSuchProcess, psutil.AccessDenied):
            pass
    return found


def _agents(out: Path, n: int = 5, within: float = 60.0) -> list:
    """Wait until the n agent processes of the run into ``out`` are up."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < within:
        procs = [p for p in _ours(str(out / "agent" / "zih_agent_udp"))]
        if len(procs) == n:
            return procs
        time.sleep(0.05)
    raise AssertionError(f"the agents of {out} did not start within {within} s")


def _relay(out: Path) -> list:
    """The relay process of the run into ``out`` (its command line names the folder)."""
    return [p for p in _ours(str(out)) if "zihdesign.codegen._relay" in p.cmdline()]


def _udp_ports(procs) -> set[int]:
    ports = set()
    for p in procs:
        try:
            for c in p.net_connections(kind="udp"):
                assert c.laddr.ip == "127.0.0.1"  # loopback only
                ports.add(c.laddr.port)
        except psutil.NoSuchProcess:
            pass
    return ports


def _assert_clean(out: Path, ports: set[int]) -> None:
    """No process of the run is alive and none of its UDP ports is still bound."""
    t0 = time.monotonic()
    while _ours(str(out)) and time.monotonic() - t0 < 10:
        time.sleep(0.05)
    assert _ours(str(out)) == []
    bound = {c.laddr.port for c in psutil.net_connections(kind="udp")
             if c.laddr and c.laddr.ip == "127.0.0.1"}
    assert not (ports & bound), f"UDP ports still bound: {sorted(ports & bound)}"


def _expected_counts(ok: np.ndarray, edges: list[list[int]], n: int) -> dict[str, int]:
    """Datagrams by a literal loop over attempts and directed links: each agent sends one
    per attempt to the relay; a jammed attempt loses all of them; an attempt that gets
    through delivers one per directed link."""
    deg = [0] * n
    for a, b in edges:
        deg[a - 1] += 1
        deg[b - 1] += 1
    sent = dropped = delivered = 0
    for s in ok:
        for i in range(n):
            sent += 1
            if s:
                delivered += deg[i]
            else:
                dropped += 1
    return {"sent": sent, "dropped": dropped, "delivered": delivered, "deg": deg}


@pytest.mark.parametrize("dos", ["sustained", "bounded"])
def test_agents_over_udp_equal_the_simulation(auv_json, tmp_path, dos):
    table = None if dos == "sustained" else BOUNDED
    res = z.loopback(auv_json, tmp_path / "lb", steps=STEPS, dos=table)

    # the pattern and initial states zihdesign simulate uses, from its public call
    spec = (EXAMPLES / "auv_k1.toml").read_text()
    if table is not None:
        # --dos replaces the whole [dos] table, its seed too
        spec = spec.replace('model = "sustained"\nattack = [0, 95]\nfree = [0, 5]\nseed = 1',
                            'model = "bounded"\nmax_consecutive = 4\nmode = "random"\np = 0.5')
    d = z.Design.from_json(auv_json)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ZihWarning)  # a short run: consensus not reached
        v = z.simulate(spec, design=d, steps=STEPS, runs=1, record="final")
    success = np.asarray(v.result.success, dtype=bool)[0]
    ok = success[1:]
    assert 0 < ok.sum() < STEPS  # both kinds of attempts happen
    assert res.pattern["successes"] == int(ok.sum())

    # the engine, run here on that pattern from the spec's initial states
    x0 = np.array([[57.55, 181.56, 113.06], [96.21, 32.08, 180.69], [26.76, 75.41, 197.66],
                   [71.21, 118.11, 79.59], [108.91, 50.44, 19.41]])
    p, pr = d.parameters, d.problem if d.problem is not None else z.build_problem(spec)
    eng = simulate_zih_linear(pr.canonical, p.k, pr.graph.laplacian, x0_user=x0, T=p.T,
                              c=p.c, gamma1=p.gamma1, one_minus_gamma1=p.one_minus_gamma1,
                              beta0=p.beta0, K=p.K, success=success, record="summary")
    ref = np.asarray(eng.final_state)[0]
    got = np.array(res.final_states)
    assert np.max(np.abs(got - ref)) <= 1e-9 * np.max(np.abs(ref))
    # the agents moved: the consensus input was applied (not x0 carried along)
    assert np.max(np.abs(got - x0)) > 1.0
    assert res.equals_simulation and res.max_relative_difference <= 1e-9

    exp = _expected_counts(ok, AUV_EDGES, 5)
    dg = res.datagrams
    assert (dg["sent"], dg["dropped"], dg["delivered"]) == (
        exp["sent"], exp["dropped"], exp["delivered"])
    assert dg["stale"] == 0 and dg["consistent"]
    for a in res.agents:
        assert a["sent"] == STEPS and a["attempts"] == STEPS
        assert a["received"] == exp["deg"][a["id"]] * int(ok.sum())
        assert a["successes"] == int(ok.sum()) and a["decisions_equal_pattern"]
    assert (res.payload_bits, res.datagram_bytes) == (2, 7)

    # loopback.json: written, and a JSON round trip of the result
    doc = json.loads((tmp_path / "lb" / "loopback.json").read_text())
    assert doc["equals_simulation"] is True
    assert z.LoopbackResult.from_dict(doc) == res
    assert z.LoopbackResult.from_json(tmp_path / "lb" / "loopback.json") == res
    assert "equals_simulation=True" in repr(res)
    _assert_clean(tmp_path / "lb", set())


def test_killed_agent_stops_the_run_with_a_typed_error(auv_json, tmp_path):
    out = tmp_path / "lb"
    caught: list[BaseException] = []

    def run():
        try:
            z.loopback(auv_json, out, steps=50_000, attempt_timeout=2.0)
        except BaseException as exc:  # handed to the test thread
            caught.append(exc)

    th = threading.Thread(target=run)
    th.start()
    try:
        agents = _agents(out)
        relay = _relay(out)
        ports = _udp_ports(agents + relay)
        assert len(ports) == 6  # 5 agents and the relay
        victim = next(p for p in agents if p.cmdline()[1] == "2")
        time.sleep(0.3)  # mid-run
        victim.send_signal(signal.SIGKILL)
        th.join(timeout=30)
        assert not th.is_alive(), "the run did not stop after an agent was killed"
    finally:
        for p in _ours(str(out)):  # never leave a process behind, even on failure
            p.kill()
        th.join(timeout=30)
    assert len(caught) == 1 and isinstance(caught[0], SimulationError), caught
    msg = str(caught[0])
    assert "agent 2" in msg and "SIGKILL" in msg
    _assert_clean(out, ports)
    assert not (out / "loopback.json").exists()


def _start_cli(out: Path, design: Path, steps: int = 50_000) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "zihdesign", "loopback", str(design), "-o", str(out),
         "--steps", str(steps), "--attempt-timeout", "2"],
        cwd=ROOT, env=env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        start_new_session=True)


def test_cli_killed_agent_is_one_line_and_exit_2(auv_json, tmp_path):
    out = tmp_path / "lb"
    proc = _start_cli(out, auv_json)
    try:
        agents = _agents(out)
        ports = _udp_ports(agents + _relay(out))
        next(p for p in agents if p.cmdline()[1] == "3").send_signal(signal.SIGKILL)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        for p in _ours(str(out)):
            p.kill()
    assert proc.returncode == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "agent 3" in lines[0], err
    _assert_clean(out, ports)


@pytest.mark.parametrize(("sig", "code"), [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_cli_signal_stops_every_process(auv_json, tmp_path, sig, code):
    out = tmp_path / "lb"
    proc = _start_cli(out, auv_json)
    try:
        agents = _agents(out)
        ports = _udp_ports(agents + _relay(out))
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        for p in _ours(str(out)):
            p.kill()
    assert proc.returncode == code, err
    _assert_clean(out, ports)
    assert not out.exists()  # a stopped run leaves nothing: the folder was made by it


def test_done_when_export_make_loopback_with_the_built_agent(auv_json, tmp_path, capfd):
    """The issue's command chain, the loopback running the library the user built."""
    agent, out = tmp_path / "agent", tmp_path / "lb"
    assert run_inprocess(["export", auv_json, "-o", agent], capfd).code == 0
    subprocess.run(["make", "-s", "-C", str(agent)], check=True, capture_output=True,
                   timeout=300)
    assert (agent / "zih_agent_udp").is_file()
    res = run_inprocess(["loopback", auv_json, "-o", out, "--steps", "400", "--agent", agent],
                        capfd)
    assert res.code == 0, res.stderr
    assert "equals the simulation: yes" in res.stdout
    doc = json.loads((out / "loopback.json").read_text())
    assert doc["equals_simulation"] is True and doc["steps"] == 400
    assert doc["agent_directory"] == str(agent) and not (out / "agent").exists()
    # a library that is not this design's export is refused before anything starts
    with open(agent / "zih_agent.c", "a") as f:
        f.write("/* edited */\n")
    res = run_inprocess(["loopback", auv_json, "-o", tmp_path / "lb2", "--agent", agent],
                        capfd)
    assert res.code == 2 and "--agent" in res.stderr and "zih_agent.c differs" in res.stderr
    assert not (tmp_path / "lb2").exists()


def _uncertified(tmp_path: Path) -> Path:
    text = (EXAMPLES / "auv_k1.toml").read_text().replace(
        "k = [-0.25, 0.0]", "k = [-0.25, 0.0]\nc = 0.5\ngamma1 = 0.5\nbeta0 = 100.0")
    d = z.check(text)
    assert not d.certified
    d.to_json(tmp_path / "uncertified.json")
    return tmp_path / "uncertified.json"


def test_bad_inputs_are_one_line_and_exit_2(auv_json, tmp_path, capfd):
    out = tmp_path / "lb"
    cases = [
        ([tmp_path / "missing.json"], "missing.json"),
        ([_uncertified(tmp_path)], "--allow-uncertified"),
        ([auv_json, "--steps", "0"], "--steps"),
        ([auv_json, "--steps", "100001"], "--steps"),
        ([auv_json, "--attempt-timeout", "0"], "--attempt-timeout"),
        ([auv_json, "--dos", "model = "], "--dos"),
        ([auv_json, "--dos", 'model = "bogus"'], "bogus"),
    ]
    for args, named in cases:
        res = run_inprocess(["loopback", *args, "-o", out], capfd)
        lines = res.stderr.strip().splitlines()
        assert res.code == 2, (args, res.stderr)
        assert len(lines) == 1 and lines[0].startswith("error: ") and named in lines[0], args
        assert not out.exists()  # refused before anything was made or started


def test_uncertified_and_strict_feedback_designs_are_refused(tmp_path):
    text = (EXAMPLES / "auv_k1.toml").read_text().replace(
        "k = [-0.25, 0.0]", "k = [-0.25, 0.0]\nc = 0.5\ngamma1 = 0.5\nbeta0 = 100.0")
    d = z.check(text)
    assert not d.certified
    with pytest.raises(SpecError, match=r"loopback\.status"):
        z.loopback(d, tmp_path / "a", steps=10)
    pytest.importorskip("casadi")
    nl = (EXAMPLES / "design_va_nonlinear_k1.toml").read_text().replace(
        "l = [4.0, 6.0, 4.0, 1.0]", "l = [4.0, 6.0, 4.0, 1.0]\neps = 0.0001")
    with pytest.raises(SpecError, match=r"loopback\.plant"):
        z.loopback(z.design(nl), tmp_path / "b", steps=10)
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


def test_twelve_agent_ring_in_non_canonical_coordinates(tmp_path):
    """A 4th-order plant given in coordinates x = T x_c (P != I) on a 12-agent ring, made
    through the native-input API: the agents' user-coordinate states agree with the
    engine to 1e-9 (the coordinate change is summed in index order, numpy's product is
    not: last bits may differ, symbols may not)."""
    if shutil.which("cc") is None or shutil.which("make") is None:
        pytest.skip("no C compiler or make: .ci/run installs gcc and make")
    pytest.importorskip("control")
    pytest.importorskip("networkx")
    d, x0 = fourth_order_ring()
    assert d.certified and not d.problem.canonical.is_identity
    res = z.loopback(d, tmp_path / "lb", steps=STEPS, dos=BOUNDED, seed=5)

    success = BoundedLosses(max_consecutive=4, mode="random", p=0.5).sample_batch(
        1, STEPS + 1, T=1.0, rng=np.random.default_rng([5, 0]))[0]
    assert res.pattern["successes"] == int(np.count_nonzero(success[1:]))
    p, pr = d.parameters, d.problem
    eng = simulate_zih_linear(pr.canonical, p.k, pr.graph.laplacian, x0_user=x0, T=p.T,
                              c=p.c, gamma1=p.gamma1, one_minus_gamma1=p.one_minus_gamma1,
                              beta0=p.beta0, K=p.K, success=success, record="summary")
    ref = np.asarray(eng.final_state)[0]
    got = np.array(res.final_states)
    assert np.max(np.abs(got - ref)) <= 1e-9 * np.max(np.abs(ref))
    assert res.equals_simulation
    ring = [[i + 1, (i + 1) % 12 + 1] for i in range(12)]
    exp = _expected_counts(success[1:], ring, 12)
    assert (res.datagrams["sent"], res.datagrams["dropped"], res.datagrams["delivered"]) == (
        exp["sent"], exp["dropped"], exp["delivered"])
    assert res.payload_bits == 3


def test_agent_cap_is_checked_before_anything_starts(auv_json, tmp_path, monkeypatch):
    from zihdesign.workflow import _loopback

    monkeypatch.setattr(_loopback, "LOOPBACK_MAX_AGENTS", 4)
    with pytest.raises(SimulationError, match=r"loopback\.agents: 5 agents"):
        z.loopback(auv_json, tmp_path / "lb", steps=10)
    assert not (tmp_path / "lb").exists()


def test_agent_program_decides_only_from_what_it_received(auv_json, tmp_path):
    """zih_agent_udp against a scripted relay: attempt 1 brings every neighbour's symbol
    (got through), attempt 2 three of four plus a stale copy of attempt 1 (held),
    attempt 3 nothing (held). Its symbols and final state are those of the library
    driven directly through ctypes with the same inputs."""
    agent = tmp_path / "agent"
    z.Design.from_json(auv_json).export_c(agent)
    subprocess.run(["make", "-s", "-C", str(agent)], check=True, capture_output=True,
                   timeout=300)
    x0 = [57.55, 181.56, 113.06]  # agent 0, the star's centre: neighbours 1..4
    nmax = 4000

    def ctrl(kind: bytes, k: int) -> bytes:
        return b"ZIHL" + kind + b"\0\0\0" + struct.pack(">II", k, 0)

    def datagram(k: int, sender: int, q: int) -> bytes:  # K = 1: 2 bits, one byte
        return struct.pack(">IH", k, sender) + bytes([q & 0b11])

    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(10)
    proc = subprocess.Popen(
        [str(agent / "zih_agent_udp"), "0", str(sock.getsockname()[1]), str(nmax), "3",
         "5000", "5", "20000", *map(repr, x0)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    sent = {1: [1, -1, 0, 1], 2: [1, 1, -1]}
    symbols = []
    try:
        hello, addr = sock.recvfrom(64)
        assert hello[:5] == b"ZIHLH"
        for k in (1, 2, 3):
            sock.sendto(ctrl(b"T", k), addr)
            data, _ = sock.recvfrom(64)
            assert len(data) == 7 and struct.unpack(">IH", data[:6]) == (k, 0)
            symbols.append({0: 0, 1: 1, 3: -1}[data[6]])
            for j, q in enumerate(sent.get(k, []), start=1):
                sock.sendto(datagram(k, j, q), addr)
            if k == 2:
                sock.sendto(datagram(1, 4, 1), addr)  # attempt 1's, late: never used
        sock.sendto(ctrl(b"E", 3), addr)
        out, err = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        sock.close()
    assert proc.returncode == 0, err
    rep = dict(line.split(" ", 1) for line in out.strip().splitlines())
    assert rep["decisions"] == "100"
    assert (rep["received"], rep["stale"], rep["successes"]) == ("7", "1", "1")

    lib = ctypes.CDLL(str(agent / "libzih_agent.so"))
    lib.zih_agent_size.restype = ctypes.c_size_t
    lib.zih_agent_symbol.restype = ctypes.c_long
    a = ctypes.create_string_buffer(lib.zih_agent_size())
    dbl3 = ctypes.c_double * 3
    assert lib.zih_agent_init(a, 0, dbl3(*x0), ctypes.c_long(nmax)) == 0
    want = []
    for k, success in ((1, 1), (2, 0)):
        want.append(lib.zih_agent_symbol(a))
        syms = (ctypes.c_long * 4)(*(sent[1] if k == 1 else [0, 0, 0, 0]))
        lib.zih_agent_attempt(a, success, syms)
    want.append(lib.zih_agent_symbol(a))
    state = dbl3()
    lib.zih_agent_state(a, state)
    assert symbols == want
    assert [float(v) for v in rep["state"].split()] == list(state)


def test_sanitized_agents_run_clean(auv_json, tmp_path, capfd):
    """The agent programs built with AddressSanitizer and UBSan (aborting on the first
    report) run a bounded-DoS loopback to the simulation's states: an out-of-bounds
    access or undefined behaviour in zih_agent_udp.c would stop the run."""
    agent = tmp_path / "agent"
    z.Design.from_json(auv_json).export_c(agent)
    # the shared library stays unsanitized: it is loaded into this Python process
    subprocess.run(["make", "-s", "-C", str(agent), "libzih_agent.so"], check=True,
                   capture_output=True, timeout=300)
    subprocess.run(["make", "-s", "-C", str(agent), "zih_agent_udp",
                    "CFLAGS=-O1 -g -fsanitize=address,undefined -fno-sanitize-recover=all"],
                   check=True, capture_output=True, timeout=300)
    assert b"__asan_init" in (agent / "zih_agent_udp").read_bytes()  # it is the sanitized build
    res = z.loopback(auv_json, tmp_path / "lb", steps=STEPS, dos=BOUNDED, agent=agent)
    assert res.equals_simulation and res.agent_directory == str(agent)


def test_total_deadline_stops_the_run(auv_json, tmp_path):
    """5,000 jammed-heavy attempts need ~25 s; a 1.5 s total bound stops every process
    (each bounds itself by it) and the call raises a typed error."""
    out = tmp_path / "lb"
    t0 = time.monotonic()
    with pytest.raises(SimulationError, match=r"deadline|within 1\.5 s"):
        z.loopback(auv_json, out, steps=5000, timeout=1.5)
    assert time.monotonic() - t0 < 60
    _assert_clean(out, set())
    assert not (out / "loopback.json").exists() and not (out / "agent").exists()
