//! The command line: exit codes, first lines of error messages, outputs written, nothing half
//! written on failure. The bad-input table is `bad_input_table` below: one row per case.

mod common;
use common::bin;
use common::write_bracket;

use std::path::Path;
use std::process::Output;

fn run(args: &[&str]) -> Output {
    bin().args(args).output().expect("run sharphdr")
}

fn first_line(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr)
        .lines()
        .next()
        .unwrap_or("")
        .to_string()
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

/// What a case expects.
struct Case {
    name: &'static str,
    code: i32,
    /// Substrings the first line of stderr must contain.
    says: Vec<String>,
}

#[test]
fn bad_input_table() {
    let d = tempfile::tempdir().unwrap();
    let dir = d.path();
    let good = write_bracket(dir, &[0.25, 1.0, 4.0], 64, 48);
    let g: Vec<&str> = good.iter().map(|p| s(p)).collect();
    let out = dir.join("out.exr");
    let o = s(&out).to_string();

    // bad files
    let missing = dir.join("missing.png");
    let empty = dir.join("empty.png");
    std::fs::write(&empty, b"").unwrap();
    let text = dir.join("text.jpg");
    std::fs::write(&text, b"this is not a JPEG file at all\n").unwrap();
    let jpg = dir.join("full.jpg");
    image::open(&good[1]).unwrap().to_rgb8().save(&jpg).unwrap();
    let bytes = std::fs::read(&jpg).unwrap();
    let trunc = dir.join("trunc.jpg");
    std::fs::write(&trunc, &bytes[..bytes.len() / 2]).unwrap();
    let png = std::fs::read(&good[1]).unwrap();
    let mut corrupt = png.clone();
    let k = corrupt.len() / 2;
    corrupt[k] ^= 0xff;
    corrupt[k + 1] ^= 0x55;
    let corrupt_png = dir.join("corrupt.png");
    std::fs::write(&corrupt_png, &corrupt).unwrap();
    let tiny = dir.join("tiny.png");
    image::RgbImage::new(1, 1).save(&tiny).unwrap();
    std::fs::create_dir(dir.join("o")).unwrap();
    std::fs::create_dir(dir.join("n")).unwrap();
    let other_size = write_bracket(&dir.join("o"), &[2.0], 32, 32);
    let other = dir.join("other.png");
    std::fs::rename(&other_size[0], &other).unwrap();
    let noexif = write_bracket(&dir.join("n"), &[1.0], 64, 48);
    let noexif_p = dir.join("noexif.png");
    std::fs::rename(&noexif[0], &noexif_p).unwrap();
    let nodir = dir.join("no/such/folder/out.exr");

    type Args = Vec<String>;
    let v = |a: &[&str]| -> Args { a.iter().map(|x| x.to_string()).collect() };
    let m = |files: &[&str], extra: &[&str]| -> Args {
        let mut a = vec!["merge".to_string()];
        a.extend(files.iter().map(|x| x.to_string()));
        a.extend(extra.iter().map(|x| x.to_string()));
        a
    };
    let t3 = ["--times", "1/4,1,4", "-o", o.as_str()];
    let cases: Vec<(Case, Args)> = vec![
        (
            Case {
                name: "missing file",
                code: 1,
                says: vec![s(&missing).into()],
            },
            m(&[s(&missing), g[1], g[2]], &t3),
        ),
        (
            Case {
                name: "empty file",
                code: 1,
                says: vec![s(&empty).into(), "empty".into()],
            },
            m(&[s(&empty), g[1], g[2]], &t3),
        ),
        (
            Case {
                name: "text file named .jpg",
                code: 1,
                says: vec![s(&text).into()],
            },
            m(&[s(&text), g[1], g[2]], &t3),
        ),
        (
            Case {
                name: "truncated JPEG",
                code: 1,
                says: vec![s(&trunc).into()],
            },
            m(&[g[0], s(&trunc), g[2]], &t3),
        ),
        (
            Case {
                name: "PNG with a corrupt chunk",
                code: 1,
                says: vec![s(&corrupt_png).into()],
            },
            m(&[g[0], s(&corrupt_png), g[2]], &t3),
        ),
        (
            Case {
                name: "1x1 image",
                code: 1,
                says: vec![s(&tiny).into()],
            },
            m(&[g[0], s(&tiny), g[2]], &t3),
        ),
        (
            Case {
                name: "frames of different sizes",
                code: 1,
                says: vec![s(&other).into(), "32x32".into()],
            },
            m(&[g[0], g[1], s(&other)], &t3),
        ),
        (
            Case {
                name: "one frame",
                code: 1,
                says: vec!["at least 2 frames".into()],
            },
            m(&[g[0]], &["--times", "1", "-o", &o]),
        ),
        (
            Case {
                name: "two frames with the same exposure",
                code: 1,
                says: vec!["same exposure".into()],
            },
            m(&[g[0], g[1], g[2]], &["--times", "1,1,4", "-o", &o]),
        ),
        (
            Case {
                name: "no exposure time in EXIF",
                code: 1,
                says: vec![
                    "no exposure time in EXIF of noexif.png".into(),
                    "--times".into(),
                ],
            },
            m(&[s(&noexif_p), g[0]], &["-o", &o]),
        ),
        (
            Case {
                name: "--times too few",
                code: 2,
                says: vec!["--times".into(), "2 value".into()],
            },
            m(&[g[0], g[1], g[2]], &["--times", "1/4,1", "-o", &o]),
        ),
        (
            Case {
                name: "--times too many",
                code: 2,
                says: vec!["--times".into(), "4 value".into()],
            },
            m(&[g[0], g[1], g[2]], &["--times", "1/4,1,4,8", "-o", &o]),
        ),
        (
            Case {
                name: "--times zero",
                code: 2,
                says: vec!["--times".into()],
            },
            m(&[g[0], g[1], g[2]], &["--times", "0,1,4", "-o", &o]),
        ),
        (
            Case {
                name: "--times negative",
                code: 2,
                says: vec!["--times".into()],
            },
            m(&[g[0], g[1], g[2]], &["--times", "1/4,-1,4", "-o", &o]),
        ),
        (
            Case {
                name: "--times unparsable",
                code: 2,
                says: vec!["--times".into(), "abc".into()],
            },
            m(&[g[0], g[1], g[2]], &["--times", "1/4,abc,4", "-o", &o]),
        ),
        (
            Case {
                name: "--times zero denominator",
                code: 2,
                says: vec!["--times".into()],
            },
            m(&[g[0], g[1], g[2]], &["--times", "1/0,1,4", "-o", &o]),
        ),
        (
            Case {
                name: "--reference out of range",
                code: 2,
                says: vec!["--reference 3".into()],
            },
            m(
                &[g[0], g[1], g[2]],
                &["--times", "1/4,1,4", "-o", &o, "--reference", "3"],
            ),
        ),
        (
            Case {
                name: "output folder does not exist",
                code: 2,
                says: vec![s(&nodir).into()],
            },
            m(
                &[g[0], g[1], g[2]],
                &["--times", "1/4,1,4", "-o", s(&nodir)],
            ),
        ),
        (
            Case {
                name: "output extension it cannot write",
                code: 2,
                says: vec!["out.tiff".into(), "exr, hdr, pfm".into()],
            },
            m(
                &[g[0], g[1], g[2]],
                &["--times", "1/4,1,4", "-o", s(&dir.join("out.tiff"))],
            ),
        ),
        (
            Case {
                name: "no subcommand",
                code: 2,
                says: vec![],
            },
            v(&[]),
        ),
        (
            Case {
                name: "unknown flag",
                code: 2,
                says: vec!["--bogus".into()],
            },
            m(&[g[0], g[1]], &["--bogus", "-o", &o]),
        ),
    ];
    let mut failures = vec![];
    for (case, args) in &cases {
        let r = bin().args(args).output().unwrap();
        let line = first_line(&r);
        let stderr = String::from_utf8_lossy(&r.stderr);
        let code = r.status.code().unwrap_or(-1);
        let mut why = vec![];
        if code != case.code {
            why.push(format!("exit {code}, expected {}", case.code));
        }
        for sub in &case.says {
            if !line.contains(sub.as_str()) {
                why.push(format!("first line lacks {sub:?}"));
            }
        }
        if stderr.contains("panicked") {
            why.push("panicked".into());
        }
        if out.exists() {
            why.push("output file exists".into());
            let _ = std::fs::remove_file(&out);
        }
        if !why.is_empty() {
            failures.push(format!(
                "{}: {} (stderr: {line})",
                case.name,
                why.join("; ")
            ));
        }
    }
    assert!(
        failures.is_empty(),
        "failing cases:\n{}",
        failures.join("\n")
    );
}
