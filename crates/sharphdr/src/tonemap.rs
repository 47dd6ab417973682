//! Display previews of radiance: tone-mapping operators, display encodings, and checks for
//! non-finite pixels.
//!
//! Two operators, both on luminance with colour ratios kept:
//! - [`reinhard`]: Reinhard et al. (2002) global curve `L (1 + L / L_w^2) / (1 + L)` with a
//!   white point. Good for moderate dynamic range; flattens and washes out scenes with a
//!   window or a sky many stops above the interior.
//! - [`durand`]: Durand & Dorsey (2002), "Fast bilateral filtering for the display of HDR
//!   images": log luminance split by an edge-preserving (bilateral) filter into a base layer,
//!   whose contrast is compressed, and a detail layer, which is kept. The bilateral filter is
//!   the bilateral grid of Paris & Durand (2006): cost linear in the pixel count, independent
//!   of the spatial sigma.
//!
//! Each operator returns a display-referred linear [`Image`] (values in `[0, 1]`, more is
//! clipped by the encoders); [`encode_u8`] and [`encode_u16`] apply the display encoding
//! ([`Encoding`]: sRGB or a pure power gamma). [`preview`] is the default used for previews:
//! the local operator, which keeps both the interior and the highlights of high-contrast
//! scenes readable (compared by eye on the evaluation scenes: Desk, Grace Cathedral, Mt Tam,
//! Still Life, memorial).
//!
//! Non-finite radiance (NaN, +-Inf) is never silently produced by the library's own stages,
//! but may be in files from elsewhere: [`find_nonfinite`] names such pixels and
//! [`clean_nonfinite`] replaces them with 0. The operators themselves treat non-finite and
//! negative values as black, so a preview never fails.
use crate::image::{Image, Plane};
use rayon::prelude::*;

/// Parameters of [`reinhard`].
#[derive(Clone, Debug, PartialEq)]
pub struct ReinhardParams {
    /// Key: the display value of the log-average luminance. Default 0.18, range (0, 1].
    pub key: f64,
    /// White point as a percentile of scaled luminance that maps to 1. Default 99.5, range
    /// (0, 100].
    pub white_percentile: f64,
    /// Exposure compensation in stops applied before the curve. Default 0, range any.
    pub exposure_stops: f64,
}

impl Default for ReinhardParams {
    fn default() -> Self {
        ReinhardParams {
            key: 0.18,
            white_percentile: 99.5,
            exposure_stops: 0.0,
        }
    }
}

/// Parameters of [`durand`] (the local operator).
#[derive(Clone, Debug, PartialEq)]
pub struct LocalParams {
    /// Contrast left to the base layer after compression, in stops (log2 of the ratio between
    /// the base's bright and dark percentiles). Smaller flattens more. Default 5, range
    /// (0, 20]. Scenes whose base is already within this range are not compressed.
    pub base_contrast_stops: f64,
    /// Spatial sigma of the bilateral filter as a fraction of the larger image dimension.
    /// Default 0.02 (Durand & Dorsey), range (0, 0.5].
    pub sigma_spatial: f64,
    /// Range sigma of the bilateral filter in log10 luminance. Default 0.4 (Durand & Dorsey),
    /// range (0, 5].
    pub sigma_range: f64,
    /// Gain on the detail layer (1 keeps the detail as it is). Default 1.2, range [0, 4].
    pub detail: f64,
    /// Colour saturation exponent on the ratios `C / L` (1 keeps them). Default 1, range
    /// [0, 2].
    pub saturation: f64,
    /// Percentile of the base layer that maps to display white (before the detail is added
    /// back). Default 99, range (0, 100].
    pub white_percentile: f64,
    /// Percentile of the base layer taken as its dark end when measuring its contrast.
    /// Default 1, range [0, white_percentile).
    pub black_percentile: f64,
    /// Display value of the base's white percentile. Default 0.9, range (0, 1].
    pub white_level: f64,
    /// Exposure compensation in stops applied after compression. Default 0, range any.
    pub exposure_stops: f64,
}

impl Default for LocalParams {
    fn default() -> Self {
        LocalParams {
            base_contrast_stops: 5.0,
            sigma_spatial: 0.02,
            sigma_range: 0.4,
            detail: 1.2,
            saturation: 1.0,
            white_percentile: 99.0,
            black_percentile: 1.0,
            white_level: 0.9,
            exposure_stops: 0.0,
        }
    }
}

/// Parameters of [`photographic`] (the default preview operator).
#[derive(Clone, Debug, PartialEq)]
pub struct PhotoParams {
    /// Contrast left to the base layer, in stops between its 0.5th and 99.5th percentiles.
    /// Default 6.5, range (0, 20]. Bases within it are not compressed (only shifted).
    pub base_contrast_stops: f64,
    /// Spatial sigma of the bilateral filter as a fraction of the larger image dimension.
    /// Default 0.02 (Durand & Dorsey), range (0, 0.5].
    pub sigma_spatial: f64,
    /// Range sigma of the bilateral filter, in stops (log2 luminance). Default 1.3 (0.4 in
    /// log10, Durand & Dorsey), range (0, 16].
    pub sigma_range_stops: f64,
    /// Gain on the detail layer (1 keeps the local contrast as it is). Default 1, range [0, 4].
    pub detail: f64,
    /// Display value (linear) of the base's 99.5th percentile, before the lift. Default 0.75,
    /// range (0, 1]: bright areas stay just below white, with room for their detail.
    pub highlight_level: f64,
    /// Most the picture is brightened, in stops, where the compressed base's median lies below
    /// mid-grey (display 0.18). Default 0.5, range [0, 4]: a dark scene stays dark-ish.
    pub max_lift_stops: f64,
    /// Display value where the highlight shoulder starts (linear below it). Default 0.5,
    /// range (0, 1).
    pub shoulder: f64,
    /// Percentile of display luminance that the shoulder brings to white. Default 99.9, range
    /// (0, 100]: only the brightest 0.1 % clip, the rest of the highlights keep their detail.
    pub white_percentile: f64,
    /// Saturation `s` of the colours: `C_out = ((C / L - 1) s + 1) L_out` (Mantiuk et al.
    /// 2009, luminance-preserving); `None` (the default): from the base's compression `c`,
    /// `s = (1 + k1) c^k2 / (1 + k1 c^k2)` with their k1 = 2.3892, k2 = 0.8552, so that
    /// compressed scenes are not over-saturated (1 where nothing is compressed). Range [0, 2].
    pub saturation: Option<f64>,
    /// Exposure compensation in stops applied before the shoulder. Default 0, range any.
    pub exposure_stops: f64,
}

