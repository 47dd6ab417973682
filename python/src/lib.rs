//! `sharphdr._sharphdr`: the extension module behind the Python package `sharphdr`
//! (`python/sharphdr/__init__.py` wraps it into the documented API; the types are in
//! `__init__.pyi`). Thin: arrays in and out, the library's errors as Python exceptions, the
//! work run with the GIL released.
//!
//! Every long call runs on a worker thread while the calling thread, without the GIL, waits
//! for its progress events: it hands each to the Python callback and, every 50 ms, lets
//! Python check for signals; Ctrl-C (or an exception from the callback) cancels the work
//! through the library's [`Cancel`], which lands within one deblur iteration.
use numpy::{PyArray1, PyArrayDyn, PyArrayMethods, PyUntypedArray, PyUntypedArrayMethods};
use pyo3::create_exception;
use pyo3::exceptions::{PyException, PyKeyboardInterrupt};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use rayon::prelude::*;
use sharphdr::image::{CodeData, Codes};
use sharphdr::pipeline::{AlignRequest, Params};
use sharphdr::progress::{Cancel, Event};
use sharphdr::{io, Bracket, Frame, Image, Plane, Seconds};
use std::path::PathBuf;
use std::time::{Duration, Instant};

create_exception!(
    sharphdr,
    Error,
    PyException,
    "Every error sharphdr raises (the library's message as its text)."
);
create_exception!(
    sharphdr,
    InputError,
    Error,
    "Bad input data: an unreadable or unsupported file, frames that do not form a bracket, \
     a missing exposure time, a numerical failure (the command line's exit 1)."
);
create_exception!(
    sharphdr,
    ParameterError,
    Error,
    "A bad argument: an unknown preset or parameter, a value out of range, arrays of the \
     wrong dtype, shape or layout (the command line's usage error, exit 2)."
);

/// The command line's default `--max-memory` (4 GiB), so that a merge here takes the same
/// strategy as `sharphdr merge` does by default.
const MAX_MEMORY: u64 = 4 << 30;

/// The library's error as the matching Python exception.
fn py_err(e: sharphdr::Error) -> PyErr {
    match e {
        sharphdr::Error::Cancelled => PyKeyboardInterrupt::new_err(e.to_string()),
        e if e.is_usage() => ParameterError::new_err(e.to_string()),
        e => InputError::new_err(e.to_string()),
    }
}

fn param_err(msg: impl Into<String>) -> PyErr {
    ParameterError::new_err(msg.into())
}

/// A progress event as the dict the callback receives.
fn event_dict<'py>(py: Python<'py>, e: &Event) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    match e {
        Event::Start { stage, total } => {
            d.set_item("event", "start")?;
            d.set_item("stage", stage.name())?;
            d.set_item("total", *total)?;
        }
        Event::Advance { stage, done } => {
            d.set_item("event", "advance")?;
            d.set_item("stage", stage.name())?;
            d.set_item("done", *done)?;
        }
        Event::Finish { stage, ms } => {
            d.set_item("event", "finish")?;
            d.set_item("stage", stage.name())?;
            d.set_item("ms", *ms)?;
        }
        Event::Warning(w) => {
            d.set_item("event", "warning")?;
            d.set_item("message", w)?;
        }
    }
    Ok(d)
}

