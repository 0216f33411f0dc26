#!/usr/bin/env python3
"""Writes a candump log for benchmarking `cangate decode` against `cantools decode`.

    python3 benches/gen_log.py 200000 > /tmp/bench.log

Frames follow tests/fixtures/dbc/bench.dbc: 70 % Bench8 (8 signals), 10 % each of Small,
Ext and Muxed, plus 1 % unknown IDs. Payloads are random (seeded: the same N gives the same log).
"""

import random
import sys

FRAMES = [
    (0.70, "100", 8),
    (0.10, "101", 4),
    (0.10, "18FECA15", 8),
    (0.09, "102", 8),
    (0.01, "7FF", 8),
]


def main():
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 200000
    rng = random.Random(42)
    weights = [f[0] for f in FRAMES]
    out = sys.stdout
    t_us = 1_700_000_000_000_000
    for _ in range(n):
        _, ident, length = rng.choices(FRAMES, weights)[0]
        data = "".join(f"{rng.getrandbits(8):02X}" for _ in range(length))
        out.write(f"({t_us // 1_000_000}.{t_us % 1_000_000:06d}) can0 {ident}#{data}\n")
        t_us += rng.randint(50, 150)


if __name__ == "__main__":
    main()