impl Default for PhotoParams {
    fn default() -> Self {
        PhotoParams {
            base_contrast_stops: 6.5,
            sigma_spatial: 0.02,
            sigma_range_stops: 1.3,
            detail: 1.0,
            highlight_level: 0.75,
            max_lift_stops: 0.5,
            shoulder: 0.5,
            white_percentile: 99.9,
            saturation: None,
            exposure_stops: 0.0,
        }
    }
}

/// A tone-mapping operator with its parameters.
#[derive(Clone, Debug, PartialEq)]
pub enum Operator {
    /// The global curve, [`reinhard_linear`].
    Reinhard(ReinhardParams),
    /// The local (bilateral) operator, [`durand`].
    Local(LocalParams),
    /// The photographic local operator, [`photographic`] (the preview's).
    Photographic(PhotoParams),
}

impl Default for Operator {
    /// The photographic operator with default parameters (the preview's choice).
    fn default() -> Self {
        Operator::Photographic(PhotoParams::default())
    }
}

impl Operator {
    /// Applies the operator: display-referred linear values, nominally in `[0, 1]`.
    pub fn apply(&self, radiance: &Image) -> Image {
        match self {
            Operator::Reinhard(p) => reinhard_linear(radiance, p),
            Operator::Local(p) => durand(radiance, p),
            Operator::Photographic(p) => photographic(radiance, p),
        }
    }
}

/// A display encoding from linear `[0, 1]` to code values.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub enum Encoding {
    /// The sRGB transfer function (IEC 61966-2-1). The default.
    #[default]
    Srgb,
    /// A pure power law `v^(1/gamma)`; `gamma` > 0, typically 1.8 to 2.6; 1 is linear.
    Gamma(f64),
}

impl Encoding {
    /// Encodes one linear value (clamped to `[0, 1]`) to `[0, 1]`.
    #[inline]
    pub fn encode(self, v: f32) -> f32 {
        let v = if v.is_finite() {
            v.clamp(0.0, 1.0)
        } else {
            0.0
        };
        match self {
            Encoding::Srgb => {
                if v <= 0.003_130_8 {
                    12.92 * v
                } else {
                    1.055 * v.powf(1.0 / 2.4) - 0.055
                }
            }
            Encoding::Gamma(g) => v.powf((1.0 / g) as f32),
        }
    }
}

/// Where and how many non-finite values an image holds (see [`find_nonfinite`]).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct NonFinite {
    /// Number of NaN values (over all channels).
    pub nan: usize,
    /// Number of infinite values (over all channels).
    pub infinite: usize,
    /// The first offending pixel in row-major order: (x, y, channel).
    pub first: (usize, usize, usize),
}

impl std::fmt::Display for NonFinite {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} NaN and {} infinite value(s), the first at x={}, y={} (channel {})",
            self.nan, self.infinite, self.first.0, self.first.1, self.first.2
        )
    }
}

/// Counts NaN and infinite values; `None` when every value is finite.
pub fn find_nonfinite(img: &Image) -> Option<NonFinite> {
    let (mut nan, mut inf) = (0usize, 0usize);
    let mut first: Option<usize> = None;
    let mut first_c = 0;
    for (c, p) in img.channels.iter().enumerate() {
        for (i, v) in p.data().iter().enumerate() {
            if v.is_nan() {
                nan += 1;
            } else if v.is_infinite() {
                inf += 1;
            } else {
                continue;
            }
            if !matches!(first, Some(f) if f <= i) {
                first = Some(i);
                first_c = c;
            }
        }
    }
    first.map(|i| NonFinite {
        nan,
        infinite: inf,
        first: (i % img.width(), i / img.width(), first_c),
    })
}

/// Paints black (0 in every channel) each pixel that has a NaN or infinite value in any
/// channel (its colour means nothing then); returns how many pixels were painted.
pub fn clean_nonfinite(img: &mut Image) -> usize {
    let n = img.width() * img.height();
    let bad: Vec<bool> = (0..n)
        .map(|i| img.channels.iter().any(|p| !p.data()[i].is_finite()))
        .collect();
    for p in &mut img.channels {
        for (v, &b) in p.data_mut().iter_mut().zip(&bad) {
            if b {
                *v = 0.0;
            }
        }
    }
    bad.iter().filter(|&&b| b).count()
}

/// Encodes a display-referred linear image as interleaved 8-bit RGB (grey is replicated).
/// The same codes as `(enc.encode(v) * 255 + 0.5) as u8`, found among the 255 linear values
/// where that code steps up (no power per sample).
pub fn encode_u8(display: &Image, enc: Encoding) -> Vec<u8> {
    let steps = u8_steps(enc);
    encode_with(display, |v| {
        if v.is_finite() {
            steps.partition_point(|&t| t <= v) as u8
        } else {
            0
        }
    })
}

