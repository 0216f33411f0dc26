#!/usr/bin/env python3
"""Picks a saved corpus within a budget from a libFuzzer merge control file.

    ./target/.../release/TARGET -merge=1 -use_counters=0 -merge_control_file=T.ctl EMPTY_DIR corpus/TARGET
    python3 pick.py T.ctl ../tests/fixtures/fuzz/TARGET [KIB]

The merge lists, per input (smallest first), the coverage edges no smaller input reached; the
inputs with the most such edges per byte are kept, up to 150 files and KIB KiB (default 480).
"""
import os
import shutil
import sys

ctl, out = sys.argv[1], sys.argv[2]
max_files, max_bytes = 150, int(sys.argv[3] if len(sys.argv) > 3 else 480) * 1024
lines = open(ctl, errors="replace").read().split("\n")
n = int(lines[0])
files = lines[2 : 2 + n]
edges, size = {}, {}
for line in lines[2 + n :]:
    p = line.split()
    if p and p[0] == "STARTED":
        size[int(p[1])] = int(p[2])
    elif p and p[0] == "COV":
        edges[int(p[1])] = len(p) - 2
ranked = sorted((i for i in edges if edges[i]), key=lambda i: -edges[i] / (size[i] + 512))
picked, total = [], 0
for i in ranked:
    if len(picked) < max_files and total + size[i] <= max_bytes:
        picked.append(i)
        total += size[i]
os.makedirs(out, exist_ok=True)
for i in picked:
    shutil.copy(files[i], out)
kept, all_edges = sum(edges[i] for i in picked), sum(edges.values())
print(f"kept {len(picked)} of {len(ranked)} inputs, {total // 1024} KiB, {kept} of {all_edges} edges")
