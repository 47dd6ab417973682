"""The Python package against the command line on the shipped sample, arrays against paths,
and every error class where it belongs. Run by scripts/test.sh (the README's test command).

The command line's binary: $SHARPHDR_CLI, else target/release/sharphdr, else
target/debug/sharphdr (the tests comparing with it skip, or fail under
SHARPHDR_REQUIRE_DATA=1, where none is built)."""

import os
import signal
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest

import sharphdr

ROOT = Path(__file__).resolve().parents[2]
SAMPLE = ROOT / "samples" / "stilllife"
PATHS = [str(SAMPLE / f"frame{i}.png") for i in range(5)]
TIMES_TEXT = (SAMPLE / "times.txt").read_text().strip()
TIMES = [1 / float(t.split("/")[1]) for t in TIMES_TEXT.split(",")]


def cli():
    for c in [os.environ.get("SHARPHDR_CLI"), ROOT / "target/release/sharphdr", ROOT / "target/debug/sharphdr"]:
        if c and Path(c).is_file():
            return str(c)
    if os.environ.get("SHARPHDR_REQUIRE_DATA") == "1":
        pytest.fail("no sharphdr binary (set SHARPHDR_CLI or build it)")
    pytest.skip("no sharphdr binary (set SHARPHDR_CLI or build it)")


def cli_merge(tmp_path, *flags):
    out = tmp_path / "cli.exr"
    report = tmp_path / "cli.json"
    subprocess.run(
        [cli(), "merge", *PATHS, "--times", TIMES_TEXT, "-o", str(out), "--report", str(report), "--quiet", *flags],
        check=True,
    )
    import json

    return out, json.loads(report.read_text())


@pytest.mark.parametrize(
    "kwargs,flags",
    [
        ({"deblur": False}, ["--no-deblur"]),
        ({"preset": "fast", "seed": 3}, ["--preset", "fast", "--seed", "3"]),
    ],
    ids=["classic", "deblur-fast"],
)
def test_merge_on_paths_equals_the_cli_bit_for_bit(tmp_path, kwargs, flags):
    exr32, report = cli_merge(tmp_path, "--float", *flags)
    r = sharphdr.merge(PATHS, TIMES, **kwargs)
    assert r.radiance.dtype == np.float32 and r.radiance.shape == (423, 620, 3)
    assert r.radiance.flags.owndata or r.radiance.base is not None
    cli_rad = sharphdr.read_radiance(exr32)
    # float32 EXR: the same bits
    assert np.array_equal(r.radiance.view(np.uint32), cli_rad.view(np.uint32))
    # the default half EXR: the radiance rounded to half
    exr16 = tmp_path / "half.exr"
    subprocess.run(
        [cli(), "merge", *PATHS, "--times", TIMES_TEXT, "-o", str(exr16), "--quiet", *flags], check=True
    )
    half = sharphdr.read_radiance(exr16)
    assert np.array_equal(half, r.radiance.astype(np.float16).astype(np.float32))
    # the report: the same frames, alignment, checks and deblurring outcome
    for key in ["reference", "frames", "alignment", "alignment_checks", "warnings"]:
        assert r.report[key] == report[key], key
    assert r.alignment == report["alignment"]
    if report["deblur"] is not None:
        for key in ["method", "kernel_size", "rejected", "kernel_centroids", "low_frequency_change_stops"]:
            assert r.report["deblur"][key] == report["deblur"][key], key
        assert len(r.kernels) == 5 and all(k.shape == (31, 31) for k in r.kernels)
        assert all(abs(float(k.sum()) - 1) < 1e-4 for k in r.kernels)
    else:
        assert r.report["deblur"] is None and r.kernels == []
    assert r.report["output"] is None and r.report["milliseconds"]["total"] > 0
    # the response: as the CLI's CSV (linear exposure per code; green at 128 = 1)
    assert r.response.shape == (256, 3) and r.response[128, 1] == 1.0
    assert np.all(np.diff(r.response, axis=0) >= 0)


def test_write_exr_writes_what_the_cli_writes(tmp_path):
    exr, _ = cli_merge(tmp_path, "--no-deblur")
    r = sharphdr.merge(PATHS, TIMES, deblur=False)
    ours = tmp_path / "ours.exr"
    sharphdr.write_exr(ours, r.radiance)
    assert np.array_equal(sharphdr.read_radiance(ours), sharphdr.read_radiance(exr))
    f32 = tmp_path / "f32.exr"
    sharphdr.write_exr(str(f32), r.radiance, float32=True, compression="rle")
    assert np.array_equal(sharphdr.read_radiance(f32), r.radiance)
    with pytest.raises(sharphdr.ParameterError, match="compression"):
        sharphdr.write_exr(f32, r.radiance, compression="lzma")
    with pytest.raises(sharphdr.Error, match="expected one of .exr"):
        sharphdr.write_exr(tmp_path / "x.png", r.radiance)