/// Runs `work` with the GIL released on a worker thread (in a pool of `threads`, or the
/// global one); see the module's comment for progress and Ctrl-C.
fn run_released<T: Send>(
    py: Python<'_>,
    threads: Option<usize>,
    progress: Option<Py<PyAny>>,
    work: impl FnOnce(&mut dyn FnMut(Event), &Cancel) -> sharphdr::Result<T> + Send,
) -> PyResult<T> {
    let pool = match threads {
        Some(0) => return Err(param_err("threads = 0: expected at least 1")),
        Some(t) => Some(
            rayon::ThreadPoolBuilder::new()
                .num_threads(t)
                .build()
                .map_err(|e| param_err(format!("threads = {t}: {e}")))?,
        ),
        None => None,
    };
    let cancel = Cancel::new();
    let (tx, rx) = std::sync::mpsc::channel::<Event>();
    let mut pending: Option<PyErr> = None;
    let pending_ref = &mut pending;
    let joined = py.allow_threads(move || {
        let pending = pending_ref;
        std::thread::scope(|s| {
            let c = cancel.clone();
            let worker = s.spawn(move || {
                let mut send = |e: Event| {
                    // the receiver outlives the worker: a failed send cannot happen
                    let _ = tx.send(e);
                };
                match &pool {
                    Some(p) => p.install(|| work(&mut send, &c)),
                    None => work(&mut send, &c),
                }
            });
            loop {
                let got = rx.recv_timeout(Duration::from_millis(50));
                let done = matches!(got, Err(std::sync::mpsc::RecvTimeoutError::Disconnected));
                Python::with_gil(|py| {
                    if pending.is_some() {
                        return;
                    }
                    let outcome = match (&got, &progress) {
                        (Ok(ev), Some(cb)) => event_dict(py, ev)
                            .and_then(|d| cb.call1(py, (d,)))
                            .and_then(|_| py.check_signals()),
                        _ => py.check_signals(),
                    };
                    if let Err(e) = outcome {
                        *pending = Some(e);
                        cancel.cancel();
                    }
                });
                if done {
                    break;
                }
            }
            worker.join()
        })
    });
    if let Some(e) = pending {
        return Err(e);
    }
    match joined {
        Ok(r) => r.map_err(py_err),
        Err(panic) => Err(pyo3::panic::PanicException::new_err(format!(
            "internal error in sharphdr: {}",
            panic
                .downcast_ref::<String>()
                .cloned()
                .or_else(|| panic.downcast_ref::<&str>().map(|s| s.to_string()))
                .unwrap_or_default()
        ))),
    }
}

/// One frame given as a NumPy array: uint8 or uint16, HxW or HxWx3, C-contiguous, as
/// interleaved codes (16-bit samples read as `v / 257`, as a 16-bit file's).
fn codes_of(i: usize, a: &Bound<'_, PyUntypedArray>) -> PyResult<Codes> {
    let what = format!("frames[{i}]");
    let shape = a.shape().to_vec();
    let (h, w, nc) = match shape[..] {
        [h, w] => (h, w, 1),
        [h, w, 3] => (h, w, 3),
        _ => {
            return Err(param_err(format!(
                "{what}: an array of shape {shape:?}; expected HxW (grey) or HxWx3 (RGB)"
            )))
        }
    };
    if h == 0 || w == 0 {
        return Err(param_err(format!("{what}: an empty array ({h}x{w})")));
    }
    if !a.is_c_contiguous() {
        return Err(param_err(format!(
            "{what}: the array is not C-contiguous (a slice or a transpose); pass \
             numpy.ascontiguousarray(frame)"
        )));
    }
    let data = if let Ok(a8) = a.downcast::<PyArrayDyn<u8>>() {
        CodeData::U8(a8.readonly().as_slice()?.to_vec())
    } else if let Ok(a16) = a.downcast::<PyArrayDyn<u16>>() {
        CodeData::U16(a16.readonly().as_slice()?.to_vec())
    } else {
        return Err(param_err(format!(
            "{what}: dtype {}; expected uint8 or uint16 (camera codes, not radiance)",
            a.dtype()
        )));
    };
    Ok(Codes::new(w, h, nc, data))
}

