#!/usr/bin/env python3
"""The Python package's overhead against the command line, on one bracket, in the same run.

  python scripts/bench_python.py [--runs 3] [--bin target/release/sharphdr]
      [--case /work/evalbig/stilllife-2000x1500-shake5] [--extra "--no-deblur"]

Run it with the interpreter of a virtual environment where `pip install ./python` put the
package (built in release, as pip builds it by default). Each run times `sharphdr merge` as a
process (decode, align, response, merge, deblur, write EXR), then the same work from Python
in this process: `sharphdr.merge` on the same paths and times, then `sharphdr.write_exr` of
its radiance to a new file (the CLI's output, without its parameter file). Runs alternate so
both see the same machine load; medians are compared. The ratios printed are Python / CLI,
of the wall time and of the CPU time (user + system, every thread; on a shared machine the
steadier of the two).

The case folder holds frame*.jpg (or .png) and times.txt; the default is ../shared/eval's
`big` case (five 2000x1500 JPEGs, 5 px shake) as built under /work/evalbig.
"""
import argparse
import glob
import os
import resource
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
    def cpu(who):
        u = resource.getrusage(who)
        return u.ru_utime + u.ru_stime

    cli_s, py_s, py_merge_s, cli_cpu, py_cpu = [], [], [], [], []
    with tempfile.TemporaryDirectory() as d:
        for run in range(a.runs):
            out = os.path.join(d, f"cli{run}.exr")
            c0, t0 = cpu(resource.RUSAGE_CHILDREN), time.perf_counter()
            subprocess.run([a.bin, "merge", *frames, "--times", times_text, "-o", out, "--quiet", *extra], check=True)
            cli_s.append(time.perf_counter() - t0)
            cli_cpu.append(cpu(resource.RUSAGE_CHILDREN) - c0)
            out = os.path.join(d, f"py{run}.exr")
            c0, t0 = cpu(resource.RUSAGE_SELF), time.perf_counter()
            r = sharphdr.merge(frames, times, **kwargs)
            t1 = time.perf_counter()
            sharphdr.write_exr(out, r.radiance)
            py_s.append(time.perf_counter() - t0)
            py_cpu.append(cpu(resource.RUSAGE_SELF) - c0)
            py_merge_s.append(t1 - t0)
            del r
            print(
                f"run {run + 1}: cli {cli_s[-1]:.3f} s (cpu {cli_cpu[-1]:.3f} s), python "
                f"{py_s[-1]:.3f} s (cpu {py_cpu[-1]:.3f} s; merge {py_merge_s[-1]:.3f} s + write "
                f"{py_s[-1] - py_merge_s[-1]:.3f} s)",
                flush=True,
            )
    med = statistics.median
    c, p = med(cli_s), med(py_s)
    cc, pc = med(cli_cpu), med(py_cpu)
    print(
        f"median of {a.runs}: wall cli {c:.3f} s, python {p:.3f} s (merge alone "
        f"{med(py_merge_s):.3f} s): python / cli = {p / c:.3f} ({(p / c - 1) * 100:+.1f} %); "
        f"cpu cli {cc:.3f} s, python {pc:.3f} s: {pc / cc:.3f} ({(pc / cc - 1) * 100:+.1f} %)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
