//! No lost work (issue 5, item 5): `merge` interrupted by SIGINT or SIGTERM exits with 128 +
//! the signal number, says so on the first stderr line, and leaves neither an output nor a
//! temporary file behind.

use crate::common::{bin, write_bracket};

use std::path::Path;
use std::process::Stdio;
use std::time::{Duration, Instant};

fn entries(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

/// Starts a merge that takes seconds (five frames, joint deblurring), sends `signal` once
/// the process has had time to install its handlers, and checks the outcome.
fn interrupted_merge(signal: &str, code: i32, name: &str) {
    let d = tempfile::tempdir().unwrap();
    let inp = d.path().join("in");
    let out = d.path().join("out");
    std::fs::create_dir_all(&inp).unwrap();
    std::fs::create_dir_all(&out).unwrap();
    let f = write_bracket(&inp, &[1.0 / 16.0, 0.25, 1.0, 4.0, 16.0], 480, 360);
    let mut args: Vec<String> = vec!["merge".into()];
    args.extend(f.iter().map(|p| p.to_str().unwrap().to_string()));
    let o = |n: &str| out.join(n).to_str().unwrap().to_string();
    args.extend([
        "--times".into(),
        "1/16,1/4,1,4,16".into(),
        "-o".into(),
        o("hdr.exr"),
        "--preview".into(),
        o("hdr.png"),
        "--response".into(),
        o("curve.csv"),
        "--report".into(),
        o("report.json"),
        "--method".into(),
        "default".into(),
        "--quiet".into(),
    ]);
    let mut child = bin()
        .args(&args)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // the handlers are installed right after argument parsing (milliseconds); 400 ms leaves
    // room for a loaded machine, and decoding + alignment alone take longer than that
    std::thread::sleep(Duration::from_millis(400));
    assert!(
        child.try_wait().unwrap().is_none(),
        "merge finished before the signal: make the bracket larger"
    );
    let t0 = Instant::now();
    let k = std::process::Command::new("kill")
        .args([signal, &child.id().to_string()])
        .status()
        .unwrap();
    assert!(k.success());
    let r = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&r.stderr);
    let first = stderr.lines().next().unwrap_or("");
    assert_eq!(r.status.code(), Some(code), "{signal}: stderr: {stderr}");
    assert_eq!(
        first,
        format!("sharphdr: interrupted by {name}; no output written"),
        "{stderr}"
    );
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert!(entries(&out).is_empty(), "left behind: {:?}", entries(&out));
    eprintln!("{signal}: stopped {:?} after the signal", t0.elapsed());
    // within a deblur run the signal lands at the next outer iteration (a few seconds at
    // most on this bracket, in the test profile on a loaded 2-core machine)
    assert!(
        t0.elapsed() < Duration::from_secs(30),
        "took {:?} to stop",
        t0.elapsed()
    );
}

#[test]
fn sigint_stops_merge_and_leaves_nothing() {
    interrupted_merge("-INT", 130, "SIGINT");
}

#[test]
fn sigterm_stops_merge_and_leaves_nothing() {
    interrupted_merge("-TERM", 143, "SIGTERM");
}

#[test]
fn sigint_stops_batch_without_a_bracket_looking_complete() {
    let d = tempfile::tempdir().unwrap();
    let inp = d.path().join("in");
    let out = d.path().join("out");
    std::fs::create_dir_all(&inp).unwrap();
    // two brackets of five PNGs (names sort a0..a4, b0..b4), each seconds of deblurring
    let times = [1.0 / 16.0, 0.25, 1.0, 4.0, 16.0];
    for prefix in ["a", "b"] {
        let sub = d.path().join(prefix);
        std::fs::create_dir_all(&sub).unwrap();
        for (i, p) in write_bracket(&sub, &times, 480, 360).iter().enumerate() {
            std::fs::rename(p, inp.join(format!("{prefix}{i}.png"))).unwrap();
        }
    }
    let params = d.path().join("deblur.toml");
    std::fs::write(&params, "[stages]\ndeblur = true\n").unwrap();
    let mut child = bin()
        .arg("batch")
        .arg(&inp)
        .arg("-o")
        .arg(&out)
        .args(["--times", "1/16,1/4,1,4,16", "--threads", "1", "--params"])
        .arg(&params)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(600));
    assert!(
        child.try_wait().unwrap().is_none(),
        "batch finished before the signal"
    );
    let k = std::process::Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(k.success());
    let r = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&r.stderr);
    let stdout = String::from_utf8_lossy(&r.stdout);
    assert_eq!(r.status.code(), Some(130), "{stderr}");
    assert!(
        stderr.contains("sharphdr: interrupted by SIGINT; no output written"),
        "{stderr}"
    );
    assert!(stdout.contains("stopped"), "{stdout}");
    assert!(
        !stdout.contains("FAILED"),
        "an interruption is not a failure: {stdout}"
    );
    // nothing of either bracket (no image, preview, parameter file or temporary file), so
    // the next run cannot mistake a bracket for complete
    assert!(entries(&out).is_empty(), "left behind: {:?}", entries(&out));
}

#[test]
fn a_second_sigint_exits_at_once() {
    let d = tempfile::tempdir().unwrap();
    let inp = d.path().join("in");
    let out = d.path().join("out");
    std::fs::create_dir_all(&inp).unwrap();
    std::fs::create_dir_all(&out).unwrap();
    let f = write_bracket(&inp, &[1.0 / 16.0, 0.25, 1.0, 4.0, 16.0], 480, 360);
    let mut child = bin()
        .arg("merge")
        .args(&f)
        .args([
            "--times",
            "1/16,1/4,1,4,16",
            "--method",
            "default",
            "--quiet",
            "-o",
        ])
        .arg(out.join("hdr.exr"))
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // late enough that the first signal usually lands in the deblur loop (which looks at
    // the flag once per outer iteration), early enough that the run is still going: the
    // whole run takes about 2 s here, nearly all of it deblurring (2026-12-18, release
    // build; a 2.5 s wait outlasted it once the deblurring got faster); the second signal
    // must end the process at once either way
    std::thread::sleep(Duration::from_millis(700));
    assert!(child.try_wait().unwrap().is_none(), "merge finished early");
    let kill = |sig: &str| {
        std::process::Command::new("kill")
            .args([sig, &child.id().to_string()])
            .status()
            .unwrap()
    };
    assert!(kill("-INT").success());
    std::thread::sleep(Duration::from_millis(200));
    let t0 = Instant::now();
    let _ = kill("-INT"); // may find the process gone already (the first signal sufficed)
    let r = child.wait_with_output().unwrap();
    assert_eq!(r.status.code(), Some(130));
    assert!(
        t0.elapsed() < Duration::from_secs(5),
        "took {:?} after the second signal",
        t0.elapsed()
    );
    // the outputs are written after the deblur loop: none of them has begun
    assert!(entries(&out).is_empty(), "left behind: {:?}", entries(&out));
}
