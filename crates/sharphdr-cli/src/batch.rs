//! `sharphdr batch DIR -o OUTDIR`: finds the brackets in a folder of photos, merges each
//! (`OUTDIR/<first frame stem>.exr` + `.jpg` preview + `.params.toml`), keeps going past a bad
//! bracket, prints a summary, and skips brackets whose outputs are already complete.
use crate::{usage, Failure};
use clap::Parser;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;
use std::time::Instant;

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Folder of photos (.jpg, .jpeg, .png, .tif, .tiff; not searched recursively). They are
    /// sorted by EXIF DateTimeOriginal (else DateTime), then by name.
    pub dir: PathBuf,
    /// Output folder (created if missing): `<first frame stem>.exr`, `.jpg` (preview) and
    /// .params.toml per bracket.
    #[arg(short, long, value_name = "OUTDIR")]
    pub output: PathBuf,
    /// Exactly N frames per bracket, in sorted order (default: group by capture time and
    /// exposure pattern; with --times, the number of times given). 2..=64.
    #[arg(long, value_name = "N")]
    pub group: Option<usize>,
    /// A new bracket starts where consecutive capture times (EXIF, 1 s resolution) are more
    /// than this many seconds apart. Seconds, >= 0, default 2. A new bracket also starts when
    /// an exposure time repeats one already in the bracket.
    #[arg(long, default_value_t = 2.0, value_name = "SECONDS")]
    pub gap: f64,
    /// Exposure times applied to every bracket, in sorted order (for photos without EXIF):
    /// 1/4,1,4. Implies --group with their count.
    #[arg(long)]
    pub times: Option<String>,
    /// Memory budget: brackets are merged two (or more) at once only when that many fit,
    /// estimating a bracket as its decoded frames in f32 times 4. Bytes with an optional
    /// suffix K, M, G (powers of 1024, "iB"/"B" optional). Default 4GiB.
    #[arg(long = "max-memory", default_value = "4GiB")]
    pub max_memory: String,
    /// Worker threads in all (default: all cores). Results do not depend on it.
    #[arg(long)]
    pub threads: Option<usize>,
    /// Parameter preset for every bracket (see `merge --help`).
    #[arg(long, value_enum)]
    pub preset: Option<crate::params::Preset>,
    /// TOML parameter file for every bracket (see `merge --help`).
    #[arg(long, value_name = "FILE.toml")]
    pub params: Option<PathBuf>,
    /// Skip alignment (tripod brackets).
    #[arg(long = "no-align")]
    pub no_align: bool,
    /// Keep the classic (non-deblurred) result.
    #[arg(long = "no-deblur")]
    pub no_deblur: bool,
    /// Seed for every random choice. Default 0.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Write 32-bit float EXR instead of half.
    #[arg(long)]
    pub float: bool,
    /// Merge only shard K of N (1-based, `K/N`, N <= 100000): the brackets whose first
    /// file's name (not its folder) hashes to K, so that N machines given 1/N .. N/N (a Slurm
    /// job array, GNU parallel, a Kubernetes indexed job) merge every bracket exactly once
    /// between them, each resumable as without it. Default: every bracket.
    #[arg(long, value_name = "K/N", value_parser = parse_shard)]
    pub shard: Option<Shard>,
}

/// `--shard K/N`: this run's part of the folder, K in 1..=N.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Shard {
    pub k: u32,
    pub n: u32,
}

impl Shard {
    /// Whether the bracket whose first file is `first` belongs to this shard: the CRC-32 of
    /// the file's name (UTF-8, lossy) modulo N, so the split depends on neither the folder's
    /// mount point nor the order or number of machines asking.
    pub fn holds(&self, first: &Path) -> bool {
        let name = first.file_name().unwrap_or_default().to_string_lossy();
        sharphdr::io::crc32(name.as_bytes()) % self.n == self.k - 1
    }
}