/// The code of `v` by the encoding's formula.
fn code_u8(enc: Encoding, v: f32) -> u8 {
    (enc.encode(v) * 255.0 + 0.5) as u8
}

/// For codes 1 to 255, the smallest linear value in `[0, 1]` that [`code_u8`] takes to at
/// least that code (bisection over the bits of non-negative `f32`s, whose order is their
/// value's); codes are monotonic in the value, so the count of steps at or below `v` is its
/// code.
fn u8_steps(enc: Encoding) -> Vec<f32> {
    let one = 1f32.to_bits();
    (1..=255u8)
        .map(|k| {
            let (mut lo, mut hi) = (0u32, one);
            if code_u8(enc, 0.0) >= k {
                return f32::NEG_INFINITY;
            }
            // code(lo) < k <= code(hi)
            while hi - lo > 1 {
                let mid = lo + (hi - lo) / 2;
                if code_u8(enc, f32::from_bits(mid)) >= k {
                    hi = mid;
                } else {
                    lo = mid;
                }
            }
            f32::from_bits(hi)
        })
        .collect()
}

/// Encodes a display-referred linear image as interleaved 16-bit RGB (grey is replicated).
pub fn encode_u16(display: &Image, enc: Encoding) -> Vec<u16> {
    encode_with(display, |v| (enc.encode(v) * 65535.0 + 0.5) as u16)
}

fn encode_with<T: Copy + Default + Send>(display: &Image, f: impl Fn(f32) -> T + Sync) -> Vec<T> {
    let (w, h) = (display.width(), display.height());
    let nc = display.n_channels();
    let mut out = vec![T::default(); w * h * 3];
    if w == 0 {
        return out;
    }
    out.par_chunks_mut(w * 3).enumerate().for_each(|(y, row)| {
        for x in 0..w {
            let i = y * w + x;
            for c in 0..3 {
                row[x * 3 + c] = f(display.channels[c.min(nc - 1)].data()[i]);
            }
        }
    });
    out
}

#[inline]
fn usable(v: f32) -> f32 {
    if v.is_finite() {
        v.max(0.0)
    } else {
        0.0
    }
}

/// The value at `pct` percent (nearest rank) of `v` (reordered in place); `v` non-empty.
fn percentile(v: &mut [f32], pct: f64) -> f32 {
    let k =
        (((pct / 100.0).clamp(0.0, 1.0) * (v.len() - 1) as f64).round() as usize).min(v.len() - 1);
    let (_, x, _) = v.select_nth_unstable_by(k, |a, b| a.total_cmp(b));
    *x
}

/// Builds the output: for each pixel, display luminance `ld` for scene luminance `l`; colours
/// follow as `(C / l)^sat * ld`.
fn recolour(radiance: &Image, lum: &Plane<f32>, ld: &Plane<f32>, sat: f64) -> Image {
    let (w, h) = (radiance.width(), radiance.height());
    let nc = radiance.n_channels();
    let sat = sat as f32;
    let mut out = Image::new(w, h, nc);
    for (c, plane) in out.channels.iter_mut().enumerate() {
        let src = radiance.channels[c].data();
        plane
            .data_mut()
            .par_iter_mut()
            .enumerate()
            .for_each(|(i, o)| {
                let l = lum.data()[i];
                let d = ld.data()[i];
                if !(l.is_finite() && l > 0.0) || nc == 1 {
                    *o = if nc == 1 { d } else { 0.0 };
                    return;
                }
                let r = usable(src[i]) / l;
                *o = if sat == 1.0 { r * d } else { r.powf(sat) * d };
            });
    }
    out
}

/// Reinhard's global operator `L_d = L (1 + L / L_w^2) / (1 + L)` on luminance scaled so that
/// its log-average maps to `key`; colours keep their ratios to luminance. Display-referred
/// linear output. Non-finite or negative radiance is shown as black.
pub fn reinhard_linear(radiance: &Image, p: &ReinhardParams) -> Image {
    let lum = radiance.luminance();
    let finite: Vec<f32> = lum
        .data()
        .iter()
        .copied()
        .filter(|v| v.is_finite() && *v > 0.0)
        .collect();
    let (w, h) = (radiance.width(), radiance.height());
    if finite.is_empty() {
        return Image::new(w, h, radiance.n_channels());
    }
    // fixed-order f64 sum: deterministic
    let log_avg = (finite
        .iter()
        .map(|&v| (v as f64).max(1e-12).ln())
        .sum::<f64>()
        / finite.len() as f64)
        .exp();
    let scale = (p.key / log_avg * 2f64.powf(p.exposure_stops)) as f32;
    let mut scaled: Vec<f32> = finite.iter().map(|v| v * scale).collect();
    let white = percentile(&mut scaled, p.white_percentile).max(1e-6);
    let w2 = white * white;
    let ld = lum.map(|l| {
        if l.is_finite() && l > 0.0 {
            let ls = l * scale;
            ls * (1.0 + ls / w2) / (1.0 + ls)
        } else {
            0.0
        }
    });
    recolour(radiance, &lum, &ld, 1.0)
}

/// [`reinhard_linear`] encoded as interleaved 8-bit sRGB.
pub fn reinhard(radiance: &Image, p: &ReinhardParams) -> Vec<u8> {
    encode_u8(&reinhard_linear(radiance, p), Encoding::Srgb)
}

