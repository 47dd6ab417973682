//! Where the tests' outside data are, and what a test does when they are missing.
#![allow(dead_code)]
use std::path::{Path, PathBuf};

/// True when `SHARPHDR_REQUIRE_DATA` is set to anything but empty or `0` (CI sets it): a
/// test whose data are missing then fails instead of passing untested.
pub fn data_required() -> bool {
    std::env::var_os("SHARPHDR_REQUIRE_DATA").is_some_and(|v| !v.is_empty() && v != "0")
}

/// What a test does when `what` is missing: fails under `SHARPHDR_REQUIRE_DATA`, else prints
/// that it skips (the caller then returns).
#[track_caller]
pub fn skip(what: impl std::fmt::Display) {
    if data_required() {
        panic!("{what} (SHARPHDR_REQUIRE_DATA is set: a test may not skip)");
    }
    eprintln!("skipping: {what} (SHARPHDR_REQUIRE_DATA=1 makes this a failure)");
}

/// `path` when it exists; otherwise [`skip`] and `None`.
#[track_caller]
pub fn need(path: PathBuf) -> Option<PathBuf> {
    if path.exists() {
        Some(path)
    } else {
        skip(format!("{} not found", path.display()));
        None
    }
}

/// The shared read-only data, `../shared/data` beside the checkout.
pub fn shared_data() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data")
}

/// The independent evaluation scripts, `../shared/eval` beside the checkout.
pub fn shared_eval() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/eval")
}

/// The synthetic dev evaluation brackets (`bench.py build dev`): `$SHARPHDR_EVAL_DEV`, else
/// `target/evalout/dev` of this checkout, where `scripts/test.sh` builds them; `None` (after
/// [`skip`]) when they are not built.
#[track_caller]
pub fn eval_dev() -> Option<PathBuf> {
    let dir = std::env::var_os("SHARPHDR_EVAL_DEV")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../../target/evalout/dev"));
    if dir.is_dir() {
        Some(dir)
    } else {
        skip(format!(
            "the dev evaluation brackets ({}) are not built (scripts/test.sh builds them, or \
             set SHARPHDR_EVAL_DEV)",
            dir.display()
        ));
        None
    }
}

/// One case of the dev evaluation brackets (e.g. `StillLife-static5`), when it is built
/// (else [`skip`] and `None`).
#[track_caller]
pub fn eval_case(name: &str) -> Option<PathBuf> {
    need(eval_dev()?.join(name))
}

/// True when `python3` imports every one of `modules`; otherwise [`skip`] and false.
#[track_caller]
pub fn python_with(modules: &[&str]) -> bool {
    let ok = std::process::Command::new("python3")
        .args(["-c", &format!("import {}", modules.join(", "))])
        .output()
        .is_ok_and(|o| o.status.success());
    if !ok {
        skip(format!(
            "python3 with {} is not importable",
            modules.join(", ")
        ));
    }
    ok
}
