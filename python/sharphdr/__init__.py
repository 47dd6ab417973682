"""sharphdr: sharp HDR images from hand-held exposure brackets, NumPy in, NumPy out.

The same library as the ``sharphdr`` command line (Rust), called in-process:

    >>> import sharphdr
    >>> r = sharphdr.merge(["f0.png", "f1.png", "f2.png"], times=[1/60, 1/15, 1/4])
    >>> r.radiance.shape, r.radiance.dtype        # (H, W, 3), float32
    >>> sharphdr.write_exr("out.exr", r.radiance)  # what `sharphdr merge -o out.exr` writes

Every call releases the GIL while it works, stops on Ctrl-C (KeyboardInterrupt, nothing
partial written) and raises :class:`Error` subclasses with the library's messages:
:class:`InputError` for bad data (the command line's exit 1), :class:`ParameterError` for a
bad argument (exit 2). Results do not depend on ``threads``.
"""

from __future__ import annotations

import copy
import json
import os
from dataclasses import dataclass, field
from typing import Any, Callable, Dict, List, Optional, Sequence, Union

import numpy as np

from . import _sharphdr
from ._sharphdr import Error, InputError, ParameterError

__version__: str = _sharphdr.__version__

__all__ = [
    "Error",
    "InputError",
    "ParameterError",
    "Frame",
    "Result",
    "Simulation",
    "merge",
    "preset_params",
    "read_bracket",
    "read_radiance",
    "score",
    "simulate",
    "write_exr",
]

PathLike = Union[str, "os.PathLike[str]"]


@dataclass
class Result:
    """A merged bracket.

    radiance: float32 array, H x W x 3 (H x W for grey frames): linear scene radiance in the
        reference frame's geometry, up to the response's scale (green code 128 = 1).
    response: float32 array, 256 x 3: the relative exposure that produces each code, per
        channel (the command line's --response CSV; green at code 128 = 1).
    kernels: the blur kernels, one square float32 array per frame (short to long exposure,
        each summing to 1); empty without deblurring.
    alignment: one dict per frame (short to long), {"dx", "dy", "theta_deg"}: a scene point
        at p of the reference is at A (p - c) + c + (dx, dy) in that frame (the report's
        convention).
    report: the JSON report of ``sharphdr merge --report`` as a dict ("output" is None).
    """

    radiance: np.ndarray
    response: np.ndarray
    kernels: List[np.ndarray]
    alignment: List[Dict[str, float]]
    report: Dict[str, Any]


@dataclass
class Frame:
    """One frame of a bracket read by :func:`read_bracket`.

    pixels: uint8 or uint16 array, H x W x 3 (or H x W), the file's decoded samples.
    time: exposure time, seconds. exposure: relative exposure (time, scaled by ISO and
    aperture against the first frame's where those vary). time_source: "exif_exposure_time",
    "exif_shutter_speed" or "given". index: position in the paths given. exif: the camera's
    make, model, lens, capture date, exposure time, f-number and ISO where present.
    """

    path: str
    index: int
    pixels: np.ndarray
    time: float
    exposure: float
    time_source: str
    bit_depth: int
    exif: Optional[Dict[str, Any]] = None


@dataclass
class Simulation:
    """A synthetic bracket from :func:`simulate`.

    frames: uint8 arrays H x W x 3, short to long exposure; times: seconds, one per frame;
    truth: float32 H x W x 3 ground-truth radiance in the reference frame's geometry;
    info: the ``truth.json`` of ``sharphdr simulate`` (motion, kernels, curve samples).
    """

    frames: List[np.ndarray]
    times: List[float]
    truth: np.ndarray
    info: Dict[str, Any] = field(default_factory=dict)


def preset_params(preset: str = "balanced") -> Dict[str, Dict[str, Any]]:
    """Every parameter of a preset ("fast", "balanced", "best"), as the sections and keys of
    the command line's parameter files: {"stages", "align", "response", "deblur"}."""
    return json.loads(_sharphdr.preset_params(preset))