/// The local operator of Durand & Dorsey (2002): `log10 L = base + detail` with `base` the
/// bilateral filter of `log10 L` ([`bilateral_grid`]); the base's contrast between its
/// `black_percentile` and `white_percentile` is compressed to `base_contrast_stops`, the
/// detail is multiplied by `detail`, and the base's white percentile lands at `white_level`.
/// Display-referred linear output. Non-finite or negative radiance is shown as black.
pub fn durand(radiance: &Image, p: &LocalParams) -> Image {
    let (w, h) = (radiance.width(), radiance.height());
    let lum = radiance.luminance();
    let mut positive: Vec<f32> = lum
        .data()
        .iter()
        .copied()
        .filter(|v| v.is_finite() && *v > 0.0)
        .collect();
    if positive.is_empty() || w == 0 || h == 0 {
        return Image::new(w, h, radiance.n_channels());
    }
    // Black and dead pixels get the log of a floor a little below the darkest 0.1 %.
    let floor = (percentile(&mut positive, 0.1) as f64 * 0.5).max(f32::MIN_POSITIVE as f64);
    drop(positive);
    let log_l = lum.map(|l| {
        if l.is_finite() && (l as f64) > floor {
            l.log10()
        } else {
            floor.log10() as f32
        }
    });
    let sigma_s = (p.sigma_spatial * w.max(h) as f64).max(1.0) as f32;
    let base = bilateral_grid(&log_l, sigma_s, p.sigma_range as f32);
    let mut sorted = base.data().to_vec();
    let hi = percentile(&mut sorted, p.white_percentile) as f64;
    let lo = percentile(&mut sorted, p.black_percentile) as f64;
    drop(sorted);
    let target = p.base_contrast_stops * 2f64.log10();
    let factor = if hi - lo > target {
        target / (hi - lo)
    } else {
        1.0
    };
    let offset = p.white_level.log10() + p.exposure_stops * 2f64.log10();
    let (factor, detail, offset, hi) = (factor as f32, p.detail as f32, offset as f32, hi as f32);
    let mut ld = Plane::new(w, h);
    ld.data_mut()
        .par_iter_mut()
        .zip(log_l.data().par_iter().zip(base.data().par_iter()))
        .for_each(|(o, (&l, &b))| {
            let out = (b - hi) * factor + (l - b) * detail + offset;
            *o = 10f32.powf(out.min(4.0));
        });
    recolour(radiance, &lum, &ld, p.saturation)
}

/// Edge-preserving smoothing of `v` by a bilateral filter with spatial sigma `sigma_s`
/// (pixels) and range sigma `sigma_r` (units of `v`), approximated on a bilateral grid (Paris
/// & Durand 2006): values are splatted (trilinear) into a grid sampled at one sigma per cell
/// in x, y and value, blurred by the binomial kernel [1 4 6 4 1] / 16 (variance one cell) on
/// each axis, and sliced back (trilinear). Cost O(pixels + grid cells); deterministic (the
/// splat is sequential, the slice per pixel). Non-finite input values are passed through.
pub fn bilateral_grid(v: &Plane<f32>, sigma_s: f32, sigma_r: f32) -> Plane<f32> {
    bilateral_grid_step(v, sigma_s, sigma_r, 1)
}

/// [`bilateral_grid`] splatting every `sigma_s / 8`-th pixel along each axis (at least 1):
/// a grid cell is `sigma_s` wide, so the sample stands for the cell's values at a fraction
/// of the cost; the slice still visits every pixel.
fn bilateral_grid_strided(v: &Plane<f32>, sigma_s: f32, sigma_r: f32) -> Plane<f32> {
    bilateral_grid_step(v, sigma_s, sigma_r, ((sigma_s / 8.0) as usize).max(1))
}

fn bilateral_grid_step(v: &Plane<f32>, sigma_s: f32, sigma_r: f32, step: usize) -> Plane<f32> {
    let (w, h) = (v.width(), v.height());
    let (mut vmin, mut vmax) = (f32::INFINITY, f32::NEG_INFINITY);
    for &x in v.data() {
        if x.is_finite() {
            vmin = vmin.min(x);
            vmax = vmax.max(x);
        }
    }
    if vmin > vmax || w == 0 || h == 0 {
        return v.clone();
    }
    let ss = sigma_s.max(1e-3);
    let sr = sigma_r.max(1e-6);
    const PAD: usize = 2;
    let gw = ((w - 1) as f32 / ss) as usize + 2 + 2 * PAD;
    let gh = ((h - 1) as f32 / ss) as usize + 2 + 2 * PAD;
    let gd = ((vmax - vmin) / sr) as usize + 2 + 2 * PAD;
    let idx = |x: usize, y: usize, z: usize| (z * gh + y) * gw + x;
    let n = gw * gh * gd;
    let mut val = vec![0f64; n];
    let mut wt = vec![0f64; n];
    let coords = |x: usize, y: usize, z: f32| {
        (
            x as f32 / ss + PAD as f32,
            y as f32 / ss + PAD as f32,
            (z - vmin) / sr + PAD as f32,
        )
    };
    // the splat samples every `step`-th pixel, centred in its step x step block
    let off = step / 2;
    for y in (off.min(h - 1)..h).step_by(step) {
        for x in (off.min(w - 1)..w).step_by(step) {
            let z = v.get(x, y);
            if !z.is_finite() {
                continue;
            }
            let (gx, gy, gz) = coords(x, y, z);
            let (x0, y0, z0) = (gx as usize, gy as usize, gz as usize);
            let (fx, fy, fz) = (gx - x0 as f32, gy - y0 as f32, gz - z0 as f32);
            for (dz, wz) in [(0, 1.0 - fz), (1, fz)] {
                for (dy, wy) in [(0, 1.0 - fy), (1, fy)] {
                    for (dx, wx) in [(0, 1.0 - fx), (1, fx)] {
                        let k = (wx * wy * wz) as f64;
                        let i = idx(x0 + dx, y0 + dy, z0 + dz);
                        val[i] += k * z as f64;
                        wt[i] += k;
                    }
                }
            }
        }
    }
    for grid in [&mut val, &mut wt] {
        blur_axis(grid, gw, gh, gd, 1);
        blur_axis(grid, gw, gh, gd, gw);
        blur_axis(grid, gw, gh, gd, gw * gh);
    }
    let mut out = Plane::new(w, h);
    out.data_mut()
        .par_chunks_mut(w)
        .enumerate()
        .for_each(|(y, row)| {
            for (x, o) in row.iter_mut().enumerate() {
                let z = v.get(x, y);
                if !z.is_finite() {
                    *o = z;
                    continue;
                }
                let (gx, gy, gz) = coords(x, y, z);
                let (x0, y0, z0) = (gx as usize, gy as usize, gz as usize);
                let (fx, fy, fz) = (gx - x0 as f32, gy - y0 as f32, gz - z0 as f32);
                let (mut sv, mut sw) = (0f64, 0f64);
                for (dz, wz) in [(0, 1.0 - fz), (1, fz)] {
                    for (dy, wy) in [(0, 1.0 - fy), (1, fy)] {
                        for (dx, wx) in [(0, 1.0 - fx), (1, fx)] {
                            let k = (wx * wy * wz) as f64;
                            let i = idx(x0 + dx, y0 + dy, z0 + dz);
                            sv += k * val[i];
                            sw += k * wt[i];
                        }
                    }
                }
                *o = if sw > 1e-12 { (sv / sw) as f32 } else { z };
            }
        });
    out
}

