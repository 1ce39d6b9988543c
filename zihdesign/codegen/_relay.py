"""The jammer/relay process of ``zihdesign loopback`` (docs/deploy.md, "Loopback").

Run as ``python -m zihdesign.codegen._relay FD [LABEL]`` with its configuration as one JSON
object on standard input; ``FD`` is a UDP socket bound to 127.0.0.1 that the parent
created (so the parent knows the port before any agent starts); ``LABEL`` (the run's
output folder) only names the process in ``ps``. The relay waits for the
hello of every agent, then drives the attempts in lock-step: it opens attempt k with a
tick to every agent, collects the N datagrams of attempt k (one per agent, the wire
format of docs/wire-format.md), drops them all when the DoS pattern jams attempt k and
otherwise forwards each to its sender's neighbours, then opens attempt k+1. After the
last attempt it sends the end message and prints its counters as one JSON line.

Stops by itself: exit 3 and one line on standard error (and the abort message to every
agent) when an agent is silent for ``attempt_timeout`` seconds, a hello is missing after
``startup_timeout``, or ``total_timeout`` passes. It never decodes a symbol: it reads only
the header (attempt number and sender id).
"""

from __future__ import annotations

import json
import socket
import struct
import sys
import time
from typing import Any

from zihdesign.codegen._c_udp import CTRL_BYTES, CTRL_MAGIC

__all__ = ["control_message", "main", "relay"]


def control_message(kind: bytes, k: int = 0, ident: int = 0) -> bytes:
    """A 16-byte control message: ``ZIHL``, the type letter, 3 zero bytes, k, id."""
    return CTRL_MAGIC + kind + b"\0\0\0" + struct.pack(">II", k, ident)


class RelayError(Exception):
    """A run that cannot go on (an agent silent, a deadline passed)."""


def _recv(sock: socket.socket, until: float, what: str) -> tuple[bytes, Any]:
    left = until - time.monotonic()
    if left <= 0:
        raise RelayError(what)
    sock.settimeout(left)
    try:
        return sock.recvfrom(64)
    except TimeoutError:
        raise RelayError(what) from None


def relay(sock: socket.socket, cfg: dict[str, Any]) -> dict[str, Any]:
    """Run the attempts of ``cfg`` on ``sock``; the counters, or :class:`RelayError`."""
    n = int(cfg["n"])
    steps = int(cfg["steps"])
    neighbours = [[int(j) for j in nb] for nb in cfg["neighbours"]]
    pattern = str(cfg["pattern"])  # attempts 1..steps, "1" = gets through
    size = int(cfg["datagram_bytes"])
    attempt_timeout = float(cfg["attempt_timeout"])
    t0 = time.monotonic()
    end = t0 + float(cfg["total_timeout"])
    addr: list[Any] = [None] * n
    ids: dict[Any, int] = {}
    counts = {"received": 0, "dropped": 0, "delivered": 0, "stale": 0, "stray": 0}

    def abort() -> None:
        for a in addr:
            if a is not None:
                sock.sendto(control_message(b"A"), a)

    try:
        until = min(end, t0 + float(cfg["startup_timeout"]))
        while len(ids) < n:
            missing = [i for i in range(n) if addr[i] is None]
            data, a = _recv(sock, until, f"no hello from agent(s) {missing} within "
                                         f"{cfg['startup_timeout']} s of the start")
            if (len(data) == CTRL_BYTES and data[:4] == CTRL_MAGIC and data[4:5] == b"H"
                    and a not in ids):
                i = struct.unpack(">I", data[12:16])[0]
                if i < n and addr[i] is None:
                    addr[i] = a
                    ids[a] = i
                    continue
            counts["stray"] += 1
        for k in range(1, steps + 1):
            for a in addr:
                sock.sendto(control_message(b"T", k), a)
            got: list[bytes | None] = [None] * n
            have = 0
            until = min(end, time.monotonic() + attempt_timeout)
            while have < n:
                missing = [i for i in range(n) if got[i] is None]
                data, a = _recv(sock, until, f"agent(s) {missing} sent no symbol for attempt "
                                             f"{k} within {attempt_timeout:g} s")
                i = ids.get(a)
                if i is None or len(data) != size:
                    counts["stray"] += 1
                    continue
                at, sender = struct.unpack(">IH", data[:6])
                if sender != i or at != k or got[i] is not None:
                    counts["stale"] += 1
                    continue
                got[i] = data
                have += 1
                counts["received"] += 1
            if pattern[k - 1] == "1":
                for i in range(n):
                    for j in neighbours[i]:
                        sock.sendto(got[i], addr[j])  # type: ignore[arg-type]
                        counts["delivered"] += 1
            else:  # the jammer: every datagram of a failed attempt is lost
                counts["dropped"] += n
        for a in addr:
            sock.sendto(control_message(b"E", steps), a)
    except RelayError:
        abort()
        raise
    counts["attempts"] = steps
    counts["wall_time"] = time.monotonic() - t0
    return counts


def main(argv: list[str]) -> int:
    """Entry point: ``argv = [FD, LABEL]``, the configuration on standard input."""
    try:
        fd = int(argv[0])
        cfg = json.loads(sys.stdin.read())
    except (IndexError, ValueError) as exc:
        print(f"zih relay: bad invocation ({exc})", file=sys.stderr)
        return 2
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, fileno=fd)
    try:
        counts = relay(sock, cfg)
    except RelayError as exc:
        print(f"zih relay: {exc}", file=sys.stderr)
        return 3
    finally:
        sock.close()
    print(json.dumps(counts), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