def _overlay(base: Dict[str, Any], over: Dict[str, Any], prefix: str) -> None:
    for k, v in over.items():
        name = f"{prefix}{k}"
        if k not in base:
            raise ParameterError(
                f"params: unknown key {name!r} (expected one of {', '.join(sorted(base))})"
            )
        if isinstance(base[k], dict) and isinstance(v, dict):
            _overlay(base[k], v, name + ".")
        else:
            base[k] = v


def _settings(preset: str, params: Optional[Dict[str, Any]], deblur: bool, seed: int) -> str:
    s = preset_params(preset)
    if params is not None:
        if not isinstance(params, dict):
            raise ParameterError(
                f"params: a {type(params).__name__}; expected a dict of sections "
                "(stages, align, response, deblur), as in a .params.toml file"
            )
        _overlay(s, copy.deepcopy(params), "")
    if not deblur:
        s["stages"]["deblur"] = False
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
        raise ParameterError(f"seed {seed!r}: expected an integer >= 0")
    s["response"]["seed"] = seed
    s["deblur"]["seed"] = seed
    return json.dumps(s)


def merge(
    frames: Sequence[Union[PathLike, np.ndarray]],
    times: Optional[Sequence[float]] = None,
    *,
    preset: str = "balanced",
    params: Optional[Dict[str, Any]] = None,
    deblur: bool = True,
    seed: int = 0,
    threads: Optional[int] = None,
    progress: Optional[Callable[[Dict[str, Any]], None]] = None,
) -> Result:
    """Merges a bracket into HDR radiance, as ``sharphdr merge`` does.

    frames: paths (JPEG, PNG, TIFF; 8 or 16 bit) or NumPy arrays (uint8 or uint16, H x W or
        H x W x 3, C-contiguous, all one shape), in any order.
    times: exposure times in seconds, one per frame in the order of ``frames``; required for
        arrays, read from EXIF for paths when omitted.
    preset: "fast", "balanced" (the default, the command line's) or "best".
    params: overrides on top of the preset, as the sections of a parameter file:
        {"stages": {"align": False}, "deblur": {"kernel_size": 21}, ...}
        (see :func:`preset_params` for every key; an unknown key is a ParameterError).
    deblur: run the joint deblurring (the default); False keeps the classic merge (about
        20x faster).
    seed: seed of every random choice (sets response.seed and deblur.seed).
    threads: worker threads (default: all cores); results do not depend on it.
    progress: called on the calling thread with a dict per event: {"event": "start",
        "stage", "total"}, {"event": "advance", "stage", "done"}, {"event": "finish",
        "stage", "ms"} or {"event": "warning", "message"}; an exception it raises stops the
        merge and propagates.
    """
    if isinstance(frames, (str, bytes, os.PathLike, np.ndarray)):
        raise ParameterError("frames: expected a list of paths or of arrays, one per frame")
    frames = list(frames)
    if times is not None:
        try:
            times = [float(t) for t in times]
        except (TypeError, ValueError):
            raise ParameterError(f"times {times!r}: expected numbers (seconds)") from None
    if threads is not None and (not isinstance(threads, int) or threads < 1):
        raise ParameterError(f"threads {threads!r}: expected an integer >= 1")
    settings = _settings(preset, params, deblur, seed)
    radiance, response, kernels, report = _sharphdr.merge(
        frames, times, settings, threads, progress
    )
    rep = json.loads(report)
    return Result(
        radiance=radiance,
        response=response,
        kernels=list(kernels),
        alignment=rep["alignment"],
        report=rep,
    )