/// Blurs a 3-D grid along the axis whose stride is `stride` with [1 4 6 4 1] / 16, zero
/// outside.
fn blur_axis(g: &mut [f64], gw: usize, gh: usize, gd: usize, stride: usize) {
    let len = if stride == 1 {
        gw
    } else if stride == gw {
        gh
    } else {
        gd
    };
    let mut line = vec![0f64; len + 4];
    let total = gw * gh * gd;
    for start in 0..total {
        // a line starts where the coordinate along this axis is 0
        let coord = (start / stride) % len;
        if coord != 0 {
            continue;
        }
        for k in 0..len {
            line[k + 2] = g[start + k * stride];
        }
        for k in 0..len {
            g[start + k * stride] =
                (line[k] + 4.0 * line[k + 1] + 6.0 * line[k + 2] + 4.0 * line[k + 3] + line[k + 4])
                    / 16.0;
        }
    }
}

/// The default preview: the photographic operator ([`photographic`], default
/// [`PhotoParams`]) in sRGB, interleaved 8-bit RGB: mid-tones at a normal exposure, the
/// highlights (lamps, windows) rolled off with their detail, hue kept, saturation not raised.
pub fn preview(radiance: &Image) -> Vec<u8> {
    encode_u8(&Operator::default().apply(radiance), Encoding::Srgb)
}

/// At most this many pixels are read for the operators' statistics (percentiles, median): a
/// fixed stride through the image, so the figures do not depend on the thread count.
const STAT_SAMPLES: usize = 1 << 20;

/// Every `stride`-th value of `v`, the stride chosen for at most [`STAT_SAMPLES`] values.
fn stat_sample(v: &[f32]) -> Vec<f32> {
    let stride = v.len().div_ceil(STAT_SAMPLES).max(1);
    v.iter().step_by(stride).copied().collect()
}

