//! `sharphdr merge --plots DIR --truth FILE --html FILE --timings`: the files written, the page
//! loaded in headless Chromium (every image decoded, a screenshot taken). The browser half
//! skips, saying why, where Chromium is not installed (a tool, not data:
//! `SHARPHDR_REQUIRE_DATA` does not make it fail).

use crate::common::write_bracket;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn run(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_sharphdr"))
        .args(args)
        .output()
        .expect("run sharphdr")
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn find_chromium() -> Option<PathBuf> {
    let path = std::env::var_os("PATH")?;
    std::env::split_paths(&path)
        .flat_map(|d| ["chromium", "chromium-browser"].map(|n| d.join(n)))
        .find(|p| p.is_file())
}

#[test]
fn merge_writes_plots_and_a_report_that_chromium_renders() {
    let d = tempfile::tempdir().unwrap();
    let f = write_bracket(d.path(), &[0.25, 1.0, 4.0], 160, 120);
    let truth = d.path().join("truth.json");
    let samples: Vec<f64> = (0..1024)
        .map(|i| (i as f64 / 1023.0).powf(1.0 / 2.2))
        .collect();
    std::fs::write(
        &truth,
        serde_json::json!({ "curve_samples": samples }).to_string(),
    )
    .unwrap();
    let (out, plots, page) = (
        d.path().join("o.exr"),
        d.path().join("plots"),
        d.path().join("report.html"),
    );
    let mut args = vec!["merge", "-o", s(&out), "--times", "0.25,1,4"];
    args.extend(f.iter().map(|p| s(p)));
    args.extend([
        "--plots",
        s(&plots),
        "--truth",
        s(&truth),
        "--html",
        s(&page),
        "--timings",
        "--kernel-size",
        "5",
    ]);
    let o = run(&args);
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(o.status.success(), "{err}");
    // stderr is a pipe: no bars, but the timing table
    assert!(!err.contains('\r') && !err.contains("ETA"), "{err}");
    assert!(err.lines().any(|l| l.starts_with("align")), "{err}");
    assert!(err.lines().any(|l| l.starts_with("sum")), "{err}");
    for p in ["response.png", "trusted.png"] {
        let img = image::open(plots.join(p)).unwrap();
        assert!(img.width() >= 300, "{p}");
    }
    let html = std::fs::read_to_string(&page).unwrap();
    let n_img = html.matches("<img ").count();
    assert!(n_img >= 6, "{n_img} images"); // preview, 2+ plots, 3 thumbnails
    assert_eq!(
        n_img,
        html.matches("src=\"data:image/").count(),
        "every image inline"
    );

    let Some(chromium) = find_chromium() else {
        eprintln!("SKIPPED the browser half: no chromium on PATH (apt-get install -y chromium)");
        return;
    };
    let shot = std::env::var("SHARPHDR_SCREENSHOT")
        .map(PathBuf::from)
        .unwrap_or_else(|_| d.path().join("shot.png"));
    let common = [
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--disable-dev-shm-usage",
        "--hide-scrollbars",
    ];
    let url = format!("file://{}", page.display());
    let profile = tempfile::tempdir().unwrap();
    let o = Command::new(&chromium)
        .args(common)
        .arg(format!(
            "--user-data-dir={}",
            profile.path().join("a").display()
        ))
        .arg(format!("--screenshot={}", shot.display()))
        .arg("--window-size=1280,2000")
        .arg(&url)
        .output()
        .unwrap();
    assert!(
        shot.is_file(),
        "no screenshot: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    let o = Command::new(&chromium)
        .args(common)
        .arg(format!(
            "--user-data-dir={}",
            profile.path().join("b").display()
        ))
        .args(["--dump-dom", "--virtual-time-budget=5000"])
        .arg(&url)
        .output()
        .unwrap();
    let dom = String::from_utf8_lossy(&o.stdout);
    let want = format!("<title>sharphdr report: {n_img}/{n_img} images decoded</title>");
    assert!(
        dom.contains(&want),
        "expected {want} in the DOM; got title {:?}",
        dom.split("</title>")
            .next()
            .unwrap_or("")
            .rsplit('>')
            .next()
    );
    let img = image::open(&shot).unwrap().into_rgb8();
    assert_eq!((img.width(), img.height()), (1280, 2000));
}