/// A float32 HxW or HxWx3 C-contiguous array as a planar image.
fn image_of(what: &str, obj: &Bound<'_, PyAny>) -> PyResult<Image> {
    let a = obj.downcast::<PyUntypedArray>().map_err(|_| {
        param_err(format!(
            "{what}: expected a NumPy array (float32, HxWx3) or a path"
        ))
    })?;
    let shape = a.shape().to_vec();
    let (h, w, nc) = match shape[..] {
        [h, w] => (h, w, 1),
        [h, w, 3] => (h, w, 3),
        _ => {
            return Err(param_err(format!(
                "{what}: an array of shape {shape:?}; expected HxW or HxWx3"
            )))
        }
    };
    if h == 0 || w == 0 {
        return Err(param_err(format!("{what}: an empty array ({h}x{w})")));
    }
    let f = a.downcast::<PyArrayDyn<f32>>().map_err(|_| {
        param_err(format!(
            "{what}: dtype {}; expected float32 (numpy.asarray(x, numpy.float32))",
            a.dtype()
        ))
    })?;
    if !a.is_c_contiguous() {
        return Err(param_err(format!(
            "{what}: the array is not C-contiguous; pass numpy.ascontiguousarray(x)"
        )));
    }
    let ro = f.readonly();
    let v = ro.as_slice()?;
    let planes = (0..nc)
        .map(|c| {
            let mut p = vec![0f32; w * h];
            p.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
                let src = &v[y * w * nc..(y + 1) * w * nc];
                for (x, o) in row.iter_mut().enumerate() {
                    *o = src[x * nc + c];
                }
            });
            Plane::from_vec(w, h, p)
        })
        .collect();
    Ok(Image::from_planes(planes))
}

/// A path, or an array (`image_of`).
fn image_or_path(what: &str, obj: &Bound<'_, PyAny>) -> PyResult<Image> {
    if obj.downcast::<PyUntypedArray>().is_ok() {
        return image_of(what, obj);
    }
    let p: PathBuf = obj.extract().map_err(|_| {
        param_err(format!(
            "{what}: expected a NumPy array (float32, HxWx3) or a path"
        ))
    })?;
    io::read_radiance(&p).map_err(py_err)
}

/// A planar image as an owned HxWxC float32 array (one interleaving copy, made in Rust).
fn image_array<'py>(py: Python<'py>, img: &Image) -> PyResult<Bound<'py, PyAny>> {
    let (w, h, nc) = (img.width(), img.height(), img.n_channels());
    let mut v = vec![0f32; w * h * nc];
    v.par_chunks_mut(w * nc).enumerate().for_each(|(y, row)| {
        for (c, p) in img.channels.iter().enumerate() {
            for (x, &s) in p.row(y).iter().enumerate() {
                row[x * nc + c] = s;
            }
        }
    });
    let shape: Vec<usize> = if nc == 1 { vec![h, w] } else { vec![h, w, nc] };
    Ok(PyArray1::from_vec(py, v).reshape(shape)?.into_any())
}

/// A frame's codes as an owned uint8 or uint16 array, HxW or HxWx3.
fn codes_array<'py>(py: Python<'py>, codes: &Codes) -> PyResult<Bound<'py, PyAny>> {
    let (w, h, nc) = (codes.width(), codes.height(), codes.n_channels());
    let shape: Vec<usize> = if nc == 1 { vec![h, w] } else { vec![h, w, nc] };
    Ok(match codes.data() {
        CodeData::U8(v) => PyArray1::from_slice(py, v).reshape(shape)?.into_any(),
        CodeData::U16(v) => PyArray1::from_slice(py, v).reshape(shape)?.into_any(),
    })
}

/// The parameters of a preset, as JSON: `{"stages": {"align", "deblur"}, "align": ...,
/// "response": ..., "deblur": ...}` (the sections and keys of the command line's parameter
/// files).
#[pyfunction]
fn preset_params(preset: &str) -> PyResult<String> {
    let p = sharphdr::Preset::from_name(preset).ok_or_else(|| {
        param_err(format!(
            "preset {preset:?}: expected one of fast, balanced, best"
        ))
    })?;
    let lib = p.params();
    let v = serde_json::json!({
        "stages": {"align": !lib.no_align, "deblur": lib.deblur.is_some()},
        "align": lib.align,
        "response": lib.response,
        "deblur": lib.deblur.unwrap_or_default(),
    });
    Ok(v.to_string())
}

/// One section of the settings JSON as the library's parameter struct.
fn section<T: serde::de::DeserializeOwned>(v: &serde_json::Value, key: &str) -> PyResult<T> {
    serde_json::from_value(v.get(key).cloned().unwrap_or(serde_json::Value::Null))
        .map_err(|e| param_err(format!("params[{key:?}]: {e}")))
}