def test_arrays_and_paths_give_the_same_result():
    frames = sharphdr.read_bracket(PATHS, TIMES)
    assert [f.time for f in frames] == sorted(TIMES)
    assert all(f.pixels.dtype == np.uint8 and f.pixels.shape == (423, 620, 3) for f in frames)
    assert [f.time_source for f in frames] == ["given"] * 5
    by_path = sharphdr.merge(PATHS, TIMES, deblur=False)
    # any order: the arrays reversed
    by_array = sharphdr.merge([f.pixels for f in frames][::-1], [f.time for f in frames][::-1], deblur=False)
    assert np.array_equal(by_path.radiance, by_array.radiance)
    assert np.array_equal(by_path.response, by_array.response)
    assert by_path.alignment == by_array.alignment
    # grey and 16-bit frames go through too
    grey = [np.ascontiguousarray(f.pixels[:, :, 1]) for f in frames]
    g = sharphdr.merge(grey, [f.time for f in frames], deblur=False, threads=1)
    assert g.radiance.shape == (423, 620) and g.response.shape == (256, 1)
    wide = [f.pixels.astype(np.uint16) * 257 for f in frames]
    w16 = sharphdr.merge(wide, [f.time for f in frames], deblur=False)
    assert w16.radiance.shape == (423, 620, 3)
    assert w16.report["frames"][0]["bit_depth"] == 16


def test_threads_do_not_change_the_result_and_the_gil_is_released():
    frames = sharphdr.read_bracket(PATHS, TIMES)
    arrays, times = [f.pixels for f in frames], [f.time for f in frames]
    ticks = []
    done = threading.Event()

    def count():
        while not done.is_set():
            ticks.append(1)
            time.sleep(0.001)

    t = threading.Thread(target=count)
    t.start()
    try:
        one = sharphdr.merge(arrays, times, deblur=False, threads=1)
    finally:
        done.set()
        t.join()
    # the counting thread ran while the merge worked (with the GIL held it could not)
    assert len(ticks) > 20, len(ticks)
    two = sharphdr.merge(arrays, times, deblur=False, threads=2)
    assert np.array_equal(one.radiance, two.radiance)


def test_progress_events_and_an_exception_from_the_callback():
    events = []
    sharphdr.merge(PATHS, TIMES, deblur=False, progress=events.append)
    stages = [e["stage"] for e in events if e["event"] == "finish"]
    assert "merge" in stages and "response" in stages, events
    assert all(e["ms"] >= 0 for e in events if e["event"] == "finish")

    class Stop(Exception):
        pass

    def stop(e):
        raise Stop()

    with pytest.raises(Stop):
        sharphdr.merge(PATHS, TIMES, deblur=False, progress=stop)


def test_ctrl_c_cancels_the_merge():
    seen = []

    def interrupt(e):
        seen.append(e)
        # a Ctrl-C as the deblurring starts: the merge stops within one iteration
        if e["event"] == "start" and e["stage"] == "deblur":
            os.kill(os.getpid(), signal.SIGINT)

    t0 = time.monotonic()
    with pytest.raises(KeyboardInterrupt):
        sharphdr.merge(PATHS, TIMES, progress=interrupt)
    assert any(e.get("stage") == "deblur" for e in seen)
    assert not any(e["event"] == "finish" and e["stage"] == "deblur" for e in seen)
    # far less than the deblurring itself (about 20 s here)
    assert time.monotonic() - t0 < 15


def test_input_errors():
    with pytest.raises(sharphdr.InputError, match="missing.png"):
        sharphdr.merge([PATHS[0], str(SAMPLE / "missing.png")], TIMES[:2])
    # PNGs carry no exposure time: the library's message, naming the file
    with pytest.raises(sharphdr.InputError, match="frame0.png"):
        sharphdr.merge(PATHS)
    with pytest.raises(sharphdr.InputError):
        sharphdr.read_bracket([PATHS[0], str(SAMPLE / "README.md")], TIMES[:2])
    # equal exposure times: not a bracket
    f = sharphdr.read_bracket(PATHS[:2], TIMES[:2])
    with pytest.raises(sharphdr.InputError, match="exposure"):
        sharphdr.merge([f[0].pixels, f[1].pixels], [0.01, 0.01])
    assert issubclass(sharphdr.InputError, sharphdr.Error)


