//! Parsing exposure-time lists such as `1/30,1/8,0.5`.
use crate::bracket::Seconds;
use crate::error::Result;

/// Parses a comma-separated list of seconds (`1/30`, `0.5`, `2`).
pub fn parse_times(s: &str) -> Result<Vec<Seconds>> {
    let _ = s;
    todo!("io helper")
}
