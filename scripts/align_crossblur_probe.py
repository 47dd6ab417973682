#!/usr/bin/env python3
"""Probe (not part of the tool): each frame's motion re-fitted against the reference by
blur-equalised ("cross-blur") registration, using the deblurring's estimated kernels. See
README.md (thirteenth session).

  python3 scripts/align_crossblur_probe.py CASE...        (dev cases, e.g. Desk-levin5)

For each case runs `sharphdr merge` with the guard off (`deblur.max_low_frequency_change =
1000`) and `--kernels --report --response` (once, cached in OUT, default /tmp/xblur), then
for every frame i but the reference r fits (theta, dx, dy, gain) so that

    K_r * W_q(B_i)  ~  gain * K_i * B_r

(B the green plane linearised by the run's curve and divided by the exposure time, W_q the
warp of the tool's convention, K the run's kernels: both sides then carry the blur K_i * K_r,
so a difference of blur no longer biases the fit), residual (P - R) / sqrt(P + R + floor)
over the pixels whose kernel-weighted share of clipped, black (code <= 2 or >= 248) or
outside samples is under 2 %, a soft-L1 loss, from the run's own motion. Prints the errors
against the truth before and after: the rotation, and the shift against the
centroid-consistent truth (dx + mu_i - A mu_r, mu the kernels' centroids), the fitted shift
read with the estimated kernels' centroids in the same way. Writes OUT/CASE.xblur-rot.json
(the fitted rotation, the run's shifts) and OUT/CASE.xblur-kcen.json (the fitted rotation and
the centroid-read shifts) for `merge --alignment-in`.
"""
import json, os, subprocess, sys
import numpy as np, cv2
from scipy.ndimage import map_coordinates
from scipy.optimize import least_squares
from scipy.signal import fftconvolve

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DEV = os.environ.get('DEV', os.path.join(ROOT, 'target', 'evalout', 'dev'))
BIN = os.path.join(ROOT, 'target', 'release', 'sharphdr')
OUT = os.environ.get('OUT', '/tmp/xblur')


def centroid(k):
    k = np.asarray(k, float); n = k.shape[0]; y, x = np.mgrid[0:n, 0:n]; s = k.sum()
    return (x * k).sum() / s - (n - 1) / 2, (y * k).sum() / s - (n - 1) / 2


def rotate(th, v):
    a = np.deg2rad(th); c, s = np.cos(a), np.sin(a)
    return c * v[0] + s * v[1], -s * v[0] + c * v[1]


def run(case):
    d, o = os.path.join(DEV, case), os.path.join(OUT, case)
    t = json.load(open(os.path.join(d, 'truth.json')))
    if not os.path.exists(os.path.join(o, 'r.json')):
        os.makedirs(os.path.join(o, 'k'), exist_ok=True)
        with open(os.path.join(o, 'forced.toml'), 'w') as f:
            f.write('[deblur]\nmax_low_frequency_change = 1000.0\n')
        files = [os.path.join(d, f['file']) for f in t['frames']]
        times = open(os.path.join(d, 'times.txt')).read().strip()
        extra = ['--times', times] if files[0].endswith('.png') else []
        subprocess.run([BIN, 'merge', *files, '-o', f'{o}/r.exr', '--report', f'{o}/r.json',
                        '--response', f'{o}/r.csv', '--kernels', f'{o}/k',
                        '--params', f'{o}/forced.toml', *extra], check=True,
                       stderr=subprocess.DEVNULL)
    return d, o, t


def probe(case):
    d, o, t = run(case)
    rep = json.load(open(os.path.join(o, 'r.json')))
    g = np.loadtxt(os.path.join(o, 'r.csv'), delimiter=',', skiprows=1)[:, 2]
    ks = {k['frame']: np.array(k['taps']).reshape(k['size'], -1)
          for k in json.load(open(os.path.join(o, 'k', 'kernels.json')))['kernels']}
    r = t['reference']

    def load(i):
        f = t['frames'][i]
        code = cv2.imread(os.path.join(d, f['file']), cv2.IMREAD_UNCHANGED)[..., 1]
        return g[code.astype(int)] / f['time'], ((code > 2) & (code < 248)).astype(float)

    br, okr = load(r)
    h, w = br.shape; cy, cx = (h - 1) / 2, (w - 1) / 2
    yy, xx = np.mgrid[0:h, 0:w].astype(float)

    def warp(img, q):
        c, s = np.cos(np.deg2rad(q[0])), np.sin(np.deg2rad(q[0]))
        x = c * (xx - cx) + s * (yy - cy) + cx + q[1]
        y = -s * (xx - cx) + c * (yy - cy) + cy + q[2]
        return map_coordinates(img, [y, x], order=1, mode='constant', cval=0)

    mu_r = centroid(t['frames'][r]['kernel']); mu_re = centroid(ks[r])
    motions = [dict(a) for a in rep['alignment']]
    kcen = [dict(a) for a in rep['alignment']]
    for i, f in enumerate(t['frames']):
        if i == r:
            continue
        al = rep['alignment'][i]; bi, oki = load(i)
        q0 = [al['theta_deg'], al['dx'], al['dy']]
        bad = (fftconvolve((warp(oki, q0) < 0.999).astype(float), ks[r], mode='same')
               + fftconvolve(1 - okr, ks[i], mode='same'))
        m = bad < 0.02
        m[:40] = m[-40:] = False; m[:, :40] = m[:, -40:] = False
        ref = fftconvolve(br, ks[i], mode='same')
        floor = 0.05 * np.median(ref[m]) if m.any() else 1.0
        src = np.where(oki > 0, bi, 0)

        def res(q):
            p = fftconvolve(warp(src, q), ks[r], mode='same') * np.exp(-q[3])
            e = (p - ref) / np.sqrt(np.maximum(p + ref, floor))
            return np.where(m, e, 0)[::2, ::2].ravel()

        sol = least_squares(res, q0 + [0.0], loss='soft_l1', f_scale=0.1, diff_step=[1e-3] * 4)
        th, dx, dy = sol.x[:3]
        mu = centroid(f['kernel']); rm = rotate(f['theta_deg'], mu_r)
        cdx, cdy = f['dx'] + mu[0] - rm[0], f['dy'] + mu[1] - rm[1]
        me = centroid(ks[i]); rme = rotate(th, mu_re)
        ex, ey = dx + me[0] - rme[0], dy + me[1] - rme[1]
        print(f"{case:24s} {i} theta err {abs(al['theta_deg'] - f['theta_deg']):.3f} -> "
              f"{abs(th - f['theta_deg']):.3f} deg | shift err {np.hypot(al['dx'] - cdx, al['dy'] - cdy):.2f}"
              f" -> {np.hypot(ex - cdx, ey - cdy):.2f} px | fitted on {m.mean():.2f} of the frame",
              flush=True)
        motions[i]['theta_deg'] = kcen[i]['theta_deg'] = float(th)
        kcen[i]['dx'], kcen[i]['dy'] = float(ex), float(ey)
    json.dump(motions, open(os.path.join(OUT, f'{case}.xblur-rot.json'), 'w'))
    json.dump(kcen, open(os.path.join(OUT, f'{case}.xblur-kcen.json'), 'w'))


if __name__ == '__main__':
    os.makedirs(OUT, exist_ok=True)
    for case in sys.argv[1:]:
        probe(case)
