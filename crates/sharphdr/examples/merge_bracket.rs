//! Merges the shipped sample bracket (`samples/stilllife`: five PNG frames one stop apart,
//! their times in `times.txt`) into an HDR image, as `sharphdr merge` does by default
//! ([`Params::default`]: align, recover the response, merge, deblur).
//!
//! ```text
//! cargo run --release -p sharphdr --example merge_bracket [-- PRESET [OUT.exr]]
//! ```
//!
//! PRESET is fast, balanced (the default) or best; OUT defaults to `stilllife.exr` in the
//! system's temporary folder.
use sharphdr::progress::Event;
use sharphdr::{io, Preset};
use std::path::{Path, PathBuf};

fn main() -> Result<(), sharphdr::Error> {
    let mut args = std::env::args().skip(1);
    let preset = match args.next() {
        Some(name) => name.parse::<Preset>()?,
        None => Preset::default(),
    };
    let out = args
        .next()
        .map(PathBuf::from)
        .unwrap_or_else(|| std::env::temp_dir().join("stilllife.exr"));

    let sample = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../samples/stilllife");
    let paths: Vec<PathBuf> = (0..5)
        .map(|i| sample.join(format!("frame{i}.png")))
        .collect();
    // PNGs carry no EXIF: the exposure times are given
    let text = std::fs::read_to_string(sample.join("times.txt"))
        .map_err(|e| sharphdr::Error::io(sample.join("times.txt"), e))?;
    let times = io::parse_times(text.trim())?;
    let bracket = io::load_bracket(&paths, Some(&times))?;
    println!(
        "{} frames of {}x{}, exposures {:?} s",
        bracket.len(),
        bracket.width(),
        bracket.height(),
        bracket.exposures()
    );

    let params = preset.params();
    let rec = sharphdr::reconstruct(bracket, &params, &mut |e| {
        if let Event::Finish { stage, ms } = e {
            println!("{:>10}: {ms:.0} ms", stage.name());
        }
    })?;
    for w in &rec.warnings {
        println!("warning: {w}");
    }
    if let Some((change, rejected)) = rec.deblur_check {
        println!(
            "deblurring ({preset} preset): low frequencies moved {change:.3} stops{}",
            if rejected {
                ", rejected: the merge is kept"
            } else {
                ""
            }
        );
    }
    io::write_radiance(&out, &rec.radiance, &io::WriteOptions::default())?;
    println!("wrote {}", out.display());
    Ok(())
}