/// Merges a bracket; see `sharphdr.merge`. `settings` is the JSON of `preset_params` with
/// the caller's overrides applied. Returns (radiance, response, kernels, report JSON).
#[allow(clippy::type_complexity)]
#[pyfunction]
#[pyo3(signature = (frames, times, settings, threads=None, progress=None))]
fn merge<'py>(
    py: Python<'py>,
    frames: Vec<Bound<'py, PyAny>>,
    times: Option<Vec<f64>>,
    settings: &str,
    threads: Option<usize>,
    progress: Option<Py<PyAny>>,
) -> PyResult<(
    Bound<'py, PyAny>,
    Bound<'py, PyAny>,
    Vec<Bound<'py, PyAny>>,
    String,
)> {
    let t_start = Instant::now();
    let s: serde_json::Value =
        serde_json::from_str(settings).map_err(|e| param_err(format!("params: {e}")))?;
    let stages = s.get("stages");
    let flag = |k: &str| stages.and_then(|st| st.get(k)).and_then(|b| b.as_bool());
    let (Some(align_on), Some(deblur_on)) = (flag("align"), flag("deblur")) else {
        return Err(param_err(
            "params[\"stages\"]: expected {\"align\": bool, \"deblur\": bool}",
        ));
    };
    let align: sharphdr::AlignParams = section(&s, "align")?;
    let response: sharphdr::ResponseParams = section(&s, "response")?;
    let deblur_params: sharphdr::deblur::DeblurParams = section(&s, "deblur")?;
    deblur_params
        .validate()
        .map_err(|e| param_err(format!("deblur parameters: {e}")))?;
    if frames.len() < 2 {
        return Err(param_err(format!(
            "{} frame(s); a bracket needs at least 2",
            frames.len()
        )));
    }
    if let Some(t) = &times {
        if t.len() != frames.len() {
            return Err(param_err(format!(
                "{} exposure time(s) for {} frame(s); give one per frame, in order",
                t.len(),
                frames.len()
            )));
        }
    }
    let arrays: Vec<Option<Bound<'py, PyUntypedArray>>> = frames
        .iter()
        .map(|f| f.downcast::<PyUntypedArray>().ok().cloned())
        .collect();
    let n_arrays = arrays.iter().filter(|a| a.is_some()).count();
    enum Input {
        Paths(Vec<PathBuf>, Option<Vec<Seconds>>),
        Bracket(Bracket),
    }
    let input = if n_arrays == 0 {
        let paths = frames
            .iter()
            .enumerate()
            .map(|(i, f)| {
                f.extract::<PathBuf>().map_err(|_| {
                    param_err(format!(
                        "frames[{i}]: expected a path (str or os.PathLike) or a NumPy array"
                    ))
                })
            })
            .collect::<PyResult<Vec<_>>>()?;
        Input::Paths(paths, times.map(|t| t.into_iter().map(Seconds).collect()))
    } else if n_arrays == frames.len() {
        let Some(times) = times else {
            return Err(param_err(
                "times: required for frames given as arrays (seconds, one per frame)",
            ));
        };
        let codes = arrays
            .iter()
            .enumerate()
            .map(|(i, a)| codes_of(i, a.as_ref().expect("all arrays")))
            .collect::<PyResult<Vec<_>>>()?;
        let first = &codes[0];
        for (i, c) in codes.iter().enumerate().skip(1) {
            let dims = |c: &Codes| (c.height(), c.width(), c.n_channels(), c.bits());
            if dims(c) != dims(first) {
                return Err(param_err(format!(
                    "frames[{i}] is {}x{}x{} uint{} but frames[0] is {}x{}x{} uint{}; expected \
                     one shape and dtype for every frame",
                    c.height(),
                    c.width(),
                    c.n_channels(),
                    c.bits(),
                    first.height(),
                    first.width(),
                    first.n_channels(),
                    first.bits()
                )));
            }
        }
        let fr = codes
            .into_iter()
            .zip(times)
            .enumerate()
            .map(|(i, (c, t))| Frame::from_codes(format!("frames[{i}]"), i, c, Seconds(t)))
            .collect();
        Input::Bracket(Bracket::new(fr).map_err(py_err)?)
    } else {
        return Err(param_err(
            "frames: give every frame as a path or every frame as an array, not a mixture",
        ));
    };

    let work = move |progress: &mut dyn FnMut(Event),
                     cancel: &Cancel|
          -> sharphdr::Result<(Image, sharphdr::Reconstruction, String)> {
        let mut milliseconds = serde_json::Map::new();
        let (bracket, alignment, checks, reference, early_align_ms) = match input {
            Input::Paths(paths, times) => {
                // as `sharphdr merge` loads: the motions estimated while the frames decode
                let request = align_on.then(|| AlignRequest {
                    params: align.clone(),
                    reference: None,
                });
                let loaded = sharphdr::pipeline::load_and_align(
                    &paths,
                    times.as_deref(),
                    &io::Limits::default(),
                    Some(MAX_MEMORY),
                    deblur_on,
                    request.as_ref(),
                    cancel,
                )?;
                milliseconds.insert("decode".into(), loaded.decode_ms.into());
                let reference = loaded.alignment.is_some().then_some(loaded.reference);
                (
                    loaded.bracket,
                    loaded.alignment,
                    loaded.checks,
                    reference,
                    loaded.align_ms,
                )
            }
            Input::Bracket(b) => (b, None, None, None, 0.0),
        };
        let side = bracket.width().min(bracket.height());
        if deblur_on && deblur_params.kernel_size >= side {
            return Err(sharphdr::Error::InvalidParameter(format!(
                "deblur.kernel_size {} is not smaller than the image ({}x{}); give a smaller \
                 odd size or deblur=False",
                deblur_params.kernel_size,
                bracket.width(),
                bracket.height()
            )));
        }
        let frames_info = sharphdr::report::frames(&bracket);
        let params = Params {
            reference,
            no_align: !align_on,
            alignment_in: alignment,
            alignment_checks: checks,
            response_in: None,
            deblur: deblur_on.then_some(deblur_params),
            kernels_in: None,
            align,
            response,
            max_memory: Some(MAX_MEMORY),
        };
        let mut rec = sharphdr::pipeline::reconstruct_with(bracket, &params, progress, cancel)?;
        if let Some(t) = rec.timings.iter_mut().find(|t| t.0 == "align") {
            t.1 += early_align_ms;
        }
        for (k, v) in &rec.timings {
            milliseconds.insert((*k).into(), (*v).into());
        }
        milliseconds.insert(
            "total".into(),
            (t_start.elapsed().as_secs_f64() * 1e3).into(),
        );
        let report = sharphdr::report::report(
            frames_info,
            &rec,
            &params,
            sharphdr::report::Context {
                milliseconds,
                ..Default::default()
            },
        );
        // the radiance and response as the arrays' layouts, still without the GIL
        let radiance = std::mem::replace(&mut rec.radiance, Image::new(1, 1, 1));
        Ok((radiance, rec, report.to_string()))
    };
    let (radiance, rec, report) = run_released(py, threads, progress, work)?;
    let radiance = image_array(py, &radiance)?;
    let nc = rec.response.n_channels();
    let response: Vec<f32> = (0..256)
        .flat_map(|z| {
            let g = &rec.response.g;
            (0..nc).map(move |c| g[c][z].exp() as f32)
        })
        .collect();
    let response = PyArray1::from_vec(py, response)
        .reshape([256, nc])?
        .into_any();
    let kernels = rec
        .kernels
        .iter()
        .map(|k| {
            Ok(PyArray1::from_slice(py, k.data())
                .reshape([k.size(), k.size()])?
                .into_any())
        })
        .collect::<PyResult<Vec<_>>>()?;
    Ok((radiance, response, kernels, report))
}

