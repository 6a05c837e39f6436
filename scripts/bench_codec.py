#!/usr/bin/env python3
"""The DBC codec figures of scripts/bench.sh, against cantools on the same
frames: random payloads of a DBC's real messages (seeded), as a candump log;
cantools' Message.decode in-process (numbers, as ours: decode_choices=False), `python -m cantools decode` and
`tcu-emu dbc decode` end to end (CPU time of the process, output to
/dev/null). Prints one JSON object.

Usage: bench_codec.py DBC LOG FRAMES BIN"""
import json
import random
import resource
import subprocess
import sys
import time

import cantools


def make_log(db, path, n, seed=1):
    rnd = random.Random(seed)
    msgs = [m for m in db.messages if m.length <= 64]
    with open(path, "w") as f:
        t = 1000.0
        for _ in range(n):
            t += 0.0001
            m = rnd.choice(msgs)
            data = bytes(rnd.randrange(256) for _ in range(m.length))
            ident = f"{m.frame_id:08X}" if m.is_extended_frame else f"{m.frame_id:03X}"
            sep = "##0" if m.length > 8 else "#"
            f.write(f"({t:.6f}) vcan0 {ident}{sep}{data.hex().upper()}\n")


def read_log(path):
    frames = []
    for line in open(path):
        _, _, frame = line.split()
        ident, _, data = frame.partition("#")
        data = data[2:] if data.startswith("#") else data
        frames.append((int(ident, 16), bytes.fromhex(data)))
    return frames


def child_cpu_s(args, stdin_path):
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    with open(stdin_path) as f:
        subprocess.run(args, stdin=f, stdout=subprocess.DEVNULL, check=True)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def main():
    dbc, log, n, binary = sys.argv[1], sys.argv[2], int(sys.argv[3]), sys.argv[4]
    db = cantools.database.load_file(dbc, strict=False)
    make_log(db, log, n)
    frames = read_log(log)
    by_id = {m.frame_id: m for m in db.messages}
    todo = [(by_id[i], d) for i, d in frames if i in by_id]
    refused = 0
    best = float("inf")
    sample = todo[: min(len(todo), 50_000)]
    for _ in range(3):
        t0 = time.process_time()
        for m, d in sample:
            try:
                m.decode(d, decode_choices=False)
            except Exception:
                refused += 1
        best = min(best, time.process_time() - t0)
    ours_cpu = child_cpu_s([binary, "dbc", "decode", dbc], log)
    theirs_cpu = child_cpu_s([sys.executable, "-m", "cantools", "decode", "--single-line", "--no-strict", "--no-decode-choices", dbc], log)
    print(json.dumps({
        "frames": len(frames),
        "cantools_inprocess_ns_per_frame": best / len(sample) * 1e9,
        "cantools_refused": refused // 3,
        "cli_ours_ns_per_frame": ours_cpu / len(frames) * 1e9,
        "cli_cantools_ns_per_frame": theirs_cpu / len(frames) * 1e9,
    }))


if __name__ == "__main__":
    main()
