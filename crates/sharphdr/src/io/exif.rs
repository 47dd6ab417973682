//! EXIF: exposure time, aperture, ISO, camera and lens, orientation, from JPEG (APP1), TIFF (IFD0 and the
//! Exif IFD) and PNG (`eXIf` chunk), read with `kamadak-exif`.
use crate::bracket::{ExifInfo, Seconds, TimeSource};

/// The longest exposure time accepted from EXIF, in seconds (1 hour). Longer values are taken
/// as corrupt metadata (e.g. `1e9 s`), not as a photograph.
pub const MAX_EXIF_EXPOSURE_S: f64 = 3600.0;

/// What EXIF says about a frame's exposure time.
#[derive(Clone, Debug, PartialEq)]
pub enum ExifTime {
    /// Neither ExposureTime nor ShutterSpeedValue is present (or there is no EXIF at all).
    Missing,
    /// A usable time, in seconds, and the tag it came from.
    Valid(Seconds, TimeSource),
    /// A tag is present but its value cannot be an exposure time; the text says which tag and
    /// why (zero, negative, NaN, zero denominator, longer than [`MAX_EXIF_EXPOSURE_S`]).
    Invalid(String),
}

/// Everything sharphdr reads from a file's EXIF.
#[derive(Clone, Debug, PartialEq)]
pub struct ExifRecord {
    /// Camera metadata; `exposure_time` is set only when [`ExifRecord::time`] is valid, and
    /// `f_number` / `iso` only when positive and finite (otherwise they are ignored).
    pub info: ExifInfo,
    /// The exposure time: ExposureTime, else ShutterSpeedValue (APEX, `t = 2^-v`).
    pub time: ExifTime,
}

/// Parses the EXIF held in a JPEG, TIFF or PNG file's bytes.
///
/// Returns `Ok(None)` when the file has no EXIF, `Err(text)` when EXIF is present but
/// unreadable (the caller decides whether that matters: it does not when `--times` is given).
pub fn parse_exif(bytes: &[u8]) -> std::result::Result<Option<ExifRecord>, String> {
    let mut cursor = std::io::Cursor::new(bytes);
    // Tolerate minor structural errors (e.g. a dangling next-IFD offset, as piexif writes):
    // keep every field that could be read.
    let mut reader = exif::Reader::new();
    reader.continue_on_error(true);
    let exif = match reader
        .read_from_container(&mut cursor)
        .or_else(|e| e.distill_partial_result(|_errors| {}))
    {
        Ok(e) => e,
        Err(exif::Error::NotFound(_)) => return Ok(None),
        Err(e) => return Err(format!("unreadable EXIF ({e})")),
    };
    Ok(Some(record_from(&exif)))
}

fn field(exif: &exif::Exif, tag: exif::Tag) -> Option<&exif::Value> {
    exif.get_field(tag, exif::In::PRIMARY).map(|f| &f.value)
}

fn text(exif: &exif::Exif, tag: exif::Tag) -> Option<String> {
    match field(exif, tag)? {
        exif::Value::Ascii(v) => {
            let s: Vec<String> = v
                .iter()
                .map(|b| {
                    String::from_utf8_lossy(b)
                        .trim_matches(['\0', ' '])
                        .to_string()
                })
                .filter(|s| !s.is_empty())
                .collect();
            (!s.is_empty()).then(|| s.join(" "))
        }
        _ => None,
    }
}

/// The first number of a field as f64, or why it is not one (zero denominators).
fn number(v: &exif::Value) -> Option<std::result::Result<f64, String>> {
    use exif::Value as V;
    Some(match v {
        V::Rational(r) => {
            let r = r.first()?;
            if r.denom == 0 {
                Err(format!("{}/{} has a zero denominator", r.num, r.denom))
            } else {
                Ok(r.num as f64 / r.denom as f64)
            }
        }
        V::SRational(r) => {
            let r = r.first()?;
            if r.denom == 0 {
                Err(format!("{}/{} has a zero denominator", r.num, r.denom))
            } else {
                Ok(r.num as f64 / r.denom as f64)
            }
        }
        V::Short(s) => Ok(*s.first()? as f64),
        V::Long(s) => Ok(*s.first()? as f64),
        V::SShort(s) => Ok(*s.first()? as f64),
        V::SLong(s) => Ok(*s.first()? as f64),
        V::Float(s) => Ok(*s.first()? as f64),
        V::Double(s) => Ok(*s.first()?),
        _ => return None,
    })
}

