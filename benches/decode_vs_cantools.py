#!/usr/bin/env python3
"""`cangate decode --json` against `cantools decode`, whole processes, side by side.

    cargo build --release
    python3 -m pip install cantools                  # once; this script installs nothing
    python3 benches/decode_vs_cantools.py [--frames 300000] [--rounds 5] \\
        [--cangate target/release/cangate]

It writes a log of FRAMES lines with benches/gen_log.py (over tests/fixtures/dbc/bench.dbc,
the DBC of `cargo bench --bench codec`) into a temporary directory, then checks that both
tools decode it alike: `cangate decode --choices` (plain text) must equal
`cantools decode --single-line` line for line (as tests/it/decode_cli.rs checks on 400
lines), and every line of `cangate decode --json` must be one JSON object whose values are
those of the text line. Then it runs, ROUNDS times in turn, `cangate decode --json`,
`cangate decode` (text) and `cantools decode --single-line` on the log with stdout to
/dev/null, and prints the median wall-clock time and the median CPU time (user + system) of
each, with the ratios of cantools' wall-clock and CPU times to cangate's. Exit 1 when the
outputs disagree.

cangate decodes a log of more than 32 KiB on two threads (`src/app/decode.rs`), so its
wall-clock time is what a user waits for on a machine with two free cores, and its CPU time
(the sum over both threads) is what that costs; cantools runs on one. On a shared machine,
wall-clock time also counts the time a process waits for a core.
"""

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
DBC = os.path.join(ROOT, "tests", "fixtures", "dbc", "bench.dbc")


def timed(cmd, stdin_path=None):
    """(wall s, cpu s) of one run of `cmd`, stdout to /dev/null."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    with open(os.devnull, "wb") as null:
        stdin = open(stdin_path, "rb") if stdin_path else subprocess.DEVNULL
        try:
            subprocess.run(cmd, stdin=stdin, stdout=null, check=True)
        finally:
            if stdin_path:
                stdin.close()
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu


def parse_text_values(line):
    """{signal: text of its value} of a `Message(A: 1 V, B: x)` line (None when no signals)."""
    _, _, rest = line.partition(" :: ")
    if "(" not in rest or not rest.endswith(")"):
        return None
    body = rest[rest.index("(") + 1 : -1]
    out = {}
    for item in body.split(", ") if body else []:
        name, _, value = item.partition(": ")
        out[name] = value
    return out


def json_agrees(obj, text_values, dbc):
    """Whether the JSON line's signals hold the values of the text line (units dropped)."""
    if text_values is None or obj["name"] is None:
        return obj["signals"] == {}
    if set(obj["signals"]) != set(text_values):
        return False
    msg = dbc.get_message_by_name(obj["name"])
    for name, v in obj["signals"].items():
        text = text_values[name]
        unit = msg.get_signal_by_name(name).unit
        if unit and text.endswith(" " + unit):
            text = text[: -len(unit) - 1]
        if isinstance(v, int):
            if str(v) != text and not text.isidentifier():  # a choice name in the text
                return False
        elif v is None:
            if text not in ("nan", "inf", "-inf"):
                return False
        elif not text.isidentifier() and float(text) != v:
            return False
    return True


def check(cangate, log):
    import cantools

    theirs = subprocess.run(
        [sys.executable, "-m", "cantools", "decode", "--single-line", DBC],
        stdin=open(log, "rb"),
        capture_output=True,
        check=True,
        text=True,
    ).stdout.splitlines()
    text = subprocess.run(
        [cangate, "decode", "--dbc", DBC, "--choices", log],
        capture_output=True,
        check=True,
        text=True,
    ).stdout.splitlines()
    js = subprocess.run(
        [cangate, "decode", "--dbc", DBC, "--json", log],
        capture_output=True,
        check=True,
        text=True,
    ).stdout.splitlines()
    if len(text) != len(theirs) or len(js) != len(theirs):
        print(f"line counts differ: cantools {len(theirs)}, text {len(text)}, json {len(js)}")
        return False
    for i, (a, b) in enumerate(zip(text, theirs)):
        if a != b:
            print(f"line {i + 1} differs:\n  cangate  {a}\n  cantools {b}")
            return False
    plain = subprocess.run(
        [cangate, "decode", "--dbc", DBC, log], capture_output=True, check=True, text=True
    ).stdout.splitlines()
    db = cantools.database.load_file(DBC)
    for i, (j, t) in enumerate(zip(js, plain)):
        if not json_agrees(json.loads(j), parse_text_values(t), db):
            print(f"line {i + 1}: JSON and text disagree:\n  {j}\n  {t}")
            return False
    print(f"agree: {len(theirs)} lines, cangate text (--choices) = cantools --single-line; "
          "JSON values = text values")
    return True


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=300000)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--cangate", default=os.path.join(ROOT, "target", "release", "cangate"))
    args = ap.parse_args()
    try:
        import cantools  # noqa: F401
    except ImportError:
        sys.exit("cantools is not installed: python3 -m pip install cantools")
    if not os.access(args.cangate, os.X_OK):
        sys.exit(f"{args.cangate}: no cangate binary (cargo build --release)")
    with tempfile.TemporaryDirectory() as tmp:
        log = os.path.join(tmp, "bench.log")
        with open(log, "w") as f:
            subprocess.run(
                [sys.executable, os.path.join(HERE, "gen_log.py"), str(args.frames)],
                stdout=f,
                check=True,
            )
        if not check(args.cangate, log):
            sys.exit(1)
        runs = {
            "cangate decode --json": ([args.cangate, "decode", "--dbc", DBC, "--json", log], None),
            "cangate decode (text)": ([args.cangate, "decode", "--dbc", DBC, log], None),
            "cantools decode --single-line": (
                [sys.executable, "-m", "cantools", "decode", "--single-line", DBC],
                log,
            ),
        }
        times = {k: [] for k in runs}
        for _ in range(args.rounds):
            for k, (cmd, stdin) in runs.items():
                times[k].append(timed(cmd, stdin))
    peer = "cantools decode --single-line"
    med = {
        k: (statistics.median(t[0] for t in ts), statistics.median(t[1] for t in ts))
        for k, ts in times.items()
    }
    print(f"{args.frames} frames, {args.rounds} rounds, medians (CPU = user + system; "
          "cangate decodes a log this long on two threads):")
    for k, (wall, cpu) in med.items():
        vs = "" if k == peer else (
            f"   cantools / this: wall {med[peer][0] / wall:6.1f}x  cpu {med[peer][1] / cpu:6.1f}x"
        )
        print(f"  {k:32} wall {wall:8.3f} s   cpu {cpu:8.3f} s{vs}")


if __name__ == "__main__":
    main()
