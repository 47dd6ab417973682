//! Presets, `--params FILE.toml`, the effective parameters written beside the output, and the
//! parameter documentation in `--help`.

use crate::common::bin;
use crate::common::write_bracket;
use std::path::{Path, PathBuf};
use std::process::Output;

fn merge(frames: &[PathBuf], out: &Path, extra: &[&str]) -> Output {
    let mut c = bin();
    c.arg("merge");
    for f in frames {
        c.arg(f);
    }
    c.args(["--times", "1/4,1,4", "-o"]).arg(out).args(extra);
    c.output().expect("run sharphdr")
}

fn ok(o: &Output) {
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

#[test]
fn written_parameters_load_back_to_a_bit_identical_result() {
    let d = tempfile::tempdir().unwrap();
    let f = write_bracket(d.path(), &[0.25, 1.0, 4.0], 96, 64);
    let out1 = d.path().join("one.exr");
    let prev1 = d.path().join("one.png");
    ok(&merge(
        &f,
        &out1,
        &[
            "--preset",
            "fast",
            "--kernel-size",
            "7",
            "--seed",
            "3",
            "--no-align",
            "--preview",
            prev1.to_str().unwrap(),
        ],
    ));
    let pfile = d.path().join("one.params.toml");
    let text = std::fs::read_to_string(&pfile).expect("effective parameters written");
    assert!(text.contains("kernel_size = 7"), "{text}");
    assert!(text.contains("max_iterations = 2"), "fast preset: {text}");
    assert!(text.contains("align = false"), "{text}");
    assert!(text.contains("seed = 3"), "{text}");

    let out2 = d.path().join("two.exr");
    let prev2 = d.path().join("two.png");
    ok(&merge(
        &f,
        &out2,
        &[
            "--params",
            pfile.to_str().unwrap(),
            "--preview",
            prev2.to_str().unwrap(),
        ],
    ));
    assert_eq!(
        std::fs::read(&out1).unwrap(),
        std::fs::read(&out2).unwrap(),
        "the EXR from the written parameters differs"
    );
    assert_eq!(
        std::fs::read(&prev1).unwrap(),
        std::fs::read(&prev2).unwrap()
    );
    // and the second run writes the same parameters again (apart from the header comment)
    let body = |t: &str| {
        t.lines()
            .filter(|l| !l.starts_with('#'))
            .collect::<Vec<_>>()
            .join("\n")
    };
    let text2 = std::fs::read_to_string(d.path().join("two.params.toml")).unwrap();
    assert_eq!(body(&text), body(&text2));
}

#[test]
fn presets_file_and_flags_layer_in_order() {
    let d = tempfile::tempdir().unwrap();
    let f = write_bracket(d.path(), &[0.25, 1.0, 4.0], 64, 48);
    let read = |name: &str| std::fs::read_to_string(d.path().join(name)).unwrap();
    // presets alone (--no-deblur keeps it quick; the deblur values are still written)
    for (preset, iters) in [("fast", 10), ("balanced", 12), ("best", 24)] {
        let out = d.path().join(format!("{preset}.exr"));
        ok(&merge(
            &f,
            &out,
            &["--preset", preset, "--no-deblur", "--no-align"],
        ));
        let t = read(&format!("{preset}.params.toml"));
        assert!(
            t.contains(&format!("\nfinal_iterations = {iters}\n")),
            "{preset}: {t}"
        );
        assert!(t.contains("deblur = false"), "{t}");
    }
    // a partial file on top of best; an explicit flag on top of the file
    let pf = d.path().join("mine.toml");
    std::fs::write(
        &pf,
        "[deblur]\nkernel_size = 9\nmax_iterations = 3\n[response]\nsmoothness = 20.0\n",
    )
    .unwrap();
    let out = d.path().join("layered.exr");
    ok(&merge(
        &f,
        &out,
        &[
            "--preset",
            "best",
            "--params",
            pf.to_str().unwrap(),
            "--kernel-size",
            "5",
            "--no-deblur",
            "--no-align",
        ],
    ));
    let t = read("layered.params.toml");
    assert!(t.contains("kernel_size = 5\n"), "flag beats file: {t}");
    assert!(t.contains("max_iterations = 3\n"), "file beats preset: {t}");
    assert!(t.contains("smoothness = 20.0\n"), "{t}");
    assert!(
        t.contains("\nfinal_iterations = 24\n"),
        "preset value kept: {t}"
    );
}

#[test]
fn unknown_key_is_a_usage_error_naming_key_and_file() {
    let d = tempfile::tempdir().unwrap();
    let f = write_bracket(d.path(), &[0.25, 1.0, 4.0], 32, 32);
    let pf = d.path().join("typo.toml");
    std::fs::write(&pf, "[deblur]\nmax_iteratons = 3\n").unwrap();
    let out = d.path().join("x.exr");
    let o = merge(&f, &out, &["--params", pf.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("deblur.max_iteratons"), "{e}");
    assert!(e.contains("typo.toml"), "{e}");
    assert!(!out.exists());
    // a value of the wrong type and an out-of-range value are usage errors too
    std::fs::write(&pf, "[deblur]\nmax_iterations = \"many\"\n").unwrap();
    let o = merge(&f, &out, &["--params", pf.to_str().unwrap()]);
    assert_eq!(
        o.status.code(),
        Some(2),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    std::fs::write(&pf, "[deblur]\nkernel_threshold = 1.5\n").unwrap();
    let o = merge(&f, &out, &["--params", pf.to_str().unwrap()]);
    assert_eq!(
        o.status.code(),
        Some(2),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(String::from_utf8_lossy(&o.stderr).contains("threshold"));
}

#[test]
fn help_documents_every_parameter_with_unit_default_and_range() {
    let o = bin().args(["merge", "--help"]).output().unwrap();
    assert!(o.status.success());
    let h = String::from_utf8_lossy(&o.stdout);
    // defaults are taken from the library's Default impls when the help is built, so only
    // the key, unit and range are checked here (the defaults may be retuned)
    for needle in [
        "deblur.max_iterations = ",
        " [iterations; 1..=100]",
        "deblur.kernel_size = 31 ",
        " [pixels; odd 3..=101",
        "align.max_shift_px = ",
        " [pixels; 0..=1024]",
        "response.smoothness = ",
        " [dimensionless; 0..=1e6]",
        "stages.deblur = true",
        "deblur.refit_response = true",
        "--preset",
    ] {
        assert!(h.contains(needle), "--help lacks {needle:?}:\n{h}");
    }
    assert!(
        !h.contains("see sharphdr's library docs"),
        "an undocumented parameter:\n{h}"
    );
}