/// Reads a bracket's files (EXIF exposure times unless `times` are given), sorted short to
/// long; see `sharphdr.read_bracket`. One dict per frame.
#[pyfunction]
#[pyo3(signature = (paths, times=None))]
fn read_bracket<'py>(
    py: Python<'py>,
    paths: Vec<PathBuf>,
    times: Option<Vec<f64>>,
) -> PyResult<Vec<Bound<'py, PyDict>>> {
    let times: Option<Vec<Seconds>> = times.map(|t| t.into_iter().map(Seconds).collect());
    let bracket = run_released(py, None, None, |_, _| {
        io::load_bracket(&paths, times.as_deref())
    })?;
    bracket
        .frames()
        .iter()
        .map(|f| {
            let d = PyDict::new(py);
            d.set_item("path", f.path.display().to_string())?;
            d.set_item("index", f.index)?;
            d.set_item("pixels", codes_array(py, &f.codes)?)?;
            d.set_item("time", f.time.0)?;
            d.set_item("exposure", f.exposure)?;
            d.set_item(
                "time_source",
                serde_json::to_value(f.time_source)
                    .ok()
                    .and_then(|v| v.as_str().map(str::to_string)),
            )?;
            d.set_item("bit_depth", f.bit_depth)?;
            d.set_item(
                "exif",
                f.exif.as_ref().and_then(|e| serde_json::to_string(e).ok()),
            )?;
            Ok(d)
        })
        .collect()
}

