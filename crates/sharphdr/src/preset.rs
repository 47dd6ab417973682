//! Presets: named trade-offs of time against quality for the whole pipeline, and the
//! defaults. [`Params::default`] is [`Preset::Balanced`], what the command line does when
//! given no options (align, recover the response, merge, deblur); its `--preset` is
//! [`Preset::params`].

use crate::align::AlignParams;
use crate::deblur::DeblurParams;
use crate::pipeline::Params;
use crate::response::ResponseParams;

/// A named setting of every stage's parameters.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Hash)]
pub enum Preset {
    /// Two deblur iterations on a 256 px crop, shorter solves, 500 response samples.
    Fast,
    /// The stages' own defaults ([`AlignParams::default`], [`ResponseParams::default`],
    /// [`DeblurParams::default`]).
    #[default]
    Balanced,
    /// The balanced deblurring with 24 final green steps instead of 12 and 2000 response
    /// samples: more time where it did not measure worse (see `docs/tuning.md`).
    Best,
}

impl Preset {
    /// Every preset, fastest first.
    pub const ALL: [Preset; 3] = [Preset::Fast, Preset::Balanced, Preset::Best];

    /// The preset's name: `fast`, `balanced` or `best`.
    pub fn name(self) -> &'static str {
        match self {
            Preset::Fast => "fast",
            Preset::Balanced => "balanced",
            Preset::Best => "best",
        }
    }

    /// The preset of a name ([`Preset::name`]); `None` for any other text.
    pub fn from_name(name: &str) -> Option<Preset> {
        Preset::ALL.into_iter().find(|p| p.name() == name)
    }

    /// The alignment parameters of this preset (the same for all).
    pub fn align(self) -> AlignParams {
        AlignParams::default()
    }

    /// The response-recovery parameters of this preset.
    pub fn response(self) -> ResponseParams {
        let mut r = ResponseParams::default();
        match self {
            Preset::Fast => r.samples = 500,
            Preset::Balanced => {}
            Preset::Best => r.samples = 2000,
        }
        r
    }

    /// The deblurring parameters of this preset.
    pub fn deblur(self) -> DeblurParams {
        let mut d = DeblurParams::default();
        match self {
            Preset::Fast => {
                d.max_iterations = 2;
                d.crop_size = 256;
                d.latent_iterations = 15;
                d.final_iterations = 10;
                d.final_colour_iterations = 1;
                d.kernel_iterations = 40;
            }
            Preset::Balanced => {}
            Preset::Best => d.final_iterations = 24,
        }
        d
    }

    /// The pipeline parameters of this preset: every stage on (alignment, response recovery,
    /// merge and joint deblurring), the reference the middle exposure, nothing given (motions,
    /// response, kernels), no memory budget.
    pub fn params(self) -> Params {
        Params {
            reference: None,
            no_align: false,
            alignment_in: None,
            alignment_checks: None,
            align: self.align(),
            response: self.response(),
            response_in: None,
            deblur: Some(self.deblur()),
            kernels_in: None,
            max_memory: None,
        }
    }
}

impl std::fmt::Display for Preset {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Preset {
    type Err = crate::Error;
    fn from_str(s: &str) -> crate::Result<Preset> {
        Preset::from_name(s).ok_or_else(|| {
            crate::Error::InvalidParameter(format!(
                "unknown preset {s:?} (expected fast, balanced or best)"
            ))
        })
    }
}

/// [`Preset::Balanced`]: what the command line does by default. For the classic merge
/// (no deblurring) set `deblur: None`.
impl Default for Params {
    fn default() -> Params {
        Preset::Balanced.params()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_balanced_is_the_default() {
        for p in Preset::ALL {
            assert_eq!(p.name().parse::<Preset>().unwrap(), p);
        }
        assert!("quick".parse::<Preset>().unwrap_err().is_usage());
        let d = Params::default();
        assert_eq!(Preset::default(), Preset::Balanced);
        assert_eq!(d.deblur, Some(DeblurParams::default()));
        assert_eq!(d.response, ResponseParams::default());
        assert!(!d.no_align && d.max_memory.is_none() && d.reference.is_none());
    }

    #[test]
    fn presets_differ_where_documented() {
        let (f, b, x) = (Preset::Fast, Preset::Balanced, Preset::Best);
        assert_eq!((f.response().samples, x.response().samples), (500, 2000));
        assert_eq!(f.deblur().max_iterations, 2);
        assert_eq!(f.deblur().crop_size, 256);
        assert_eq!(x.deblur().final_iterations, 24);
        assert_eq!(
            DeblurParams {
                final_iterations: b.deblur().final_iterations,
                ..x.deblur()
            },
            b.deblur()
        );
    }
}
