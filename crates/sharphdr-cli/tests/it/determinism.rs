//! Determinism (issue 5, item 4): the same inputs, parameters and seed give bit-identical
//! outputs with `--threads 1` and `--threads 2`, and on a repeated run: the HDR image, the
//! preview, the response CSV, the parameter file and the JSON report (less its timings), for
//! the classic merge and for the joint deblurring (`--method default`).

use crate::common::{bin, write_bracket};

use std::path::Path;

/// Removes every timing from a report: keys `milliseconds` (per stage) and `ms` (per deblur
/// iteration), wherever they are.
fn strip_timings(v: &mut serde_json::Value) {
    match v {
        serde_json::Value::Object(m) => {
            m.remove("milliseconds");
            m.remove("ms");
            for x in m.values_mut() {
                strip_timings(x);
            }
        }
        serde_json::Value::Array(a) => a.iter_mut().for_each(strip_timings),
        _ => {}
    }
}

/// The outputs of one run, each as bytes (text outputs with the run's folder name replaced,
/// since the report and the parameter file name their own paths).
fn run_once(
    frames: &[std::path::PathBuf],
    dir: &Path,
    threads: &str,
    extra: &[&str],
) -> Vec<(String, Vec<u8>)> {
    std::fs::create_dir_all(dir).unwrap();
    let p = |n: &str| dir.join(n).to_str().unwrap().to_string();
    let mut args: Vec<String> = vec!["merge".into()];
    args.extend(frames.iter().map(|f| f.to_str().unwrap().to_string()));
    for a in [
        "--times",
        "1/4,1,4",
        "-o",
        &p("hdr.exr"),
        "--float",
        "--preview",
        &p("preview.png"),
        "--response",
        &p("curve.csv"),
        "--report",
        &p("report.json"),
        "--seed",
        "7",
        "--threads",
        threads,
        "--quiet",
    ] {
        args.push(a.to_string());
    }
    args.extend(extra.iter().map(|s| s.to_string()));
    let o = bin().args(&args).output().unwrap();
    assert!(
        o.status.success(),
        "threads {threads}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    let here = dir.to_str().unwrap();
    let mut out = vec![];
    for name in [
        "hdr.exr",
        "preview.png",
        "curve.csv",
        "hdr.params.toml",
        "report.json",
    ] {
        let mut bytes = std::fs::read(dir.join(name)).unwrap();
        if name == "report.json" {
            let mut v: serde_json::Value = serde_json::from_slice(&bytes).unwrap();
            strip_timings(&mut v);
            bytes = v.to_string().into_bytes();
        }
        if name.ends_with(".json") || name.ends_with(".toml") {
            bytes = String::from_utf8(bytes)
                .unwrap()
                .replace(here, "RUN")
                .into_bytes();
        }
        out.push((name.to_string(), bytes));
    }
    out
}

fn check(extra: &[&str], w: u32, h: u32) {
    let d = tempfile::tempdir().unwrap();
    std::fs::create_dir_all(d.path().join("in")).unwrap();
    let frames = write_bracket(&d.path().join("in"), &[0.25, 1.0, 4.0], w, h);
    let runs: Vec<_> = [("t1", "1"), ("t2", "2"), ("t2again", "2")]
        .iter()
        .map(|(name, t)| run_once(&frames, &d.path().join(name), t, extra))
        .collect();
    for (k, what) in [(1, "--threads 1 vs --threads 2"), (2, "repeated run")] {
        for ((name, a), (_, b)) in runs[k - 1].iter().zip(&runs[k]) {
            assert!(a == b, "{extra:?}: {name} differs ({what})");
        }
    }
    // the report really holds the deblur record when deblurring ran (so it was compared)
    let report = String::from_utf8(runs[0][4].1.clone()).unwrap();
    assert_eq!(
        report.contains("\"iterations\""),
        !extra.contains(&"--no-deblur"),
        "{report}"
    );
}

#[test]
fn classic_merge_is_bit_identical_across_threads_and_runs() {
    check(&["--no-deblur"], 96, 64);
}

#[test]
fn deblur_is_bit_identical_across_threads_and_runs() {
    // small enough to run in seconds; the kernel (15 px) fits the 96x72 frames
    check(&["--method", "default", "--kernel-size", "15"], 96, 72);
}
