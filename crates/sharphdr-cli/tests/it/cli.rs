//! The command line: exit codes, first lines of error messages, outputs written, nothing half
//! written on failure. The bad-input table is in `bad_input.rs`: one row per case.

use crate::common::bin;
use crate::common::write_bracket;

use std::path::Path;
use std::process::Output;

fn run(args: &[&str]) -> Output {
    bin().args(args).output().expect("run sharphdr")
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn merge_writes_every_output() {
    let d = tempfile::tempdir().unwrap();
    let f = write_bracket(d.path(), &[0.25, 1.0, 4.0], 96, 64);
    for ext in ["exr", "hdr", "pfm"] {
        let out = d.path().join(format!("out.{ext}"));
        let prev = d.path().join("p.png");
        let csv = d.path().join("r.csv");
        let rep = d.path().join("r.json");
        let o = run(&[
            "merge",
            s(&f[0]),
            s(&f[1]),
            s(&f[2]),
            "--times",
            "1/4,1,4",
            "-o",
            s(&out),
            "--preview",
            s(&prev),
            "--response",
            s(&csv),
            "--report",
            s(&rep),
            "--no-align",
        ]);
        assert!(
            o.status.success(),
            "{ext}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        for p in [&out, &prev, &csv, &rep] {
            assert!(
                std::fs::metadata(p).unwrap().len() > 0,
                "{} empty",
                p.display()
            );
        }
        let csv_text = std::fs::read_to_string(&csv).unwrap();
        assert!(csv_text.starts_with("code,red,green,blue\n"));
        assert_eq!(csv_text.lines().count(), 257);
        let report: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&rep).unwrap()).unwrap();
        assert_eq!(report["frames"].as_array().unwrap().len(), 3);
        assert_eq!(report["frames"][0]["time_source"], "given");
        assert!(report["milliseconds"]["merge"].as_f64().unwrap() >= 0.0);
        // no temporary files left beside the outputs
        for e in std::fs::read_dir(d.path()).unwrap() {
            let n = e.unwrap().file_name().to_string_lossy().to_string();
            assert!(!n.contains(".tmp"), "left behind: {n}");
        }
    }
}

/// `--kernels DIR` creates DIR (and its missing parents) as `--plots` does, and writes the
/// kernels there; a DIR that is a file is a usage error before any work.
#[test]
fn kernels_folder_is_created_when_missing() {
    let d = tempfile::tempdir().unwrap();
    let f = write_bracket(d.path(), &[0.25, 1.0, 4.0], 96, 64);
    let out = d.path().join("out.exr");
    let kdir = d.path().join("new/kernels");
    let merge = |kernels: &Path| {
        run(&[
            "merge",
            s(&f[0]),
            s(&f[1]),
            s(&f[2]),
            "--times",
            "1/4,1,4",
            "-o",
            s(&out),
            "--kernel-size",
            "5",
            "--kernels",
            s(kernels),
            "--quiet",
        ])
    };
    let o = merge(&kdir);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(kdir.join("kernels.json")).unwrap()).unwrap();
    assert_eq!(json["kernels"].as_array().unwrap().len(), 3);
    assert!(kdir.join("kernel-0.png").is_file());

    let file = d.path().join("a-file");
    std::fs::write(&file, "x").unwrap();
    std::fs::remove_file(&out).unwrap();
    let o = merge(&file);
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("--kernels") && err.contains("not a folder"),
        "{err}"
    );
    assert!(!out.exists(), "no output after a usage error");
}

#[test]
fn frames_in_any_order_give_the_same_result() {
    let d = tempfile::tempdir().unwrap();
    let f = write_bracket(d.path(), &[0.25, 1.0, 4.0], 64, 48);
    let a = d.path().join("a.pfm");
    let b = d.path().join("b.pfm");
    let o1 = run(&[
        "merge",
        s(&f[0]),
        s(&f[1]),
        s(&f[2]),
        "--times",
        "1/4,1,4",
        "-o",
        s(&a),
        "--no-align",
    ]);
    let o2 = run(&[
        "merge",
        s(&f[2]),
        s(&f[0]),
        s(&f[1]),
        "--times",
        "4,1/4,1",
        "-o",
        s(&b),
        "--no-align",
    ]);
    assert!(o1.status.success() && o2.status.success());
    assert_eq!(std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap());
}

