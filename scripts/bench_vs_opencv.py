#!/usr/bin/env python3
"""Speed and memory of `sharphdr merge` against OpenCV's classic pipeline, in the same run.

  python3 scripts/bench_vs_opencv.py [--runs 5] [--bin target/release/sharphdr] [--extra "--no-deblur"]

Each run writes a new output file (the previous run's is deleted before the timing starts):
replacing an existing 18 MB EXR adds its deletion by the filesystem to the write, 10-30 ms on
this machine's ext4, a cost of the old file rather than of the merge. `--overwrite` times
the replacement instead (every run writing the same path).

`--bin` may be given more than once (two builds compared in the same run: each run times
OpenCV, then every binary in turn, so all see the same load).

Builds ../shared/eval's `big` case (five 2000x1500 JPEGs) under target/evalout/big if missing.
OpenCV is timed as ../shared/eval/peers.py does (AlignMTB + CalibrateDebevec + MergeDebevec,
frames already decoded); sharphdr is timed end to end as a process (decode, align, response,
merge, write EXR). Runs alternate so both see the same machine load; medians are compared.
Peak RSS comes from /usr/bin/time; the budget is relative to the decoded frames in f32.
"""
import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
EVAL = os.path.join(ROOT, "..", "shared", "eval")
sys.path.insert(0, EVAL)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--bin", action="append", default=None)
    ap.add_argument("--extra", default="")
    ap.add_argument("--case", default=None)
    ap.add_argument("--overwrite", action="store_true")
    a = ap.parse_args()
    bins = a.bin or [os.path.join(ROOT, "target", "release", "sharphdr")]
    import peers  # noqa: E402

    big = os.path.join(ROOT, "target", "evalout", "big")
    case = a.case or os.path.join(big, "stilllife-2000x1500-shake5")
    if not os.path.exists(os.path.join(case, "truth.json")):
        subprocess.run([sys.executable, os.path.join(EVAL, "bench.py"), "build", "big", big], check=True, cwd=EVAL)
    truth = json.load(open(os.path.join(case, "truth.json")))
    files = [os.path.join(case, f["file"]) for f in truth["frames"]]
    w, h = truth["size"]
    decoded_f32 = len(files) * w * h * 3 * 4
    out = tempfile.mkdtemp(prefix="shbench-")
    ocv = []
    ours, rss, stages = ([[] for _ in bins] for _ in range(3))
    for r in range(a.runs):
        _, dt = peers.opencv(case)
        ocv.append(dt)
        for b, exe in enumerate(bins):
            rep = os.path.join(out, "report.json")
            dst = os.path.join(out, "out.exr")
            if not a.overwrite and os.path.exists(dst):
                os.remove(dst)
                os.sync()
            cmd = ["/usr/bin/time", "-f", "%M", exe, "merge", *files, "-o", dst,
                   "--report", rep] + a.extra.split()
            t0 = time.perf_counter()
            p = subprocess.run(cmd, capture_output=True, text=True)
            ours[b].append(time.perf_counter() - t0)
            if p.returncode != 0:
                sys.exit(f"sharphdr failed: {p.stderr}")
            rss[b].append(int(p.stderr.strip().splitlines()[-1]) * 1024)
            stages[b].append(json.load(open(rep))["milliseconds"])
    mo = statistics.median(ocv)
    mode = "replacing the previous output" if a.overwrite else "each to a new output file"
    print(f"case: {os.path.basename(case)} ({len(files)} x {w}x{h} JPEG), {a.runs} alternating runs, {mode}")
    print(f"opencv align+calibrate+merge (decoded frames): median {mo:.3f} s  {['%.3f' % x for x in ocv]}")
    for b, exe in enumerate(bins):
        ms = statistics.median(ours[b])
        if len(bins) > 1:
            print(f"--- {exe}")
        print(f"sharphdr merge {a.extra} end to end: median {ms:.3f} s  {['%.3f' % x for x in ours[b]]}")
        print(f"ratio sharphdr / opencv: {ms / mo:.2f}")
        keys = list(stages[b][0].keys())
        med = {k: statistics.median(s.get(k, 0.0) for s in stages[b]) for k in keys}
        print("sharphdr per stage (median ms): " + ", ".join(f"{k} {v:.0f}" for k, v in med.items()))
        pk = max(rss[b])
        print(f"peak RSS {pk / 2**20:.0f} MiB = {pk / decoded_f32:.2f} x the decoded frames in f32 "
              f"({decoded_f32 / 2**20:.0f} MiB)")

if __name__ == "__main__":
    main()
