"""Contact sheet of previews: sharphdr's default preview beside other operators.

  python3 tools/preview_sheet.py OUT.png CASE=RESULT.exr [CASE=RESULT.exr ...]
      [--bin target/release/sharphdr] [--before OLD_BIN] [--height 150]

Per case (a row): sharphdr's `tonemap` default (on the full-size result), optionally an older
binary's default (`--before`), and pfstools' `pfstmo_mantiuk06` and `pfstmo_reinhard05`
(Debian `pfstools`; on the result downscaled to 1000 px by `pfssize`, then `pfsgamma -g 2.2`), each
downscaled to HEIGHT pixels and labelled. Needs numpy, opencv (cv2).
"""
import os
import subprocess
import sys
import tempfile

import cv2
import numpy as np


def tile(img, h, label):
    s = h / img.shape[0]
    img = cv2.resize(img, (max(1, round(img.shape[1] * s)), h), interpolation=cv2.INTER_AREA)
    bar = np.full((18, img.shape[1], 3), 255, np.uint8)
    cv2.putText(bar, label, (4, 13), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (0, 0, 0), 1, cv2.LINE_AA)
    return np.vstack([bar, img])


def pfs(op, small_hdr, out_png):
    cmd = f"pfsin {small_hdr} | {op} 2>/dev/null | pfsgamma -g 2.2 | pfsout {out_png}"
    subprocess.run(cmd, shell=True, check=True)
    return cv2.imread(out_png)


def main():
    args = sys.argv[1:]
    opt = {"--bin": "target/release/sharphdr", "--before": None, "--height": "150"}
    cases = []
    out = None
    i = 0
    while i < len(args):
        if args[i] in opt:
            opt[args[i]] = args[i + 1]
            i += 2
            continue
        if out is None:
            out = args[i]
        else:
            name, _, exr = args[i].partition("=")
            cases.append((name, exr))
        i += 1
    h = int(opt["--height"])
    rows = []
    with tempfile.TemporaryDirectory() as d:
        for k, (name, exr) in enumerate(cases):
            tiles = []
            ours = os.path.join(d, f"{k}-ours.png")
            subprocess.run([opt["--bin"], "tonemap", exr, "-o", ours, "-q"], check=True)
            tiles.append(tile(cv2.imread(ours), h, "sharphdr"))
            if opt["--before"]:
                old = os.path.join(d, f"{k}-old.png")
                subprocess.run([opt["--before"], "tonemap", exr, "-o", old, "-q"], check=True)
                tiles.append(tile(cv2.imread(old), h, "sharphdr before"))
            small = os.path.join(d, f"{k}.hdr")
            subprocess.run(f"pfsin '{exr}' | pfssize --maxx 1000 --maxy 1000 | pfsout {small}",
                           shell=True, check=True)
            tiles.append(tile(pfs("pfstmo_mantiuk06", small, os.path.join(d, "m.png")), h, "mantiuk06"))
            tiles.append(tile(pfs("pfstmo_reinhard05", small, os.path.join(d, "r.png")), h, "reinhard05"))
            row = np.hstack([np.pad(t, ((0, 4), (0, 4), (0, 0)), constant_values=255) for t in tiles])
            head = np.full((20, row.shape[1], 3), 255, np.uint8)
            cv2.putText(head, name, (4, 15), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
            rows.append(np.vstack([head, row]))
    # rows packed two to a line where they fit beside each other (portrait cases are narrow)
    wmax = max(r.shape[1] for r in rows)
    lines, cur = [], []
    for r in rows:
        if cur and sum(x.shape[1] for x in cur) + r.shape[1] + 12 > wmax:
            lines.append(cur)
            cur = []
        cur.append(r)
    lines.append(cur)

    def join(line):
        hmax = max(x.shape[0] for x in line)
        parts = []
        for x in line:
            parts.append(np.pad(x, ((0, hmax - x.shape[0]), (0, 12), (0, 0)), constant_values=255))
        j = np.hstack(parts)
        return np.pad(j, ((0, 0), (0, wmax + 12 - j.shape[1]), (0, 0)), constant_values=255)
    sheet = np.vstack([join(line) for line in lines])
    cv2.imwrite(out, sheet, [cv2.IMWRITE_PNG_COMPRESSION, 9])
    print(f"wrote {out}: {sheet.shape[1]}x{sheet.shape[0]}, {os.path.getsize(out) / 1e6:.2f} MB")


if __name__ == "__main__":
    main()