def read_bracket(paths: Sequence[PathLike], times: Optional[Sequence[float]] = None) -> List[Frame]:
    """Reads a bracket's files as ``sharphdr merge`` does (the same checks and messages),
    sorted short to long exposure. ``times`` (seconds, in the order of ``paths``) override
    EXIF. ``merge([f.pixels for f in fs], [f.time for f in fs])`` merges what was read."""
    if isinstance(paths, (str, bytes, os.PathLike)):
        raise ParameterError("paths: expected a list of paths, one per frame")
    out = []
    for d in _sharphdr.read_bracket(list(paths), None if times is None else [float(t) for t in times]):
        d["exif"] = None if d["exif"] is None else json.loads(d["exif"])
        out.append(Frame(**d))
    return out


def write_exr(
    path: PathLike, radiance: np.ndarray, *, float32: bool = False, compression: str = "none"
) -> None:
    """Writes radiance (float32 H x W x 3 or H x W, C-contiguous) atomically: .exr (half by
    default, as ``sharphdr merge``; ``float32=True`` for 32-bit; compression "none", "rle",
    "zip" or "piz", all lossless), .hdr or .pfm by the extension."""
    _sharphdr.write_exr(os.fspath(path), radiance, float32, compression)


def read_radiance(path: PathLike) -> np.ndarray:
    """Reads an HDR image (.exr, .hdr, .pfm) as float32 H x W x 3 (H x W for grey)."""
    return _sharphdr.read_radiance(os.fspath(path))


def score(
    result: Union[Result, np.ndarray, PathLike],
    truth: Union[np.ndarray, PathLike],
    *,
    margin: Optional[int] = None,
    truth_json: Optional[PathLike] = None,
) -> Dict[str, Any]:
    """Scores a result against ground truth, as ``sharphdr score``: a dict with psnr_mu (dB),
    ssim_mu, log2_rmse (stops), highlight_holes, detail_ratio, shift, scale_log2, valid_frac.

    result: a :class:`Result`, a float32 array or an HDR file; truth: an array or a file of
    the same size. margin: crop in pixels (default max(40, 5 % of the shorter side));
    truth_json: a simulated bracket's truth.json (scores only the range it could measure).
    """
    if isinstance(result, Result):
        result = result.radiance
    if isinstance(result, os.PathLike):
        result = os.fspath(result)
    if isinstance(truth, os.PathLike):
        truth = os.fspath(truth)
    tj = None if truth_json is None else os.fspath(truth_json)
    return json.loads(_sharphdr.score(result, truth, margin, tj))


def simulate(
    truth: Union[np.ndarray, PathLike],
    *,
    frames: int = 5,
    stops: float = 1.0,
    curve: str = "srgb",
    shake: Optional[Sequence[float]] = None,
    motion: Sequence[float] = (8.0, 0.5),
    noise: bool = True,
    seed: int = 0,
    max_side: Optional[int] = None,
    threads: Optional[int] = None,
) -> Simulation:
    """Renders a synthetic hand-held bracket from ground-truth radiance, as ``sharphdr
    simulate`` (in memory; no files written).

    truth: float32 H x W x 3 radiance or an HDR file. frames: 2..=32, exposure times
    2^(-9 + i * stops) s. curve: "srgb", "gamma:G" or a response .csv. shake: camera-shake
    extents in pixels, one per frame (0 for no blur; default none). motion: the largest
    random (shift px per axis, rotation degrees); the reference (middle) frame never moves.
    noise: Poisson-Gaussian sensor noise. seed: of the motion, noise and shake. max_side:
    downscale so that the longer side is at most this many pixels.
    """
    if isinstance(truth, os.PathLike):
        truth = os.fspath(truth)
    m = tuple(float(v) for v in motion)
    if len(m) != 2:
        raise ParameterError(f"motion {motion!r}: expected (shift_px, theta_deg)")
    fr, times, gt, info = _sharphdr.simulate(
        truth,
        frames,
        float(stops),
        curve,
        None if shake is None else [float(v) for v in shake],
        m,
        bool(noise),
        seed,
        max_side,
        threads,
    )
    return Simulation(frames=list(fr), times=list(times), truth=gt, info=json.loads(info))