/// Parses `K/N` (1 <= K <= N <= 100000).
fn parse_shard(s: &str) -> Result<Shard, String> {
    let bad = || format!("{s:?}: expected K/N with 1 <= K <= N, such as 2/3");
    let (k, n) = s.split_once('/').ok_or_else(bad)?;
    let k: u32 = k.trim().parse().map_err(|_| bad())?;
    let n: u32 = n.trim().parse().map_err(|_| bad())?;
    if n == 0 || n > 100_000 || k == 0 || k > n {
        return Err(bad());
    }
    Ok(Shard { k, n })
}

/// One photo found in the folder.
#[derive(Clone, Debug)]
pub struct Photo {
    pub path: PathBuf,
    /// EXIF capture time, seconds since 1970 (no time zone).
    pub captured: Option<i64>,
    /// EXIF exposure time, seconds.
    pub exposure: Option<f64>,
}

/// Parses an EXIF date "YYYY:MM:DD HH:MM:SS" to seconds since 1970-01-01 00:00:00.
pub fn parse_exif_date(s: &str) -> Option<i64> {
    let s = s.trim();
    let (d, t) = s.split_once(' ')?;
    let dp: Vec<i64> = d
        .split([':', '-'])
        .map(|x| x.parse().ok())
        .collect::<Option<_>>()?;
    let tp: Vec<i64> = t
        .split(':')
        .map(|x| x.parse().ok())
        .collect::<Option<_>>()?;
    if dp.len() != 3 || tp.len() != 3 {
        return None;
    }
    let (y, m, day) = (dp[0], dp[1], dp[2]);
    if !(1..=12).contains(&m) || !(1..=31).contains(&day) {
        return None;
    }
    // days from civil (Howard Hinnant's algorithm)
    let y = if m <= 2 { y - 1 } else { y };
    let era = y.div_euclid(400);
    let yoe = y - era * 400;
    let mp = (m + 9) % 12;
    let doy = (153 * mp + 2) / 5 + day - 1;
    let doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
    let days = era * 146097 + doe - 719468;
    Some(days * 86400 + tp[0] * 3600 + tp[1] * 60 + tp[2])
}

/// Sorts photos by capture time (those without one last), then name.
pub fn sort_photos(p: &mut [Photo]) {
    p.sort_by(|a, b| {
        (a.captured.is_none(), a.captured, &a.path).cmp(&(
            b.captured.is_none(),
            b.captured,
            &b.path,
        ))
    });
}

/// Splits sorted photos into brackets: `group` frames each, or where the capture time jumps
/// by more than `gap_s` or an exposure time repeats one already in the bracket.
pub fn group_photos(photos: &[Photo], group: Option<usize>, gap_s: f64) -> Vec<Vec<Photo>> {
    if let Some(n) = group {
        return photos.chunks(n.max(1)).map(|c| c.to_vec()).collect();
    }
    let mut out: Vec<Vec<Photo>> = Vec::new();
    let mut cur: Vec<Photo> = Vec::new();
    for p in photos {
        let split = match cur.last() {
            None => false,
            Some(last) => {
                let gap = matches!((last.captured, p.captured),
                    (Some(a), Some(b)) if (b - a).abs() as f64 > gap_s);
                let repeat = p.exposure.is_some_and(|t| {
                    cur.iter()
                        .filter_map(|q| q.exposure)
                        .any(|u| (u - t).abs() <= 1e-6 * u.max(t))
                });
                gap || repeat
            }
        };
        if split {
            out.push(std::mem::take(&mut cur));
        }
        cur.push(p.clone());
    }
    if !cur.is_empty() {
        out.push(cur);
    }
    out
}

