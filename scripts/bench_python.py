#!/usr/bin/env python3
"""The Python package's overhead against the command line, on one bracket, in the same run.

  python scripts/bench_python.py [--runs 3] [--bin target/release/sharphdr]
      [--case /work/evalbig/stilllife-2000x1500-shake5] [--extra "--no-deblur"]

Run it with the interpreter of a virtual environment where `pip install ./python` put the
package (built in release, as pip builds it by default). Each run times `sharphdr merge` as a
process (decode, align, response, merge, deblur, write EXR), then the same work from Python
in this process: `sharphdr.merge` on the same paths and times, then `sharphdr.write_exr` of
its radiance to a new file (the CLI's output, without its parameter file). Runs alternate so
both see the same machine load; medians are compared. The ratio printed is Python / CLI.

The case folder holds frame*.jpg (or .png) and times.txt; the default is ../shared/eval's
`big` case (five 2000x1500 JPEGs, 5 px shake) as built under /work/evalbig.
"""
import argparse
import glob
import os
import shlex
import statistics
import subprocess
import sys
import tempfile
import time

import sharphdr

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--bin", default=os.path.join(ROOT, "target", "release", "sharphdr"))
    ap.add_argument("--case", default="/work/evalbig/stilllife-2000x1500-shake5")
    ap.add_argument("--extra", default="", help="flags for both, of: --no-deblur, --preset P")
    a = ap.parse_args()
    frames = sorted(glob.glob(os.path.join(a.case, "frame*.jpg")) + glob.glob(os.path.join(a.case, "frame*.png")))
    times_text = open(os.path.join(a.case, "times.txt")).read().strip()
    times = [float(eval(t, {}, {})) for t in times_text.split(",")]  # 1/512 -> 0.001953125
    extra = shlex.split(a.extra)
    kwargs = {}
    if "--no-deblur" in extra:
        kwargs["deblur"] = False
    if "--preset" in extra:
        kwargs["preset"] = extra[extra.index("--preset") + 1]
    cli_s, py_s, py_merge_s = [], [], []
    with tempfile.TemporaryDirectory() as d:
        for run in range(a.runs):
            out = os.path.join(d, f"cli{run}.exr")
            t0 = time.perf_counter()
            subprocess.run([a.bin, "merge", *frames, "--times", times_text, "-o", out, "--quiet", *extra], check=True)
            cli_s.append(time.perf_counter() - t0)
            out = os.path.join(d, f"py{run}.exr")
            t0 = time.perf_counter()
            r = sharphdr.merge(frames, times, **kwargs)
            t1 = time.perf_counter()
            sharphdr.write_exr(out, r.radiance)
            py_s.append(time.perf_counter() - t0)
            py_merge_s.append(t1 - t0)
            print(
                f"run {run + 1}: cli {cli_s[-1]:.2f} s, python {py_s[-1]:.2f} s "
                f"(merge {py_merge_s[-1]:.2f} s + write {py_s[-1] - py_merge_s[-1]:.2f} s)",
                flush=True,
            )
    c, p = statistics.median(cli_s), statistics.median(py_s)
    print(
        f"median of {a.runs}: cli {c:.2f} s, python {p:.2f} s (merge alone "
        f"{statistics.median(py_merge_s):.2f} s); python / cli = {p / c:.3f} "
        f"({(p / c - 1) * 100:+.1f} %)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