fn positive(exif: &exif::Exif, tag: exif::Tag) -> Option<f64> {
    match number(field(exif, tag)?)? {
        Ok(v) if v.is_finite() && v > 0.0 => Some(v),
        _ => None,
    }
}

fn check_time(tag: &str, t: f64, shown: &str) -> std::result::Result<f64, String> {
    if t.is_nan() || t <= 0.0 {
        Err(format!(
            "EXIF {tag} {shown} is not a positive exposure time"
        ))
    } else if t > MAX_EXIF_EXPOSURE_S {
        Err(format!(
            "EXIF {tag} {shown} is longer than {MAX_EXIF_EXPOSURE_S} s (corrupt metadata?)"
        ))
    } else {
        Ok(t)
    }
}

fn exposure(exif: &exif::Exif) -> ExifTime {
    if let Some(v) = field(exif, exif::Tag::ExposureTime) {
        return match number(v) {
            None => ExifTime::Invalid("EXIF ExposureTime is not a number".into()),
            Some(Err(why)) => ExifTime::Invalid(format!("EXIF ExposureTime {why}")),
            Some(Ok(t)) => match check_time("ExposureTime", t, &format!("{t} s")) {
                Ok(t) => ExifTime::Valid(Seconds(t), TimeSource::ExifExposureTime),
                Err(e) => ExifTime::Invalid(e),
            },
        };
    }
    if let Some(v) = field(exif, exif::Tag::ShutterSpeedValue) {
        return match number(v) {
            None => ExifTime::Invalid("EXIF ShutterSpeedValue is not a number".into()),
            Some(Err(why)) => ExifTime::Invalid(format!("EXIF ShutterSpeedValue {why}")),
            Some(Ok(apex)) => {
                let t = (-apex).exp2();
                match check_time("ShutterSpeedValue", t, &format!("{apex} (APEX, {t} s)")) {
                    Ok(t) => ExifTime::Valid(Seconds(t), TimeSource::ExifShutterSpeed),
                    Err(e) => ExifTime::Invalid(e),
                }
            }
        };
    }
    ExifTime::Missing
}

fn record_from(exif: &exif::Exif) -> ExifRecord {
    use exif::Tag;
    let time = exposure(exif);
    let info = ExifInfo {
        make: text(exif, Tag::Make),
        model: text(exif, Tag::Model),
        lens: text(exif, Tag::LensModel),
        datetime: text(exif, Tag::DateTimeOriginal).or_else(|| text(exif, Tag::DateTime)),
        exposure_time: match &time {
            ExifTime::Valid(t, _) => Some(t.0),
            _ => None,
        },
        f_number: positive(exif, Tag::FNumber),
        iso: positive(exif, Tag::PhotographicSensitivity).or_else(|| positive(exif, Tag::ISOSpeed)),
        orientation: field(exif, Tag::Orientation)
            .and_then(number)
            .and_then(|v| v.ok())
            .filter(|v| v.fract() == 0.0 && crate::io::orient::is_valid(*v as u16))
            .map(|v| v as u16),
    };
    ExifRecord { info, time }
}

#[cfg(test)]
mod tests {
    use super::*;

    const FROB: &str = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../../shared/data/brackets/frobisher_001/IMG_2600.jpg"
    );

    #[test]
    fn reads_a_real_canon_jpeg() {
        let Ok(bytes) = std::fs::read(FROB) else {
            return; // shared data not present on this machine
        };
        let r = parse_exif(&bytes).unwrap().unwrap();
        assert_eq!(
            r.time,
            ExifTime::Valid(Seconds(0.125), TimeSource::ExifExposureTime)
        );
        assert_eq!(r.info.f_number, Some(8.0));
        assert_eq!(r.info.iso, Some(100.0));
        assert!(r.info.model.as_deref().unwrap_or("").contains("5D Mark II"));
    }

    #[test]
    fn png_without_exif_is_none() {
        let png = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../../shared/data/brackets/memorial/memorial0061.png"
        );
        let Ok(bytes) = std::fs::read(png) else {
            return; // shared data not present on this machine
        };
        assert_eq!(parse_exif(&bytes), Ok(None));
    }
}