/// Writes radiance as .exr (half, or float32), .hdr or .pfm, atomically; see
/// `sharphdr.write_exr`.
#[pyfunction]
#[pyo3(signature = (path, radiance, float32=false, compression="none"))]
fn write_exr(
    py: Python<'_>,
    path: PathBuf,
    radiance: &Bound<'_, PyAny>,
    float32: bool,
    compression: &str,
) -> PyResult<()> {
    let compression = match compression {
        "none" => io::ExrCompression::None,
        "rle" => io::ExrCompression::Rle,
        "zip" => io::ExrCompression::Zip,
        "piz" => io::ExrCompression::Piz,
        other => {
            return Err(param_err(format!(
                "compression {other:?}: expected none, rle, zip or piz"
            )))
        }
    };
    let img = image_of("radiance", radiance)?;
    let opts = io::WriteOptions {
        float32,
        compression,
        attributes: vec![(
            "software".to_string(),
            format!("sharphdr {}", env!("CARGO_PKG_VERSION")),
        )],
    };
    run_released(py, None, None, |_, cancel| {
        io::write::write_radiance_cancellable(&path, &img, &opts, cancel)
    })
}

/// Reads an HDR image (.exr, .hdr, .pfm) as a float32 HxWx3 (or HxW) array.
#[pyfunction]
fn read_radiance<'py>(py: Python<'py>, path: PathBuf) -> PyResult<Bound<'py, PyAny>> {
    let img = run_released(py, None, None, |_, _| io::read_radiance(&path))?;
    image_array(py, &img)
}

/// Scores a result against the ground truth; see `sharphdr.score`. Returns the JSON of the
/// scores (`sharphdr score`'s keys).
#[pyfunction]
#[pyo3(signature = (result, truth, margin=None, truth_json=None))]
fn score(
    py: Python<'_>,
    result: &Bound<'_, PyAny>,
    truth: &Bound<'_, PyAny>,
    margin: Option<usize>,
    truth_json: Option<PathBuf>,
) -> PyResult<String> {
    let r = image_or_path("result", result)?;
    let g = image_or_path("truth", truth)?;
    if (r.width(), r.height()) != (g.width(), g.height()) {
        return Err(param_err(format!(
            "result is {}x{} but truth is {}x{}; expected the same size",
            r.width(),
            r.height(),
            g.width(),
            g.height()
        )));
    }
    for (what, img) in [("result", &r), ("truth", &g)] {
        if let Some(nf) = sharphdr::tonemap::find_nonfinite(img) {
            return Err(InputError::new_err(format!(
                "{what}: {nf}; expected finite radiance"
            )));
        }
    }
    run_released(py, None, None, |_, _| {
        let lum_range = match &truth_json {
            Some(p) => Some(sharphdr::score::measurable_range(
                &sharphdr::synth::Truth::read(p)?,
            )),
            None => None,
        };
        let params = sharphdr::score::ScoreParams {
            margin,
            lum_range,
            ..Default::default()
        };
        let s = sharphdr::score::score(&r, &g, &params)?;
        Ok(serde_json::to_string(&s).expect("scores serialise"))
    })
}

