//! Parsing exposure-time lists such as `1/30,1/8,0.5`.
use crate::bracket::Seconds;
use crate::error::{Error, Result};

/// Parses a comma-separated list of exposure times in seconds.
///
/// Each item is a fraction (`1/30`), a decimal (`0.5`, `.25`, `1e-3`) or an integer (`2`);
/// whitespace around items and around the `/` is ignored. Every value must be finite and
/// strictly positive. Errors ([`Error::InvalidParameter`]) name the offending item (1-based)
/// and what was expected: empty items (`1/30,,0.5`), unparsable text, zero or negative
/// values, NaN or infinity, zero denominators.
pub fn parse_times(s: &str) -> Result<Vec<Seconds>> {
    if s.trim().is_empty() {
        return Err(Error::InvalidParameter(
            "the list of exposure times is empty; expected comma-separated seconds such as \
             1/30,1/8,0.5"
                .into(),
        ));
    }
    s.split(',')
        .enumerate()
        .map(|(i, item)| parse_one(item.trim()).map_err(|why| bad(i, item, &why)))
        .collect()
}

fn bad(i: usize, item: &str, why: &str) -> Error {
    Error::InvalidParameter(format!(
        "item {} ({:?}): {why}; expected a positive number of seconds such as 1/30, 0.5 or 2",
        i + 1,
        item.trim()
    ))
}

fn parse_num(t: &str) -> std::result::Result<f64, String> {
    let t = t.trim();
    if t.is_empty() {
        return Err("missing number".into());
    }
    // Rust's parser accepts "inf", "nan" and "infinity"; refuse them explicitly below.
    t.parse::<f64>()
        .map_err(|_| format!("{t:?} is not a number"))
}

fn parse_one(item: &str) -> std::result::Result<Seconds, String> {
    if item.is_empty() {
        return Err("empty item".into());
    }
    let v = match item.split_once('/') {
        Some((num, den)) => {
            let n = parse_num(num)?;
            let d = parse_num(den)?;
            if d == 0.0 {
                return Err("zero denominator".into());
            }
            if !n.is_finite() || !d.is_finite() {
                return Err("not a finite number".into());
            }
            n / d
        }
        None => parse_num(item)?,
    };
    if v.is_nan() || v.is_infinite() {
        return Err("not a finite number".into());
    }
    if v <= 0.0 {
        return Err("not positive".into());
    }
    Ok(Seconds(v))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ok(s: &str) -> Vec<f64> {
        parse_times(s).unwrap().into_iter().map(|t| t.0).collect()
    }

    #[test]
    fn fractions_decimals_integers_whitespace() {
        assert_eq!(ok("1/30,1/8,0.5"), vec![1.0 / 30.0, 0.125, 0.5]);
        assert_eq!(ok(" 2 , 1 / 4 ,\t.25e1 "), vec![2.0, 0.25, 2.5]);
        assert_eq!(ok("8"), vec![8.0]);
        assert_eq!(ok("1.5/3"), vec![0.5]);
    }

    #[test]
    fn errors_name_the_item() {
        for (s, item, why) in [
            ("1/30,,0.5", "item 2", "empty item"),
            ("1/30,abc", "item 2", "not a number"),
            ("0", "item 1", "not positive"),
            ("1,-0.5", "item 2", "not positive"),
            ("1/0", "item 1", "zero denominator"),
            ("nan", "item 1", "not a finite number"),
            ("inf,1", "item 1", "not a finite number"),
            ("1/inf", "item 1", "not a finite number"),
            ("1/", "item 1", "missing number"),
            ("1,2,", "item 3", "empty item"),
            ("", "empty", "exposure times"),
        ] {
            let e = parse_times(s).unwrap_err();
            assert!(matches!(e, Error::InvalidParameter(_)), "{s}");
            let m = e.to_string();
            assert!(m.contains(item) && m.contains(why), "{s:?} -> {m}");
        }
    }
}