def test_parameter_errors_and_bad_arrays_never_crash():
    frames = sharphdr.read_bracket(PATHS[:3], TIMES[:3])
    a = [f.pixels for f in frames]
    t = [f.time for f in frames]
    P = sharphdr.ParameterError
    assert issubclass(P, sharphdr.Error)
    cases = [
        (dict(frames=a, times=None), "times: required"),
        (dict(frames=a, times=t[:2]), "2 exposure time"),
        (dict(frames=[x.astype(np.float64) for x in a], times=t), "dtype float64"),
        (dict(frames=[x.astype(np.int16) for x in a], times=t), "uint8 or uint16"),
        (dict(frames=[np.zeros((4, 5, 4), np.uint8)] * 3, times=t), r"shape \[4, 5, 4\]"),
        (dict(frames=[x[:, ::2] for x in a], times=t), "C-contiguous"),
        (dict(frames=[x.transpose(1, 0, 2) for x in a], times=t), "C-contiguous"),
        (dict(frames=[a[0], a[1][:-1], a[2]], times=t), "one shape"),
        (dict(frames=[a[0], a[1].astype(np.uint16), a[2]], times=t), "one shape"),
        (dict(frames=[a[0], PATHS[1], a[2]], times=t), "not a mixture"),
        (dict(frames=[a[0]], times=t[:1]), "at least 2"),
        (dict(frames="frame0.png"), "a list"),
        (dict(frames=[1, 2]), "expected a path"),
        (dict(frames=a, times=t, preset="slow"), "preset"),
        (dict(frames=a, times=t, params={"deblur": {"kernel_sise": 3}}), "kernel_sise"),
        (dict(frames=a, times=t, params={"colour": {}}), "unknown key 'colour'"),
        (dict(frames=a, times=t, params={"deblur": {"kernel_size": 30}}), "kernel size 30"),
        (dict(frames=a, times=t, params={"response": {"samples": "many"}}), "response"),
        (dict(frames=a, times=t, params=[1]), "a dict"),
        (dict(frames=a, times=t, threads=0), "threads"),
        (dict(frames=a, times=t, seed=-1), "seed"),
        (dict(frames=[np.ascontiguousarray(x[:24, :24]) for x in a], times=t), "kernel_size 31"),
    ]
    for kw, msg in cases:
        with pytest.raises(P, match=msg):
            sharphdr.merge(**kw)
    rad = sharphdr.merge(a, t, deblur=False).radiance
    with pytest.raises(P, match="float32"):
        sharphdr.write_exr("/tmp/never.exr", rad.astype(np.float64))
    with pytest.raises(P, match="C-contiguous"):
        sharphdr.write_exr("/tmp/never.exr", rad[::2])
    with pytest.raises(P, match="same size"):
        sharphdr.score(rad, rad[:-1].copy())
    with pytest.raises(P, match="frames = 1"):
        sharphdr.simulate(rad, frames=1)


def test_simulate_merge_and_score_end_to_end(tmp_path):
    # a smooth scene over three decades
    h, w = 96, 128
    x = np.linspace(-1.5, 1.5, w, dtype=np.float32)
    y = np.linspace(0, 1, h, dtype=np.float32)[:, None]
    lum = 10.0 ** (x[None, :] + 0.3 * np.sin(9 * y) * np.cos(7 * x[None, :]))
    truth = np.ascontiguousarray(np.stack([0.9 * lum, lum, 0.8 * lum], axis=-1).astype(np.float32))
    sim = sharphdr.simulate(truth, frames=3, stops=2.0, motion=(0, 0), seed=1)
    assert len(sim.frames) == 3 and sim.frames[0].shape == (h, w, 3)
    assert sim.times == sorted(sim.times) and sim.info["reference"] == 1
    r = sharphdr.merge(sim.frames, sim.times, deblur=False, params={"stages": {"align": False}})
    s = sharphdr.score(r, sim.truth, margin=8)
    assert s["log2_rmse"] < 0.5, s
    assert sharphdr.score(sim.truth, sim.truth, margin=8)["psnr_mu"] >= 100
    # the same through files
    p = tmp_path / "gt.exr"
    sharphdr.write_exr(p, sim.truth, float32=True)
    assert sharphdr.score(r.radiance, p, margin=8) == s