fn scan(dir: &Path) -> Result<Vec<Photo>, Failure> {
    let rd = std::fs::read_dir(dir)
        .map_err(|e| usage(format!("{}: cannot read the folder ({e})", dir.display())))?;
    let mut photos = Vec::new();
    for e in rd.flatten() {
        let path = e.path();
        let ext = path
            .extension()
            .and_then(|x| x.to_str())
            .map(|x| x.to_ascii_lowercase())
            .unwrap_or_default();
        if !["jpg", "jpeg", "png", "tif", "tiff"].contains(&ext.as_str()) || !path.is_file() {
            continue;
        }
        let (captured, exposure) = match std::fs::read(&path) {
            Ok(bytes) => match sharphdr::io::parse_exif(&bytes) {
                Ok(Some(r)) => (
                    r.info.datetime.as_deref().and_then(parse_exif_date),
                    match r.time {
                        sharphdr::io::ExifTime::Valid(t, _) => Some(t.0),
                        _ => None,
                    },
                ),
                _ => (None, None),
            },
            Err(_) => (None, None),
        };
        photos.push(Photo {
            path,
            captured,
            exposure,
        });
    }
    sort_photos(&mut photos);
    Ok(photos)
}

/// Decoded size of a bracket in f32 times 4 (the pipeline's working copies), bytes.
/// The peak memory of merging `frames` (the library's own estimate, classic merge, one frame
/// aligned at a time), from the files' headers; 0 when a header cannot be read (the merge
/// will then report that file).
fn estimate_bytes(frames: &[Photo]) -> u64 {
    let Some(first) = frames.first() else {
        return 0;
    };
    let Ok(h) = sharphdr::io::decode::probe(&first.path, &sharphdr::io::Limits::default()) else {
        return 0;
    };
    let shape = sharphdr::pipeline::Shape {
        width: h.width,
        height: h.height,
        channels: h.channels,
        bits: h.bits,
        frames: frames.len(),
    };
    sharphdr::pipeline::memory_need(&shape, false, 1)
}

fn mtime(p: &Path) -> Option<std::time::SystemTime> {
    std::fs::metadata(p).and_then(|m| m.modified()).ok()
}

/// Outputs exist (each written atomically, so whole), are not older than any input, and the
/// last one (`merge` writes its parameter file after everything else) is not older than the
/// others: a run interrupted after rewriting the image but before the parameter file leaves
/// an older parameter file behind and is not taken as complete.
fn complete(outputs: &[PathBuf], inputs: &[Photo]) -> bool {
    let newest_in = inputs.iter().filter_map(|p| mtime(&p.path)).max();
    let times: Option<Vec<std::time::SystemTime>> = outputs.iter().map(|o| mtime(o)).collect();
    let Some(times) = times else {
        return false;
    };
    let fresh = times
        .iter()
        .all(|&t| !matches!(newest_in, Some(i) if t < i));
    let last_is_newest = match times.split_last() {
        Some((last, rest)) => rest.iter().all(|t| t <= last),
        None => false,
    };
    fresh && last_is_newest
}

#[derive(Parser, Debug)]
#[command(name = "merge")]
struct MergeCli {
    #[command(flatten)]
    a: crate::merge::Args,
}

enum Outcome {
    Merged(f64),
    Skipped,
    Failed(String),
    /// Stopped by SIGINT / SIGTERM (nothing partial written; rerun to resume).
    Interrupted,
}

