//! The command line's way out of a library error or warning. The library describes the data
//! (no exposure time in a file, a bracket over the memory budget, a frame over the pixel
//! limit) and says what could change ([`sharphdr::Error::remedy`]); this names the flag.
use sharphdr::error::Remedy;

/// The flag that gets past an error of this remedy.
pub fn for_remedy(r: Remedy) -> &'static str {
    match r {
        Remedy::GiveTimes => "pass --times",
        Remedy::RaisePixelLimit => "raise it with --max-pixels",
        Remedy::RaiseMemoryBudget {
            or_no_deblur: false,
        } => "raise it with --max-memory",
        Remedy::RaiseMemoryBudget { or_no_deblur: true } => {
            "raise the budget with --max-memory, or pass --no-deblur"
        }
    }
}

/// A library error with the command line's hint appended to its message (the source chain
/// kept).
#[derive(Debug)]
struct Hinted {
    error: sharphdr::Error,
    hint: &'static str,
}

impl std::fmt::Display for Hinted {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}; {}", self.error, self.hint)
    }
}

impl std::error::Error for Hinted {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        std::error::Error::source(&self.error)
    }
}

/// `error` with the flag that gets past it, where it is a library error with a remedy
/// (others unchanged). Call after the exit code was taken from it.
pub fn add(error: anyhow::Error) -> anyhow::Error {
    let Some(hint) = error
        .downcast_ref::<sharphdr::Error>()
        .and_then(|e| e.remedy())
        .map(for_remedy)
    else {
        return error;
    };
    // only a bare library error (a context around it keeps its own message)
    if error.chain().count() != error.downcast_ref::<sharphdr::Error>().map_or(0, chain_len) {
        return error;
    }
    match error.downcast::<sharphdr::Error>() {
        Ok(e) => anyhow::Error::new(Hinted { error: e, hint }),
        Err(error) => error,
    }
}

fn chain_len(e: &sharphdr::Error) -> usize {
    std::iter::successors(Some(e as &dyn std::error::Error), |e| e.source()).count()
}

/// A library warning with the flag that changes it: deblurring skipped for the memory
/// budget names `--max-memory`.
pub fn warning(w: String) -> String {
    if w.starts_with("deblurring skipped:") {
        format!("{w} (raise --max-memory to deblur)")
    } else {
        w
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hints_are_added_to_library_errors_with_a_remedy() {
        let e = sharphdr::Error::input("a.jpg", "no exposure time in EXIF of a.jpg");
        assert_eq!(
            add(e.into()).to_string(),
            "a.jpg: no exposure time in EXIF of a.jpg; pass --times"
        );
        let e = sharphdr::Error::Bracket(
            "3 frames need about 9 MiB, above the memory budget of 1 MiB".into(),
        );
        assert!(add(e.into())
            .to_string()
            .ends_with("; raise it with --max-memory"));
        let e = sharphdr::Error::Bracket("sizes differ".into());
        assert_eq!(add(e.into()).to_string(), "sizes differ");
        let e = anyhow::Error::from(sharphdr::Error::Bracket(
            "above the memory budget of 1 MiB".into(),
        ))
        .context("batch");
        assert_eq!(add(e).to_string(), "batch");
        assert!(warning("deblurring skipped: it needs".into()).contains("--max-memory"));
        assert_eq!(warning("other".into()), "other");
    }
}
