#!/usr/bin/env python3
"""Writes the seed corpus of every fuzz target under fuzz/seeds/<target>/.

Seeds are small real files cut from ../shared/data (read-only, not copied into the
repository) plus the committed seeds in fuzz/seed_files/ (outputs of sharphdr itself).
Usage: make_seeds.py DATA_DIR OUT_DIR
"""
import os
import shutil
import sys

import cv2
import numpy as np

data, out = sys.argv[1], sys.argv[2]
here = os.path.dirname(os.path.abspath(__file__))


def put(target, name, blob):
    d = os.path.join(out, target)
    os.makedirs(d, exist_ok=True)
    with open(os.path.join(d, name), "wb") as f:
        f.write(blob)


def enc(ext, img, params=()):
    ok, b = cv2.imencode(ext, img, list(params))
    assert ok, ext
    return b.tobytes()


frob = [os.path.join(data, "brackets/frobisher_001", f"IMG_260{i}.jpg") for i in range(3)]
mem = os.path.join(data, "brackets/memorial/memorial0066.png")
k16 = os.path.join(data, "kernels/levin2009/levin09_kernel5_maxnorm16.png")

# --- exif: the first 16 KiB of the real Canon JPEGs (APP1 comes first), a TIFF and a PNG
# carrying that EXIF, a PNG without EXIF
import io  # noqa: E402

import piexif  # noqa: E402

for p in frob:
    put("exif", os.path.basename(p) + ".head", open(p, "rb").read()[:16384])
exif_bytes = piexif.dump(piexif.load(frob[0]))
small = cv2.imread(frob[0])[100:116, 200:216]
jpg = enc(".jpg", small, [cv2.IMWRITE_JPEG_QUALITY, 80])
buf = io.BytesIO()
piexif.insert(exif_bytes, jpg, buf)
jpg_exif = buf.getvalue()
put("exif", "small_with_exif.jpg", jpg_exif)
# a TIFF whose IFD0 points at the Exif IFD: piexif's dump is a TIFF stream after "Exif\0\0"
put("exif", "exif_tiff_stream.tif", exif_bytes[6:] if exif_bytes.startswith(b"Exif") else exif_bytes)
png = enc(".png", small)
put("exif", "no_exif.png", png)
# PNG with an eXIf chunk (inserted before IEND)
import struct  # noqa: E402
import zlib  # noqa: E402

tiff = exif_bytes[6:] if exif_bytes.startswith(b"Exif") else exif_bytes
chunk = struct.pack(">I", len(tiff)) + b"eXIf" + tiff + struct.pack(">I", zlib.crc32(b"eXIf" + tiff))
put("exif", "with_exif.png", png[:-12] + chunk + png[-12:])

# --- decode: small crops of real frames in every container and depth sharphdr reads
crop = cv2.imread(mem, cv2.IMREAD_UNCHANGED)[200:232, 300:332]
put("decode", "memorial_32.png", enc(".png", crop))
put("decode", "memorial_32_grey.png", enc(".png", cv2.cvtColor(crop, cv2.COLOR_BGR2GRAY)))
put("decode", "memorial_32_16bit.png", enc(".png", crop.astype(np.uint16) * 257))
put("decode", "memorial_32.tif", enc(".tif", crop))
put("decode", "memorial_32_16bit.tif", enc(".tif", crop.astype(np.uint16) * 257))
put("decode", "memorial_32.jpg", enc(".jpg", crop, [cv2.IMWRITE_JPEG_QUALITY, 90]))
put("decode", "memorial_32_progressive.jpg",
    enc(".jpg", crop, [cv2.IMWRITE_JPEG_PROGRESSIVE, 1]))
put("decode", "memorial_32_grey.jpg", enc(".jpg", cv2.cvtColor(crop, cv2.COLOR_BGR2GRAY)))
put("decode", "frobisher_16_exif.jpg", jpg_exif)
put("decode", "levin_kernel5_16bit.png", open(k16, "rb").read())
rgba = cv2.cvtColor(crop, cv2.COLOR_BGR2BGRA)
put("decode", "memorial_32_rgba.png", enc(".png", rgba))