pub fn run(a: Args) -> Result<(), Failure> {
    if !a.dir.is_dir() {
        return Err(usage(format!("{}: not a folder", a.dir.display())));
    }
    if !(a.gap.is_finite() && a.gap >= 0.0) {
        return Err(usage(format!("--gap {}: expected seconds >= 0", a.gap)));
    }
    let max_memory = crate::bytes::parse_bytes(&a.max_memory).ok_or_else(|| {
        usage(format!(
            "--max-memory {:?}: expected a byte count such as 4GiB or 512M",
            a.max_memory
        ))
    })?;
    let times_n = match &a.times {
        Some(s) => Some(
            sharphdr::io::parse_times(s)
                .map_err(|e| usage(format!("--times: {e}")))?
                .len(),
        ),
        None => None,
    };
    let group = match (a.group, times_n) {
        (Some(g), _) if !(2..=64).contains(&g) => {
            return Err(usage(format!("--group {g}: expected 2..=64")))
        }
        (Some(g), Some(n)) if g != n => {
            return Err(usage(format!(
                "--group {g} but --times has {n} value(s); give one time per frame of a bracket"
            )))
        }
        (g, n) => g.or(n),
    };
    crate::init_threads(a.threads)?;
    std::fs::create_dir_all(&a.output)
        .map_err(|e| Failure::from(sharphdr::Error::io(&a.output, e)))?;
    let photos = scan(&a.dir)?;
    if photos.is_empty() {
        return Err(usage(format!(
            "{}: no photos (.jpg, .png, .tif) found",
            a.dir.display()
        )));
    }
    let all = group_photos(&photos, group, a.gap);
    let found = all.len();
    let brackets: Vec<Vec<Photo>> = match a.shard {
        Some(sh) => all.into_iter().filter(|b| sh.holds(&b[0].path)).collect(),
        None => all,
    };
    if let Some(sh) = a.shard {
        eprintln!(
            "batch: shard {}/{}: {} of {found} bracket(s)",
            sh.k,
            sh.n,
            brackets.len()
        );
    }
    let est = brackets
        .iter()
        .map(|b| estimate_bytes(b))
        .max()
        .unwrap_or(0)
        .max(1);
    let threads = rayon::current_num_threads();
    let at_once = ((max_memory / est) as usize)
        .clamp(1, threads.max(1))
        .min(brackets.len())
        .max(1);
    eprintln!(
        "batch: {} photo(s) in {} bracket(s); {} at once (largest bracket ~{} MiB of {} allowed)",
        photos.len(),
        brackets.len(),
        at_once,
        est >> 20,
        sharphdr::pipeline::format_bytes(max_memory)
    );

    let outcomes: Vec<Mutex<Option<Outcome>>> = brackets.iter().map(|_| Mutex::new(None)).collect();
    let next = AtomicUsize::new(0);
    let work = || loop {
        let i = next.fetch_add(1, Ordering::SeqCst);
        if i >= brackets.len() || crate::signal::cancel().is_cancelled() {
            break;
        }
        let o = process(&a, &brackets[i], max_memory / at_once as u64);
        *outcomes[i].lock().unwrap() = Some(o);
    };
    std::thread::scope(|s| {
        for _ in 0..at_once {
            s.spawn(work);
        }
    });

    let (mut ok, mut skipped, mut failed) = (0, 0, 0);
    let mut lines = Vec::new();
    for (b, o) in brackets.iter().zip(outcomes) {
        let names: Vec<String> = b
            .iter()
            .map(|p| {
                p.path
                    .file_name()
                    .unwrap_or_default()
                    .to_string_lossy()
                    .into_owned()
            })
            .collect();
        let out = out_path(&a.output, b);
        let out = out.file_name().unwrap_or_default().to_string_lossy();
        match o.into_inner().unwrap().unwrap_or_else(|| {
            if crate::signal::cancel().is_cancelled() {
                Outcome::Interrupted
            } else {
                Outcome::Failed("not run".into())
            }
        }) {
            Outcome::Merged(s) => {
                ok += 1;
                lines.push(format!(
                    "  ok       {out}  ({} frames: {})  {s:.1} s",
                    b.len(),
                    names.join(" ")
                ));
            }
            Outcome::Interrupted => {
                lines.push(format!("  stopped  {out}  (interrupted; rerun to resume)"));
            }
            Outcome::Skipped => {
                skipped += 1;
                lines.push(format!("  skipped  {out}  (outputs complete)"));
            }
            Outcome::Failed(why) => {
                failed += 1;
                lines.push(format!(
                    "  FAILED   {out}  ({} frames: {}): {why}",
                    b.len(),
                    names.join(" ")
                ));
            }
        }
    }
    println!(
        "batch summary: {} bracket(s): {ok} merged, {skipped} skipped (already complete), {failed} failed",
        brackets.len()
    );
    for l in lines {
        println!("{l}");
    }
    crate::signal::check()?;
    if failed > 0 {
        return Err(Failure {
            code: 1,
            error: anyhow::anyhow!(
                "{failed} of {} bracket(s) failed (see the summary)",
                brackets.len()
            ),
        });
    }
    Ok(())
}

