#!/usr/bin/env python3
"""Deblurring diagnostics on evaluation cases: score and kernel NCC against the truth.

  python3 tools/deblur_diag.py CASE_DIR... [--bin target/release/sharphdr] [--extra "--method default"]
                                [--truth-align] [--search 8] [--nonblind]

For each case runs `sharphdr merge` twice (--no-deblur and with EXTRA), scores both with
../shared/eval/score.py and prints, per frame, the normalised cross-correlation (after the best
integer shift) of the estimated kernel with the true one. With --truth-align both runs get the
case's true motion (truth.json) through --alignment-in instead of estimating it. --search N
also scores each result with score.py's integer-shift search widened from its +-4 px to +-N
and prints that score and both shifts: a deblurred result's geometry is defined only up to
its kernels' position (several pixels on the Levin cases), and a result one pixel past the
+-4 search loses ~2 dB for geometry alone (memorial-levin5, 2026-12-18). --nonblind hands the
deblurred run the case's true kernels (--kernels-in) and true motion (implies --truth-align):
the ceiling of the solve, to set beside ../shared/eval's oracle, which is handed the same.
--subpixel also scores each result resampled (cubic) by fractional shifts of a quarter pixel
up to half a pixel and prints the best SSIM-mu's score and shift: a blind result's geometry
is defined only up to its kernels' common position, and score.py's whole-pixel search
charges the sub-pixel rest to the result (memorial-levin5, 2026-12-21: SSIM-mu 0.898 at the
whole-pixel shift, 0.935 a quarter and a half pixel off). With --subpixel the kernels' NCC is
also printed at the best quarter-pixel shift of the true kernel (an exact Fourier shift).
"""
import argparse, json, os, subprocess, sys, tempfile, time
import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
EVAL = os.path.join(ROOT, "..", "shared", "eval")
sys.path.insert(0, EVAL)
import score, hdrio  # noqa: E402
from scipy.signal import correlate  # noqa: E402


def ncc(a, b):
    a = np.asarray(a, float); b = np.asarray(b, float)
    c = correlate(a, b, mode="full")
    return float(c.max() / (np.linalg.norm(a) * np.linalg.norm(b) + 1e-300))


# the fractional shifts both sub-pixel searches try: quarter pixels, |d| <= 1/2
QUARTER_SHIFTS = np.arange(-0.5, 0.51, 0.25)


def ncc_subpixel(est, true, n=128):
    """ncc() of est against the true kernel moved by the best quarter-pixel shift, |d| <= 1/2
    (an exact Fourier shift on an n x n zero-padded grid, so the true kernel is not smoothed)."""
    t = np.asarray(true, float)
    pad = np.zeros((n, n)); pad[:t.shape[0], :t.shape[1]] = t
    spec = np.fft.fft2(pad); u = np.fft.fftfreq(n)
    best = -1.0
    for fy in QUARTER_SHIFTS:
        for fx in QUARTER_SHIFTS:
            moved = np.real(np.fft.ifft2(spec * np.exp(-2j * np.pi * (u[None, :] * fx + u[:, None] * fy))))
            best = max(best, ncc(est, moved))
    return best


def true_kernels(truth, path):
    """Writes the case's true kernels, short to long, centred in one odd size, as --kernels does."""
    order = np.argsort([f["time"] for f in truth["frames"]])
    ks = [np.array(truth["frames"][j]["kernel"], float) for j in order]
    n = max(k.shape[0] for k in ks) | 1
    out = []
    for j, k in enumerate(ks):
        o = (n - k.shape[0]) // 2
        big = np.zeros((n, n)); big[o:o + k.shape[0], o:o + k.shape[1]] = k
        out.append({"frame": j, "size": n, "taps": big.ravel().tolist()})
    json.dump({"kernels": out}, open(path, "w"))


def subpixel_best(img, gt, lum_range):
    """The best SSIM-mu score of img shifted by fractional (dx, dy) in quarter pixels, |d| <= 1/2."""
    from scipy.ndimage import shift as nd_shift
    img = np.nan_to_num(np.asarray(img, np.float64), nan=0, posinf=0, neginf=0)
    best = None
    for fy in QUARTER_SHIFTS:
        for fx in QUARTER_SHIFTS:
            moved = np.stack([nd_shift(img[..., c], (fy, fx), order=3, mode="nearest")
                              for c in range(img.shape[2])], -1)
            s = score.score(np.maximum(moved, 0), gt, lum_range=lum_range)
            if "ssim_mu" in s and (best is None or s["ssim_mu"] > best[0]["ssim_mu"]):
                best = (s, float(fx), float(fy))
    return best