# --- radiance: crops of the real HDR images as .hdr, .pfm and .exr (several compressions)
hdr = cv2.imread(os.path.join(data, "hdr_gt/memorial.hdr"), cv2.IMREAD_UNCHANGED)
h = hdr[300:324, 200:224]
put("radiance", "memorial_24.hdr", enc(".hdr", h))
put("radiance", "memorial_24_flat.hdr", enc(".hdr", h, [cv2.IMWRITE_HDR_COMPRESSION,
                                                         cv2.IMWRITE_HDR_COMPRESSION_NONE]))
put("radiance", "memorial_24.pfm", enc(".pfm", h))
put("radiance", "memorial_24_grey.pfm", enc(".pfm", cv2.cvtColor(h, cv2.COLOR_BGR2GRAY)))
try:
    import OpenEXR  # noqa: E402

    desk = OpenEXR.File(os.path.join(data, "hdr_gt/Desk.exr"))
    ch = desk.channels()
    rgb = None
    if "RGBA" in ch:
        rgb = ch["RGBA"].pixels[400:416, 300:316, :3]
    elif "RGB" in ch:
        rgb = ch["RGB"].pixels[400:416, 300:316]
    else:
        rgb = np.stack([ch[c].pixels[400:416, 300:316] for c in "RGB"], -1)
    rgb = np.ascontiguousarray(rgb)
    for comp, name in [(OpenEXR.NO_COMPRESSION, "none"), (OpenEXR.RLE_COMPRESSION, "rle"),
                       (OpenEXR.ZIP_COMPRESSION, "zip"), (OpenEXR.PIZ_COMPRESSION, "piz"),
                       (OpenEXR.PXR24_COMPRESSION, "pxr24")]:
        for dtype, dn in [(np.float16, "half"), (np.float32, "float")]:
            hd = {"compression": comp, "type": OpenEXR.scanlineimage}
            f = OpenEXR.File(hd, {"RGB": rgb.astype(dtype)})
            p = os.path.join(out, "radiance", f"desk_16_{name}_{dn}.exr")
            f.write(p)
    y = np.ascontiguousarray(rgb[..., 1].astype(np.float16))
    OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.tiledimage,
                  "tiles": OpenEXR.TileDescription()},
                 {"Y": y}).write(os.path.join(out, "radiance", "desk_16_tiled_y.exr"))
except Exception as e:  # the other seeds still let the EXR reader be reached
    print(f"make_seeds: EXR seeds skipped ({e})", file=sys.stderr)

# --- times: the real brackets' exposure lists, as decimals and as fractions
for name in ["frobisher_001", "memorial"]:
    rows = [l.split() for l in open(os.path.join(data, "brackets", name, "exposures.txt"))
            if l.strip() and not l.startswith("#")]
    ts = [float(r[1]) for r in rows]
    put("times", name + ".txt", ",".join(r[1] for r in rows).encode())
    frac = [f"1/{round(1 / t)}" if t < 1 else f"{t:g}" for t in ts]
    put("times", name + "_fractions.txt", " , ".join(frac).encode())
put("times", "mixed.txt", b"1/30, .25,1e-3 ,2, 1.5/3")

# --- response CSV: DoRF camera curves (Grossberg & Nayar) inverted to code -> exposure,
# and sharphdr's own response.csv
irr = np.loadtxt(os.path.join(data, "crf/dorf_201_irradiance_axis.txt"))
bri = np.loadtxt(os.path.join(data, "crf/dorf_201_brightness.txt"), max_rows=120)
codes = np.arange(256) / 255.0
for k in (0, 50, 100):
    cols = []
    for c in range(3):
        b = np.maximum.accumulate(bri[k + 7 * c])
        e = np.interp(codes, b, irr)
        cols.append(np.maximum.accumulate(np.maximum(e, 1e-4)))
    text = "code,red,green,blue\n" + "".join(
        f"{z},{cols[0][z]:.9e},{cols[1][z]:.9e},{cols[2][z]:.9e}\n" for z in range(256))
    put("response_csv", f"dorf_{k}.csv", text.encode())

# --- committed seeds (sharphdr's own outputs)
for target in os.listdir(os.path.join(here, "seed_files")):
    src = os.path.join(here, "seed_files", target)
    for f in os.listdir(src):
        os.makedirs(os.path.join(out, target), exist_ok=True)
        shutil.copy(os.path.join(src, f), os.path.join(out, target, f))
for target in sorted(os.listdir(out)):
    files = os.listdir(os.path.join(out, target))
    size = sum(os.path.getsize(os.path.join(out, target, f)) for f in files)
    print(f"seeds {target}: {len(files)} files, {size} bytes")