/// A photographic local operator: log2 luminance split by the bilateral filter into a base
/// and a detail layer ([`bilateral_grid`]); the base's contrast between its 0.5th and 99.5th
/// percentiles compressed to `base_contrast_stops` (not expanded), its 99.5th percentile
/// placed at `highlight_level`, the picture lifted (up to `max_lift_stops`) where the
/// base's median is below mid-grey; the detail added back times `detail`; then a highlight
/// shoulder (linear to `shoulder`, a rational roll-off bringing the `white_percentile` to
/// white). Colours: ratios `C / L` moved towards grey by `saturation` (automatic: less
/// saturated the more the base is compressed), the display luminance kept, and a pixel
/// whose brightest
/// channel would clip is scaled down as a whole (its hue and saturation kept, not bleached
/// to white). Display-referred linear output. Non-finite, negative or zero radiance is shown
/// as black. Deterministic, whatever the thread count.
pub fn photographic(radiance: &Image, p: &PhotoParams) -> Image {
    let (w, h) = (radiance.width(), radiance.height());
    let nc = radiance.n_channels();
    let weights: &[f32] = if nc >= 3 {
        &[0.2126, 0.7152, 0.0722]
    } else {
        &[1.0]
    };
    let n = w * h;
    let mut lum = vec![0f32; n];
    lum.par_iter_mut().enumerate().for_each(|(i, l)| {
        *l = (0..weights.len())
            .map(|c| weights[c] * usable(radiance.channels[c].data()[i]))
            .sum();
    });
    let mut positive: Vec<f32> = stat_sample(&lum).into_iter().filter(|&l| l > 0.0).collect();
    if positive.is_empty() || n == 0 {
        return Image::new(w, h, nc);
    }
    // black and dead pixels get the log of a floor a little below the darkest 0.1 %
    let floor = (percentile(&mut positive, 0.1) * 0.5).max(f32::MIN_POSITIVE);
    drop(positive);
    let log_floor = floor.log2();
    let log_l = Plane::from_vec(
        w,
        h,
        lum.par_iter()
            .map(|&l| if l > floor { l.log2() } else { log_floor })
            .collect(),
    );
    let sigma_s = (p.sigma_spatial * w.max(h) as f64).max(1.0) as f32;
    let base = bilateral_grid_strided(&log_l, sigma_s, p.sigma_range_stops as f32);
    let mut sb = stat_sample(base.data());
    let hi = percentile(&mut sb, 99.5) as f64;
    let lo = percentile(&mut sb, 0.5) as f64;
    let c = if hi - lo > p.base_contrast_stops {
        p.base_contrast_stops / (hi - lo)
    } else {
        1.0
    };
    let top = p.highlight_level.clamp(1e-3, 1.0).log2();
    let median = percentile(&mut sb, 50.0) as f64;
    drop(sb);
    let mid = (median - hi) * c + top;
    let lift = (0.18f64.log2() - mid).clamp(0.0, p.max_lift_stops.max(0.0));
    let offset = (top + lift + p.exposure_stops - hi * c) as f32;
    let (cf, detail) = (c as f32, p.detail as f32);
    // display luminance before the shoulder
    let mut x: Vec<f32> = log_l
        .data()
        .par_iter()
        .zip(base.data().par_iter())
        .map(|(&l, &b)| (b * cf + (l - b) * detail + offset).min(64.0).exp2())
        .collect();
    drop(base);
    drop(log_l);
    let k = p.shoulder.clamp(0.01, 0.99) as f32;
    let xw = {
        let mut sx = stat_sample(&x);
        percentile(&mut sx, p.white_percentile).max(1.0)
    };
    let uw2 = ((xw - k) / (1.0 - k)).max(1e-3).powi(2);
    x.par_iter_mut().for_each(|v| {
        if *v > k {
            let u = (*v - k) / (1.0 - k);
            *v = (k + (1.0 - k) * u * (1.0 + u / uw2) / (1.0 + u)).min(1.0);
        }
    });
    let sat = p.saturation.unwrap_or_else(|| {
        let (k1, k2) = (2.3892, 0.8552);
        (1.0 + k1) * c.powf(k2) / (1.0 + k1 * c.powf(k2))
    }) as f32;
    let mut out = Image::new(w, h, nc);
    if nc < 3 {
        out.channels[0]
            .data_mut()
            .par_iter_mut()
            .zip(x.par_iter().zip(lum.par_iter()))
            .for_each(|(o, (&y, &l))| *o = if l > 0.0 { y } else { 0.0 });
        return out;
    }
    let src = [
        radiance.channels[0].data(),
        radiance.channels[1].data(),
        radiance.channels[2].data(),
    ];
    let mut planes: Vec<&mut [f32]> = out.channels.iter_mut().map(|c| c.data_mut()).collect();
    let (r_out, rest) = planes.split_at_mut(1);
    let (g_out, b_out) = rest.split_at_mut(1);
    r_out[0]
        .par_iter_mut()
        .zip(g_out[0].par_iter_mut().zip(b_out[0].par_iter_mut()))
        .enumerate()
        .for_each(|(i, (ro, (go, bo)))| {
            let l = lum[i];
            if l <= 0.0 {
                (*ro, *go, *bo) = (0.0, 0.0, 0.0);
                return;
            }
            // ratios moved towards grey by the saturation: their weighted sum stays 1, so the
            // display luminance is x[i] (up to clamping a negative ratio where s > 1)
            let mut rgb = [0f32; 3];
            for c in 0..3 {
                rgb[c] = ((usable(src[c][i]) / l - 1.0) * sat + 1.0).max(0.0) * x[i];
            }
            let m = rgb[0].max(rgb[1]).max(rgb[2]);
            // a pixel that would clip is scaled down whole: its hue and saturation kept
            let fit = if m > 1.0 { 1.0 / m } else { 1.0 };
            (*ro, *go, *bo) = (rgb[0] * fit, rgb[1] * fit, rgb[2] * fit);
        });
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grey3(p: Plane<f32>) -> Image {
        Image::from_planes(vec![p.clone(), p.clone(), p])
    }

    #[test]
    fn monotonic_and_in_range() {
        let w = 64;
        let p = Plane::from_fn(w, 1, |x, _| 2f32.powf(x as f32 / 4.0 - 8.0));
        let out = reinhard(&grey3(p), &ReinhardParams::default());
        for x in 1..w {
            assert!(out[x * 3] >= out[(x - 1) * 3]);
        }
        assert!(out[0] < 20 && out[(w - 1) * 3] > 240);
    }

    #[test]
    fn non_finite_is_black() {
        let p = Plane::from_vec(2, 1, vec![f32::NAN, 1.0]);
        let out = reinhard(&grey3(p.clone()), &ReinhardParams::default());
        assert_eq!(&out[0..3], &[0, 0, 0]);
        assert!(out[3] > 0);
        let out = preview(&grey3(p));
        assert_eq!(&out[0..3], &[0, 0, 0]);
        assert!(out[3] > 0);
    }

    /// The bilateral grid against a brute-force bilateral filter on a noisy step: the grid is
    /// an approximation (trilinear splat + binomial blur), so it must agree within 15 % of the
    /// step height, and keep the step (no smearing across it).
    #[test]
    fn bilateral_grid_matches_brute_force_and_keeps_edges() {
        let (w, h) = (40, 24);
        let mut s = 12345u32;
        let mut noise = || {
            s = s.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            (s >> 8) as f32 / (1 << 24) as f32 - 0.5
        };
        let p = Plane::from_fn(w, h, |x, _| {
            (if x < 20 { 0.0 } else { 2.0 }) + 0.1 * noise()
        });
        let (ss, sr) = (4.0f32, 0.4f32);
        let g = bilateral_grid(&p, ss, sr);
        let mut max_err = 0f32;
        for y in 0..h {
            for x in 0..w {
                let (mut a, mut b) = (0f32, 0f32);
                let c = p.get(x, y);
                for yy in 0..h {
                    for xx in 0..w {
                        let d2 = ((x as f32 - xx as f32).powi(2) + (y as f32 - yy as f32).powi(2))
                            / (ss * ss);
                        let v = p.get(xx, yy);
                        let k = (-0.5 * d2 - 0.5 * ((v - c) / sr).powi(2)).exp();
                        a += k * v;
                        b += k;
                    }
                }
                max_err = max_err.max((a / b - g.get(x, y)).abs());
            }
        }
        assert!(max_err < 0.3, "max error {max_err}");
        // the step survives: columns 19 and 20 stay about 2 apart
        assert!(g.get(20, 12) - g.get(19, 12) > 1.7);
        // and noise is smoothed away from the step
        let var = |pl: &Plane<f32>| {
            let v: Vec<f32> = (0..h).map(|y| pl.get(5, y)).collect();
            let m = v.iter().sum::<f32>() / h as f32;
            v.iter().map(|x| (x - m).powi(2)).sum::<f32>() / h as f32
        };
        assert!(var(&g) < 0.25 * var(&p));
    }

    /// A high-contrast scene: a textured window 2^12 brighter than a textured interior. The
    /// default (photographic) and the local operator keep the window's texture visible (its
    /// 8-bit codes span a wide range) where the global curve pushes it against white, and
    /// keep the interior readable (not black).
    #[test]
    fn local_operators_keep_window_detail() {
        let (w, h) = (128, 64);
        let checker = |x: usize, y: usize| 1.0 + 0.5 * (((x / 4 + y / 4) % 2) as f32);
        let p = Plane::from_fn(w, h, |x, y| {
            if x >= 80 {
                4096.0 * checker(x, y)
            } else {
                checker(x, y)
            }
        });
        let img = grey3(p);
        let photo = preview(&img);
        let local = encode_u8(&durand(&img, &LocalParams::default()), Encoding::Srgb);
        let global = reinhard(&img, &ReinhardParams::default());
        let stats = |out: &[u8], x0: usize, x1: usize| {
            let v: Vec<i32> = (8..56)
                .flat_map(|y| (x0..x1).map(move |x| (y, x)))
                .map(|(y, x)| out[(y * w + x) * 3] as i32)
                .collect();
            let mean = v.iter().sum::<i32>() / v.len() as i32;
            (v.iter().max().unwrap() - v.iter().min().unwrap(), mean)
        };
        let (gw, _) = stats(&global, 88, 120);
        for (name, out, least, dark) in [
            // local: a 1.5x texture with detail gain 1.2 around white level 0.9: display
            // 0.69..1 (clipped), about 35 sRGB codes; the interior 5 stops lower
            ("local", &local, 28, 30),
            // photographic: the window lands in the highlight shoulder (display ~0.75..1),
            // the 1.5x texture kept as about 27 codes; the interior, 12 stops under the
            // window, compressed to about 7 stops under it: dark (about 28 codes), not black
            ("photographic", &photo, 20, 20),
        ] {
            let (sw, _) = stats(out, 88, 120);
            assert!(sw > least, "{name} window spread {sw}");
            assert!(sw > 2 * gw, "window spread: {name} {sw} vs global {gw}");
            let (_, interior) = stats(out, 8, 64);
            assert!(interior > dark, "{name} interior mean code {interior}");
        }
    }

    /// A lamp: a textured blob 2^10 brighter than a dim textured room. The default keeps the
    /// lamp's texture (spread over many codes, under 1 % of the picture at 255: the shoulder
    /// brings only its 99.9th percentile to white) and the room's mid-tones off black.
    #[test]
    fn photographic_keeps_lamp_detail_and_clips_little() {
        let (w, h) = (160, 120);
        let tex =
            |x: usize, y: usize| 1.0 + 0.4 * ((x as f32 * 0.9).sin() * (y as f32 * 0.7).cos());
        let lamp = |x: usize, y: usize| {
            let (dx, dy) = (x as f32 - 60.0, y as f32 - 50.0);
            dx * dx + dy * dy < 18.0 * 18.0
        };
        let p = Plane::from_fn(w, h, |x, y| {
            tex(x, y) * if lamp(x, y) { 1024.0 } else { 1.0 }
        });
        let out = preview(&grey3(p));
        let clipped = out.chunks(3).filter(|px| px[0] == 255).count();
        assert!(
            (clipped as f64) < 0.01 * (w * h) as f64,
            "{clipped} of {} pixels at 255",
            w * h
        );
        let lamp_codes: Vec<u8> = (0..h)
            .flat_map(|y| (0..w).map(move |x| (x, y)))
            .filter(|&(x, y)| lamp(x, y))
            .map(|(x, y)| out[(y * w + x) * 3])
            .collect();
        let spread =
            *lamp_codes.iter().max().unwrap() as i32 - *lamp_codes.iter().min().unwrap() as i32;
        assert!(spread > 20, "lamp spread {spread} codes");
        let room: f64 = (0..h)
            .flat_map(|y| (0..w).map(move |x| (x, y)))
            .filter(|&(x, y)| !lamp(x, y) && x > 100)
            .map(|(x, y)| out[(y * w + x) * 3] as f64)
            .sum::<f64>()
            / ((100..w).count() * h) as f64;
        // a room 10 stops under the lamp, compressed to about 6.5: dark, not black (~28)
        assert!(room > 15.0, "room mean code {room}");
    }

    /// Colours keep their hue, and the compressed scene is not more saturated than the
    /// radiance: for saturated patches in a high-contrast scene (and one bright enough to clip),
    /// the display's channel order is the radiance's and its chroma ratio `(max - min) / max`
    /// at most the radiance's.
    #[test]
    fn photographic_keeps_hue_and_does_not_raise_saturation() {
        let (w, h) = (96, 32);
        let colours = [
            [1.0f32, 0.4, 0.1],
            [0.2, 0.8, 0.3],
            [0.15, 0.3, 1.0],
            [1.0, 0.9, 0.2],
        ];
        let level = |x: usize| match x / 24 {
            0 => 0.05f32,
            1 => 1.0,
            2 => 40.0,
            _ => 3000.0,
        };
        let img = Image::from_planes(
            (0..3)
                .map(|c| Plane::from_fn(w, h, |x, y| level(x) * colours[(y / 8) % 4][c]))
                .collect(),
        );
        let out = photographic(&img, &PhotoParams::default());
        for y in [4usize, 12, 20, 28] {
            for x in [12usize, 36, 60, 84] {
                let src: Vec<f32> = (0..3).map(|c| img.channels[c].get(x, y)).collect();
                let dst: Vec<f32> = (0..3).map(|c| out.channels[c].get(x, y)).collect();
                let order = |v: &[f32]| {
                    let mut i = [0usize, 1, 2];
                    i.sort_by(|&a, &b| v[a].total_cmp(&v[b]));
                    i
                };
                assert_eq!(
                    order(&src),
                    order(&dst),
                    "hue at ({x}, {y}): {src:?} -> {dst:?}"
                );
                let chroma = |v: &[f32]| {
                    let (lo, hi) = v
                        .iter()
                        .fold((f32::MAX, 0f32), |(a, b), &c| (a.min(c), b.max(c)));
                    (hi - lo) / hi
                };
                assert!(
                    chroma(&dst) <= chroma(&src) + 1e-4,
                    "saturation at ({x}, {y}): {} -> {}",
                    chroma(&src),
                    chroma(&dst)
                );
                assert!(dst.iter().all(|v| (0.0..=1.0).contains(v)), "{dst:?}");
            }
        }
    }

    /// The same picture whatever the thread count (statistics from a fixed stride, the grid
    /// splatted in order, every other step per pixel).
    #[test]
    fn photographic_is_thread_count_independent() {
        let (w, h) = (301, 203);
        let img = Image::from_planes(
            (0..3)
                .map(|c| {
                    Plane::from_fn(w, h, |x, y| {
                        let v = ((x * 7 + y * 13 + c * 5) % 31) as f32 + 1.0;
                        if x > 200 {
                            v * 500.0
                        } else {
                            v
                        }
                    })
                })
                .collect(),
        );
        let run = |n: usize| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(n)
                .build()
                .unwrap()
                .install(|| preview(&img))
        };
        let one = run(1);
        assert_eq!(one, run(2));
        assert_eq!(one, run(5));
    }

    #[test]
    fn monotonic_on_smooth_ramp() {
        // with no edges the local operator is a monotonic curve of luminance
        let w = 256;
        let p = Plane::from_fn(w, 4, |x, _| 2f32.powf(x as f32 / 16.0 - 8.0));
        let out = preview(&grey3(p));
        for x in 1..w {
            assert!(out[(w + x) * 3] >= out[(w + x - 1) * 3], "x={x}");
        }
    }

    #[test]
    fn nonfinite_found_and_cleaned() {
        let p = Plane::from_vec(3, 2, vec![1.0, 2.0, 3.0, f32::INFINITY, 1.0, f32::NAN]);
        let mut img =
            Image::from_planes(vec![Plane::filled(3, 2, 1.0), p, Plane::filled(3, 2, 1.0)]);
        let nf = find_nonfinite(&img).unwrap();
        assert_eq!((nf.nan, nf.infinite, nf.first), (1, 1, (0, 1, 1)));
        assert_eq!(clean_nonfinite(&mut img), 2);
        assert_eq!(img.channels[0].get(0, 1), 0.0, "the whole pixel is painted");
        assert_eq!(img.channels[0].get(1, 1), 1.0);
        assert!(find_nonfinite(&img).is_none());
    }

    /// The step table gives the formula's code for every value: on a dense sweep of [0, 1],
    /// at and one ulp beside every step, outside the range and for non-finite values.
    #[test]
    fn encode_u8_steps_equal_the_formula() {
        for enc in [Encoding::Srgb, Encoding::Gamma(2.2), Encoding::Gamma(1.0)] {
            let steps = u8_steps(enc);
            let mut vals: Vec<f32> = (0..=200_000).map(|i| i as f32 / 200_000.0).collect();
            for &t in steps.iter().filter(|t| t.is_finite()) {
                let b = t.to_bits();
                vals.extend([f32::from_bits(b - 1), t, f32::from_bits(b + 1)]);
            }
            vals.extend([-1.0, 2.0, f32::NAN, f32::INFINITY, f32::NEG_INFINITY, 1e-30]);
            let img = Image::from_planes(vec![Plane::from_vec(vals.len(), 1, vals.clone())]);
            let got = encode_u8(&img, enc);
            for (i, &v) in vals.iter().enumerate() {
                assert_eq!(got[i * 3], code_u8(enc, v), "{enc:?} at {v}");
            }
        }
    }

    #[test]
    fn encodings() {
        assert_eq!(Encoding::Srgb.encode(0.0), 0.0);
        assert!((Encoding::Srgb.encode(1.0) - 1.0).abs() < 1e-6);
        assert!((Encoding::Srgb.encode(0.18) - 0.4614).abs() < 1e-3);
        assert!((Encoding::Gamma(2.0).encode(0.25) - 0.5).abs() < 1e-6);
        assert!((Encoding::Gamma(1.0).encode(0.25) - 0.25).abs() < 1e-6);
        let img = grey3(Plane::from_vec(2, 1, vec![0.0, 1.0]));
        assert_eq!(
            encode_u16(&img, Encoding::Srgb),
            vec![0, 0, 0, 65535, 65535, 65535]
        );
    }
}