def run(case, binary, extra, tag, truth_align=False, search=None, nonblind=False, subpixel=False):
    truth = json.load(open(os.path.join(case, "truth.json")))
    files = [os.path.join(case, f["file"]) for f in truth["frames"]]
    times = open(os.path.join(case, "times.txt")).read().strip()
    out = tempfile.mkdtemp(prefix="dd-")
    res = os.path.join(out, "out.exr")
    os.makedirs(os.path.join(out, "k"))
    cmd = [binary, "merge", *files, "-o", res, "--response", os.path.join(out, "r.csv"),
           "--report", os.path.join(out, "rep.json")]
    if not files[0].endswith(".jpg"):
        cmd += ["--times", times]
    if truth_align:
        al = os.path.join(out, "align.json")
        json.dump([{k: f[k] for k in ("dx", "dy", "theta_deg")} for f in truth["frames"]],
                  open(al, "w"))
        cmd += ["--alignment-in", al]
    cmd += extra
    if nonblind:
        kin = os.path.join(out, "true-kernels.json")
        true_kernels(truth, kin)
        cmd += ["--kernels-in", kin]
    if "--no-deblur" not in extra:
        cmd += ["--kernels", os.path.join(out, "k")]
    t0 = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True)
    dt = time.perf_counter() - t0
    if p.returncode != 0:
        print(tag, "FAILED", p.stderr[-500:]); return None
    gt = hdrio.read_hdr(os.path.join(case, truth["gt"]))
    img = hdrio.read_hdr(res)
    s = score.score(img, gt, lum_range=score.measurable_range(truth))
    if search:
        w = score.score(img, gt, lum_range=score.measurable_range(truth), search=search)
        s["wide"] = f"+-{search}: psnr {w['psnr_mu']:.2f} ssim {w['ssim_mu']:.3f} shift {w['shift']} (+-4: {s['shift']})"
    if subpixel:
        b, fx, fy = subpixel_best(img, gt, score.measurable_range(truth))
        s["subpx"] = (f"subpixel ({fx:+.2f}, {fy:+.2f}): psnr {b['psnr_mu']:.2f} "
                      f"ssim {b['ssim_mu']:.3f} log2 {b['log2_rmse']:.3f}")
    ks = []
    kj = os.path.join(out, "k", "kernels.json")
    if os.path.exists(kj):
        est = json.load(open(kj))["kernels"]
        order = np.argsort([f["time"] for f in truth["frames"]])
        for j, e in enumerate(est):
            tk = np.array(truth["frames"][order[j]]["kernel"])
            ek = np.array(e["taps"]).reshape(e["size"], e["size"])
            ks.append((ncc(ek, tk), tk.shape[0], ncc_subpixel(ek, tk) if subpixel else None))
    rep = json.load(open(os.path.join(out, "rep.json")))
    s["lfc"] = (rep.get("deblur") or {}).get("low_frequency_change_stops")
    s["clfc"] = (rep.get("deblur") or {}).get("crop_low_frequency_change_stops")
    s["curve"] = score.curve_error(os.path.join(out, "r.csv"), truth)
    return s, dt, ks, out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("cases", nargs="+")
    ap.add_argument("--bin", default=os.path.join(ROOT, "target", "release", "sharphdr"))
    ap.add_argument("--extra", default="--method default")
    ap.add_argument("--no-base", action="store_true")
    ap.add_argument("--truth-align", action="store_true")
    ap.add_argument("--search", type=int, default=None)
    ap.add_argument("--nonblind", action="store_true")
    ap.add_argument("--subpixel", action="store_true")
    a = ap.parse_args()
    if a.nonblind:
        a.truth_align = True
    for case in a.cases:
        name = os.path.basename(case.rstrip("/"))
        if not a.no_base:
            b = run(case, a.bin, ["--no-deblur"], "base", a.truth_align, a.search)
            if b:
                print(f"{name:28s} nodeblur psnr {b[0]['psnr_mu']:.2f} ssim {b[0]['ssim_mu']:.3f} log2 {b[0]['log2_rmse']:.3f} curve {b[0]['curve']:.4f} {b[1]:.1f}s {b[0].get('wide', '')}")
        r = run(case, a.bin, a.extra.split(), "deblur", a.truth_align, a.search, a.nonblind,
                a.subpixel)
        if r:
            s, dt, ks, out = r
            kt = " ".join(f"{n:.2f}/{sz}" for n, sz, _ in ks)
            if a.subpixel and ks:
                kt += "  subpixel ncc " + " ".join(f"{q:.2f}" for _, _, q in ks)
            print(f"{name:28s} deblur   lfc {s['lfc']} clfc {s['clfc']} psnr {s['psnr_mu']:.2f} ssim {s['ssim_mu']:.3f} log2 {s['log2_rmse']:.3f} curve {s['curve']:.4f} {dt:.1f}s  ncc {kt}  ({out}) {s.get('wide', '')} {s.get('subpx', '')}", flush=True)


if __name__ == "__main__":
    main()