fn out_path(dir: &Path, b: &[Photo]) -> PathBuf {
    let stem = b[0].path.file_stem().unwrap_or_default();
    dir.join(stem).with_extension("exr")
}

/// Merges one bracket within `budget` bytes (`merge --max-memory`).
fn process(a: &Args, b: &[Photo], budget: u64) -> Outcome {
    let out = out_path(&a.output, b);
    let preview = out.with_extension("jpg");
    let params = crate::params::params_path(&out);
    // the parameter file last: see `complete`
    if complete(&[out.clone(), preview.clone(), params], b) {
        return Outcome::Skipped;
    }
    let mut argv: Vec<std::ffi::OsString> = vec!["merge".into(), "--quiet".into()];
    argv.push("--max-memory".into());
    argv.push(budget.to_string().into());
    for p in b {
        argv.push(p.path.clone().into());
    }
    argv.push("-o".into());
    argv.push(out.into());
    argv.push("--preview".into());
    argv.push(preview.into());
    if let Some(t) = &a.times {
        argv.push("--times".into());
        argv.push(t.into());
    }
    if let Some(p) = a.preset {
        argv.push("--preset".into());
        argv.push(format!("{p:?}").to_lowercase().into());
    }
    if let Some(p) = &a.params {
        argv.push("--params".into());
        argv.push(p.clone().into());
    }
    if let Some(s) = a.seed {
        argv.push("--seed".into());
        argv.push(s.to_string().into());
    }
    for (on, flag) in [
        (a.no_align, "--no-align"),
        (a.no_deblur, "--no-deblur"),
        (a.float, "--float"),
    ] {
        if on {
            argv.push(flag.into());
        }
    }
    let cli = match MergeCli::try_parse_from(argv) {
        Ok(c) => c,
        Err(e) => return Outcome::Failed(e.to_string().lines().next().unwrap_or("").to_string()),
    };
    let t0 = Instant::now();
    let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| crate::merge::run(cli.a)));
    match r {
        Ok(Ok(())) => Outcome::Merged(t0.elapsed().as_secs_f64()),
        Ok(Err(f)) if f.code >= 128 => Outcome::Interrupted,
        Ok(Err(f)) => {
            let mut m = f.error.to_string();
            for c in f.error.chain().skip(1) {
                m.push_str(&format!(": {c}"));
            }
            Outcome::Failed(m)
        }
        Err(p) => Outcome::Failed(format!(
            "internal error: {}",
            p.downcast_ref::<String>()
                .cloned()
                .or_else(|| p.downcast_ref::<&str>().map(|s| s.to_string()))
                .unwrap_or_default()
        )),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ph(name: &str, captured: Option<i64>, exposure: Option<f64>) -> Photo {
        Photo {
            path: PathBuf::from(name),
            captured,
            exposure,
        }
    }

    fn names(g: &[Vec<Photo>]) -> Vec<Vec<String>> {
        g.iter()
            .map(|b| b.iter().map(|p| p.path.display().to_string()).collect())
            .collect()
    }

    #[test]
    fn exif_dates() {
        assert_eq!(parse_exif_date("1970:01:01 00:00:00"), Some(0));
        assert_eq!(parse_exif_date("2000:03:01 00:00:01"), Some(951_868_801));
        assert_eq!(parse_exif_date("2024:13:01 00:00:00"), None);
        assert_eq!(parse_exif_date("garbage"), None);
    }

    #[test]
    fn groups_by_time_gap_and_repeated_exposure() {
        let mut p = vec![
            // bracket 1: three exposures within 1 s
            ph("c.jpg", Some(101), Some(4.0)),
            ph("a.jpg", Some(100), Some(0.25)),
            ph("b.jpg", Some(100), Some(1.0)),
            // bracket 2 follows at once (no gap) but repeats 1/4: new bracket
            ph("d.jpg", Some(102), Some(0.25)),
            ph("e.jpg", Some(102), Some(1.0)),
            // bracket 3: a 10 s gap, with a new exposure pattern
            ph("f.jpg", Some(112), Some(2.0)),
            ph("g.jpg", Some(113), Some(8.0)),
        ];
        sort_photos(&mut p);
        let g = group_photos(&p, None, 2.0);
        assert_eq!(
            names(&g),
            vec![
                vec!["a.jpg", "b.jpg", "c.jpg"],
                vec!["d.jpg", "e.jpg"],
                vec!["f.jpg", "g.jpg"]
            ]
        );
        // a larger gap allowance merges brackets 2 and 3 (no exposure repeats between them)
        assert_eq!(group_photos(&p, None, 20.0).len(), 2);
        // --group N ignores time and exposure
        assert_eq!(
            names(&group_photos(&p, Some(3), 2.0))[1],
            vec!["d.jpg", "e.jpg", "f.jpg"]
        );
    }

    #[test]
    fn complete_only_when_the_last_output_is_newest_and_fresh() {
        use std::time::{Duration, SystemTime};
        let d = tempfile::tempdir().unwrap();
        let at = |name: &str, secs: u64| -> PathBuf {
            let p = d.path().join(name);
            std::fs::write(&p, b"x").unwrap();
            let f = std::fs::File::options().write(true).open(&p).unwrap();
            f.set_modified(SystemTime::UNIX_EPOCH + Duration::from_secs(1_000_000 + secs))
                .unwrap();
            p
        };
        let input = Photo {
            path: at("in.jpg", 0),
            captured: None,
            exposure: None,
        };
        let ins = [input];
        let (exr, jpg, toml) = (at("o.exr", 10), at("o.jpg", 11), at("o.params.toml", 12));
        assert!(complete(&[exr.clone(), jpg.clone(), toml.clone()], &ins));
        // an interrupted rerun rewrote the image but not the parameter file
        at("o.exr", 13);
        assert!(!complete(&[exr.clone(), jpg.clone(), toml.clone()], &ins));
        at("o.params.toml", 14);
        assert!(complete(&[exr.clone(), jpg.clone(), toml.clone()], &ins));
        // an input newer than the outputs
        at("in.jpg", 20);
        assert!(!complete(&[exr.clone(), jpg.clone(), toml.clone()], &ins));
        at("in.jpg", 0);
        std::fs::remove_file(&jpg).unwrap();
        assert!(!complete(&[exr, jpg, toml], &ins));
    }

    #[test]
    fn shards_parse_and_partition() {
        assert_eq!(parse_shard("2/3"), Ok(Shard { k: 2, n: 3 }));
        for bad in ["0/3", "4/3", "3", "a/3", "1/0", "-1/3", "1/3/4", ""] {
            assert!(parse_shard(bad).is_err(), "{bad}");
        }
        // every name in exactly one shard, independent of the folder
        let shards: Vec<Shard> = (1..=3).map(|k| Shard { k, n: 3 }).collect();
        for i in 0..200 {
            let name = format!("IMG_{i:04}.jpg");
            let owners: Vec<u32> = shards
                .iter()
                .filter(|s| s.holds(Path::new(&name)))
                .map(|s| s.k)
                .collect();
            assert_eq!(owners.len(), 1, "{name}: {owners:?}");
            let elsewhere = Path::new("/mnt/node7/photos").join(&name);
            assert!(shards[owners[0] as usize - 1].holds(&elsewhere));
        }
        assert!(Shard { k: 1, n: 1 }.holds(Path::new("x.jpg")));
    }

    #[test]
    fn byte_counts() {
        assert_eq!(crate::bytes::parse_bytes("4GiB"), Some(4 << 30));
        assert_eq!(crate::bytes::parse_bytes("512M"), Some(512 << 20));
        assert_eq!(crate::bytes::parse_bytes("1000"), Some(1000));
        assert_eq!(crate::bytes::parse_bytes("lots"), None);
        assert_eq!(crate::bytes::parse_bytes("0"), None);
    }
}
