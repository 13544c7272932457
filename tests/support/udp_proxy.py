"""A lossy, slow UDP link as a userspace proxy (this machine has no ``tc netem``).

    python tests/support/udp_proxy.py --listen 127.0.0.1:14541 --to 127.0.0.1:14641 --delay-ms 50 --loss 0.2

Datagrams arriving on ``--listen`` (from the autopilot, or a QUIC client) go to ``--to`` (the
bridge, or the QUIC listener) from a socket of the proxy's own, one per sender (as a NAT would:
two QUIC connections to one port stay apart); what comes back on that socket goes to its sender.
Each direction delays every datagram by ``--delay-ms`` (order kept) and drops each one with
probability ``--loss``, independently. Counts are printed as JSON on SIGTERM.
"""

from __future__ import annotations

import argparse
import heapq
import json
import random
import selectors
import signal
import socket
import sys
import time


def _addr(text: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    return host, int(port)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--listen", type=_addr, required=True, help="HOST:PORT the autopilot sends to")
    p.add_argument("--to", type=_addr, required=True, help="HOST:PORT of the bridge")
    p.add_argument("--delay-ms", type=float, default=0.0, help="one-way delay, each direction, ms")
    p.add_argument("--loss", type=float, default=0.0, help="drop probability, each direction (0..1)")
    p.add_argument("--seed", type=int, default=1)
    args = p.parse_args(argv)
    rng = random.Random(args.seed)
    outer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    outer.bind(args.listen)
    sel = selectors.DefaultSelector()
    sel.register(outer, selectors.EVENT_READ, None)
    inner: dict[tuple[str, int], socket.socket] = {}  # sender -> the proxy's socket toward --to for it
    delay = args.delay_ms / 1000.0
    queue: list[tuple[float, int, socket.socket, bytes, tuple[str, int]]] = []
    counts = {"up_in": 0, "up_dropped": 0, "down_in": 0, "down_dropped": 0, "up_bytes": 0, "down_bytes": 0,
              "senders": 0}
    n = 0
    running = [True]
    signal.signal(signal.SIGTERM, lambda *_: running.__setitem__(0, False))
    signal.signal(signal.SIGINT, lambda *_: running.__setitem__(0, False))
    print(f"proxy {args.listen} <-> {args.to} delay {args.delay_ms:g} ms loss {args.loss:g}", flush=True)
    while running[0]:
        now = time.monotonic()
        while queue and queue[0][0] <= now:
            _, _, sock, data, to = heapq.heappop(queue)
            try:
                sock.sendto(data, to)
            except OSError:
                pass
        timeout = max(0.0, queue[0][0] - now) if queue else 0.2
        for key, _ in sel.select(min(timeout, 0.2)):
            sock = key.fileobj
            try:
                data, src = sock.recvfrom(65535)
            except OSError:
                continue
            sender = key.data  # None: a datagram from a sender on --listen; else whom it answers
            if sender is None:
                direction = "up"
                if src not in inner:
                    inner[src] = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                    inner[src].bind((args.to[0], 0))
                    sel.register(inner[src], selectors.EVENT_READ, src)
                    counts["senders"] += 1
                dest, out = args.to, inner[src]
            else:
                direction = "down"
                dest, out = sender, outer
            counts[f"{direction}_in"] += 1
            counts[f"{direction}_bytes"] += len(data)
            if rng.random() < args.loss:
                counts[f"{direction}_dropped"] += 1
                continue
            n += 1
            heapq.heappush(queue, (time.monotonic() + delay, n, out, data, dest))
    print(json.dumps(counts), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