#[test]
fn same_output_with_one_or_two_threads() {
    let d = tempfile::tempdir().unwrap();
    let f = write_bracket(d.path(), &[0.25, 1.0, 4.0], 80, 60);
    let mut outs = vec![];
    for (k, t) in ["1", "2", "2"].iter().enumerate() {
        let out = d.path().join(format!("o{k}.exr"));
        let o = run(&[
            "merge",
            s(&f[0]),
            s(&f[1]),
            s(&f[2]),
            "--times",
            "1/4,1,4",
            "-o",
            s(&out),
            "--threads",
            t,
            "--float",
        ]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        outs.push(std::fs::read(&out).unwrap());
    }
    assert_eq!(outs[0], outs[1], "1 vs 2 threads");
    assert_eq!(outs[1], outs[2], "repeated run");
}

#[test]
fn response_in_round_trips() {
    let d = tempfile::tempdir().unwrap();
    let f = write_bracket(d.path(), &[0.25, 1.0, 4.0], 64, 48);
    let csv = d.path().join("r.csv");
    let a = d.path().join("a.pfm");
    let o = run(&[
        "merge",
        s(&f[0]),
        s(&f[1]),
        s(&f[2]),
        "--times",
        "1/4,1,4",
        "-o",
        s(&a),
        "--response",
        s(&csv),
        "--no-align",
    ]);
    assert!(o.status.success());
    let b = d.path().join("b.pfm");
    let csv2 = d.path().join("r2.csv");
    let o = run(&[
        "merge",
        s(&f[0]),
        s(&f[1]),
        s(&f[2]),
        "--times",
        "1/4,1,4",
        "-o",
        s(&b),
        "--response-in",
        s(&csv),
        "--response",
        s(&csv2),
        "--no-align",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    // the CSV keeps 9 significant digits, so the curves agree to ~1e-8 relative
    let parse = |p: &Path| -> Vec<f64> {
        std::fs::read_to_string(p)
            .unwrap()
            .lines()
            .skip(1)
            .flat_map(|l| {
                l.split(',')
                    .skip(1)
                    .map(|v| v.parse::<f64>().unwrap())
                    .collect::<Vec<_>>()
            })
            .collect()
    };
    for (x, y) in parse(&csv).iter().zip(parse(&csv2)) {
        assert!((x - y).abs() <= 1e-7 * x.abs(), "{x} vs {y}");
    }
}

#[test]
fn alignment_in_reuses_a_report_in_any_frame_order() {
    let d = tempfile::tempdir().unwrap();
    let f = write_bracket(d.path(), &[0.25, 1.0, 4.0], 64, 48);
    let (a, rep) = (d.path().join("a.pfm"), d.path().join("a.json"));
    let o = run(&[
        "merge",
        s(&f[0]),
        s(&f[1]),
        s(&f[2]),
        "--times",
        "1/4,1,4",
        "-o",
        s(&a),
        "--report",
        s(&rep),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    // the report's frames are matched to IMAGES by file index, so another order works
    let b = d.path().join("b.pfm");
    let o = run(&[
        "merge",
        s(&f[0]),
        s(&f[1]),
        s(&f[2]),
        "--times",
        "1/4,1,4",
        "-o",
        s(&b),
        "--alignment-in",
        s(&rep),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap());
    // an array in IMAGES order: the identity for every frame is the --no-align result
    let (c, na) = (d.path().join("c.pfm"), d.path().join("na.pfm"));
    let arr = d.path().join("id.json");
    std::fs::write(&arr, r#"[{"dx":0,"dy":0,"theta_deg":0},{"dx":0,"dy":0,"theta_deg":0},{"dx":0,"dy":0,"theta_deg":0}]"#).unwrap();
    for (out, extra) in [
        (&c, ["--alignment-in", s(&arr)]),
        (&na, ["--no-align", "-q"]),
    ] {
        let o = run(&[
            "merge",
            s(&f[2]),
            s(&f[0]),
            s(&f[1]),
            "--times",
            "4,1/4,1",
            "-o",
            s(out),
            extra[0],
            extra[1],
        ]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    }
    assert_eq!(std::fs::read(&c).unwrap(), std::fs::read(&na).unwrap());
    // the wrong count: exit 1, the file named, nothing written
    let bad = d.path().join("bad.json");
    std::fs::write(&bad, r#"[{"dx":0,"dy":0,"theta_deg":0}]"#).unwrap();
    let e = d.path().join("e.pfm");
    let o = run(&[
        "merge",
        s(&f[0]),
        s(&f[1]),
        s(&f[2]),
        "--times",
        "1/4,1,4",
        "-o",
        s(&e),
        "--alignment-in",
        s(&bad),
    ]);
    assert_eq!(o.status.code(), Some(1));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("bad.json") && err.contains("1 motions for 3 images"),
        "{err}"
    );
    assert!(!e.exists());
    // with --no-align: a usage error
    let o = run(&[
        "merge",
        s(&f[0]),
        s(&f[1]),
        s(&f[2]),
        "--times",
        "1/4,1,4",
        "-o",
        s(&e),
        "--alignment-in",
        s(&arr),
        "--no-align",
    ]);
    assert_eq!(o.status.code(), Some(2));
}

/// `kernels.json` text for `--kernels-in`: one `size x size` kernel per frame, short to long;
/// `blur` frames get a box of the full size, the others the delta.
fn kernels_json(size: usize, blur: &[bool]) -> String {
    let entries: Vec<String> = blur
        .iter()
        .enumerate()
        .map(|(j, &b)| {
            let taps: Vec<String> = (0..size * size)
                .map(|t| {
                    let on = b || t == (size / 2) * size + size / 2;
                    (if on { "1" } else { "0" }).to_string()
                })
                .collect();
            format!(
                r#"{{"frame": {j}, "size": {size}, "taps": [{}]}}"#,
                taps.join(",")
            )
        })
        .collect();
    format!(r#"{{"kernels": [{}]}}"#, entries.join(","))
}

#[test]
fn kernels_in_runs_the_non_blind_solve() {
    let d = tempfile::tempdir().unwrap();
    let f = write_bracket(d.path(), &[0.25, 1.0, 4.0], 64, 48);
    let merge = |out: &Path, extra: &[&str]| -> Output {
        let mut a = vec![
            "merge",
            s(&f[0]),
            s(&f[1]),
            s(&f[2]),
            "--times",
            "1/4,1,4",
            "-o",
            s(out),
        ];
        a.extend_from_slice(extra);
        run(&a)
    };
    // every kernel the delta: the classic merge, bit for bit
    let deltas = d.path().join("deltas.json");
    std::fs::write(&deltas, kernels_json(3, &[false, false, false])).unwrap();
    let (a, b) = (d.path().join("a.pfm"), d.path().join("b.pfm"));
    let o = merge(&a, &["--kernels-in", s(&deltas)]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let o = merge(&b, &["--no-deblur"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap());
    // a blurred longest frame: the solve runs, the report names the kernels and rejects nothing
    let boxed = d.path().join("box.json");
    std::fs::write(&boxed, kernels_json(3, &[false, false, true])).unwrap();
    let (c, rep) = (d.path().join("c.pfm"), d.path().join("c.json"));
    let o = merge(&c, &["--kernels-in", s(&boxed), "--report", s(&rep)]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_ne!(std::fs::read(&c).unwrap(), std::fs::read(&b).unwrap());
    let r: serde_json::Value = serde_json::from_slice(&std::fs::read(&rep).unwrap()).unwrap();
    assert_eq!(r["deblur"]["kernels_in"], s(&boxed));
    assert_eq!(r["deblur"]["rejected"], false);
    assert_eq!(r["deblur"]["kernel_centroids"][2][0], 1.0);
    assert_eq!(r["deblur"]["kernel_size"], 3);
    // the wrong count, or a bad size: exit 1, the file named, nothing written
    let e = d.path().join("e.pfm");
    for (text, says) in [
        (kernels_json(3, &[false, false]), "2 kernels for 3 images"),
        (
            kernels_json(3, &[false, false, false]).replacen("\"size\": 3", "\"size\": 4", 1),
            "expected an odd \"size\"",
        ),
        (
            kernels_json(3, &[false, false, false]).replacen("[0,", "[-1,", 1),
            "taps must be finite numbers >= 0",
        ),
    ] {
        let bad = d.path().join("bad.json");
        std::fs::write(&bad, text).unwrap();
        let o = merge(&e, &["--kernels-in", s(&bad)]);
        assert_eq!(o.status.code(), Some(1));
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(err.contains("bad.json") && err.contains(says), "{err}");
        assert!(!e.exists());
    }
    // with --no-deblur or the paper method: usage errors
    for extra in [&["--no-deblur"][..], &["--method", "paper"]] {
        let mut args = vec!["--kernels-in", s(&deltas)];
        args.extend_from_slice(extra);
        let o = merge(&e, &args);
        assert_eq!(o.status.code(), Some(2), "{args:?}");
        assert!(!e.exists());
    }
}