/// Renders a synthetic hand-held bracket; see `sharphdr.simulate`. Returns (frames as uint8
/// arrays, times, ground truth as a float32 array, truth JSON).
#[allow(clippy::too_many_arguments, clippy::type_complexity)]
#[pyfunction]
#[pyo3(signature = (truth, frames=5, stops=1.0, curve="srgb", shake=None, motion=(8.0, 0.5), noise=true, seed=0, max_side=None, threads=None))]
fn simulate<'py>(
    py: Python<'py>,
    truth: &Bound<'py, PyAny>,
    frames: usize,
    stops: f64,
    curve: &str,
    shake: Option<Vec<f64>>,
    motion: (f64, f64),
    noise: bool,
    seed: u64,
    max_side: Option<usize>,
    threads: Option<usize>,
) -> PyResult<(Vec<Bound<'py, PyAny>>, Vec<f64>, Bound<'py, PyAny>, String)> {
    use sharphdr::synth::{self, Curve, SimParams};
    let gt = image_or_path("truth", truth)?;
    let lower = curve.to_ascii_lowercase();
    let curve = if lower == "srgb" {
        Curve::srgb()
    } else if let Some(g) = lower.strip_prefix("gamma:") {
        let g: f64 = g
            .parse()
            .map_err(|_| param_err(format!("curve {curve:?}: expected gamma:G, G a number")))?;
        Curve::gamma(g).map_err(py_err)?
    } else if lower.ends_with(".csv") {
        Curve::from_csv(std::path::Path::new(curve)).map_err(py_err)?
    } else {
        return Err(param_err(format!(
            "curve {curve:?}: expected srgb, gamma:G or a response .csv"
        )));
    };
    let kernels = match &shake {
        Some(l) if l.len() != frames => {
            return Err(param_err(format!(
                "shake has {} extents for {frames} frames; expected one per frame",
                l.len()
            )))
        }
        Some(l) if l.iter().any(|&v| !(0.0..=200.0).contains(&v)) => {
            return Err(param_err("shake: extents must be in 0..=200 px"))
        }
        Some(l) => synth::shake_kernels(l, seed),
        None => Vec::new(),
    };
    let params = SimParams {
        frames,
        stops,
        curve,
        kernels,
        max_shift_px: motion.0,
        max_theta_deg: motion.1,
        motion: None,
        noise,
        seed,
        max_side,
    };
    let sim = run_released(py, threads, None, |_, _| synth::simulate(&gt, &params))?;
    let out = sim
        .frames
        .iter()
        .map(|f| {
            Ok(PyArray1::from_slice(py, &f.rgb)
                .reshape([sim.height, sim.width, 3])?
                .into_any())
        })
        .collect::<PyResult<Vec<_>>>()?;
    let truth_json = serde_json::to_string(&sim.truth).expect("the truth serialises");
    Ok((
        out,
        sim.times.clone(),
        image_array(py, &sim.gt)?,
        truth_json,
    ))
}

#[pymodule]
fn _sharphdr(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    m.add("Error", py.get_type::<Error>())?;
    m.add("InputError", py.get_type::<InputError>())?;
    m.add("ParameterError", py.get_type::<ParameterError>())?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add_function(wrap_pyfunction!(preset_params, m)?)?;
    m.add_function(wrap_pyfunction!(merge, m)?)?;
    m.add_function(wrap_pyfunction!(read_bracket, m)?)?;
    m.add_function(wrap_pyfunction!(write_exr, m)?)?;
    m.add_function(wrap_pyfunction!(read_radiance, m)?)?;
    m.add_function(wrap_pyfunction!(score, m)?)?;
    m.add_function(wrap_pyfunction!(simulate, m)?)?;
    Ok(())
}
