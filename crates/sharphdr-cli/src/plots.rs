//! `--plots DIR`: PNG pictures of what the pipeline found, drawn with the `image` crate and the
//! embedded bitmap font ([`crate::font`]), so that they work on a bare machine.
//!
//! - `response.png`: the recovered response per channel, log2 relative exposure against code,
//!   with the true curve overlaid (dashed) when `simulate`'s truth.json is given.
//! - `kernels.png`: a montage of the blur kernels, one per frame, labelled with the exposure.
//! - `convergence.png`: the deblur loop's energy per iteration.
//! - `trusted.png`: which frame each output pixel trusted most, a colour per frame and a legend.
//!
//! [`write_plots`] writes whichever of these its [`PlotInput`] has data for.
use crate::font;
use sharphdr::{Error, Plane, ResponseCurve};
use std::path::{Path, PathBuf};

/// An RGB colour.
pub type Rgb = [u8; 3];

const WHITE: Rgb = [255, 255, 255];
const BLACK: Rgb = [0, 0, 0];
const GRID: Rgb = [225, 225, 225];
const AXIS: Rgb = [90, 90, 90];
/// Channel colours: red, green, blue (grey for a one-channel curve).
const CHANNEL: [Rgb; 3] = [[210, 40, 40], [30, 150, 50], [40, 80, 220]];
/// A palette for frames, distinct at a glance (Tableau 10).
pub const PALETTE: [Rgb; 10] = [
    [31, 119, 180],
    [255, 127, 14],
    [44, 160, 44],
    [214, 39, 40],
    [148, 103, 189],
    [140, 86, 75],
    [227, 119, 194],
    [127, 127, 127],
    [188, 189, 34],
    [23, 190, 207],
];

/// An RGB raster with simple drawing primitives.
#[derive(Clone, Debug)]
pub struct Canvas {
    pub width: usize,
    pub height: usize,
    /// Interleaved RGB, row-major.
    pub data: Vec<u8>,
}

impl Canvas {
    /// A white canvas.
    pub fn new(width: usize, height: usize) -> Self {
        Canvas {
            width,
            height,
            data: vec![255; width * height * 3],
        }
    }

    /// The colour at (x, y).
    pub fn get(&self, x: usize, y: usize) -> Rgb {
        let i = (y * self.width + x) * 3;
        [self.data[i], self.data[i + 1], self.data[i + 2]]
    }

    /// Sets (x, y) when inside.
    pub fn put(&mut self, x: i64, y: i64, c: Rgb) {
        if x >= 0 && y >= 0 && (x as usize) < self.width && (y as usize) < self.height {
            let i = (y as usize * self.width + x as usize) * 3;
            self.data[i..i + 3].copy_from_slice(&c);
        }
    }

    /// Fills the rectangle [x, x + w) x [y, y + h).
    pub fn fill_rect(&mut self, x: i64, y: i64, w: i64, h: i64, c: Rgb) {
        for yy in y..y + h {
            for xx in x..x + w {
                self.put(xx, yy, c);
            }
        }
    }

    /// The outline of a rectangle.
    pub fn rect(&mut self, x: i64, y: i64, w: i64, h: i64, c: Rgb) {
        self.fill_rect(x, y, w, 1, c);
        self.fill_rect(x, y + h - 1, w, 1, c);
        self.fill_rect(x, y, 1, h, c);
        self.fill_rect(x + w - 1, y, 1, h, c);
    }

    /// A line of `thickness` pixels from (x0, y0) to (x1, y1); `dash` > 0 draws dashes of
    /// that length (pixels) with equal gaps.
    pub fn line(&mut self, p0: (f64, f64), p1: (f64, f64), thickness: usize, c: Rgb, dash: f64) {
        self.line_phased(p0, p1, thickness, c, dash, 0.0);
    }

    /// [`Canvas::line`] with the dash pattern starting `phase` pixels in (for polylines, pass
    /// the length drawn so far); returns the phase at the end.
    pub fn line_phased(
        &mut self,
        p0: (f64, f64),
        p1: (f64, f64),
        thickness: usize,
        c: Rgb,
        dash: f64,
        phase: f64,
    ) -> f64 {
        let (dx, dy) = (p1.0 - p0.0, p1.1 - p0.1);
        let len = (dx * dx + dy * dy).sqrt();
        let steps = (len * 2.0).ceil().max(1.0) as usize;
        let r = thickness as i64;
        for s in 0..=steps {
            let t = s as f64 / steps as f64;
            if dash > 0.0 && ((phase + t * len) / dash) as i64 % 2 == 1 {
                continue;
            }
            let x = (p0.0 + t * dx).round() as i64 - r / 2;
            let y = (p0.1 + t * dy).round() as i64 - r / 2;
            self.fill_rect(x, y, r, r, c);
        }
        phase + len
    }

    /// Text with its top-left corner at (x, y), `scale` pixels per font pixel.
    pub fn text(&mut self, x: i64, y: i64, s: &str, scale: usize, c: Rgb) {
        for (k, ch) in s.chars().enumerate() {
            let ox = x + (k * font::ADVANCE * scale) as i64;
            for gy in 0..font::GLYPH_H {
                for gx in 0..font::GLYPH_W {
                    if font::ink(ch, gx, gy) {
                        let sc = scale as i64;
                        self.fill_rect(ox + gx as i64 * sc, y + gy as i64 * sc, sc, sc, c);
                    }
                }
            }
        }
    }

    /// Text centred horizontally on `cx`.
    pub fn text_centred(&mut self, cx: i64, y: i64, s: &str, scale: usize, c: Rgb) {
        self.text(cx - font::text_width(s, scale) as i64 / 2, y, s, scale, c);
    }

    /// Text running upwards (rotated 90 degrees anticlockwise), centred vertically on `cy`,
    /// its left edge (the glyphs' tops) at `x`.
    pub fn text_up(&mut self, x: i64, cy: i64, s: &str, scale: usize, c: Rgb) {
        let y0 = cy + font::text_width(s, scale) as i64 / 2;
        let sc = scale as i64;
        for (k, ch) in s.chars().enumerate() {
            let oy = y0 - (k * font::ADVANCE * scale) as i64;
            for gy in 0..font::GLYPH_H {
                for gx in 0..font::GLYPH_W {
                    if font::ink(ch, gx, gy) {
                        self.fill_rect(x + gy as i64 * sc, oy - (gx as i64 + 1) * sc, sc, sc, c);
                    }
                }
            }
        }
    }

    /// Encodes as PNG bytes.
    pub fn to_png(&self) -> Vec<u8> {
        let mut out = std::io::Cursor::new(Vec::new());
        image::RgbImage::from_raw(self.width as u32, self.height as u32, self.data.clone())
            .expect("canvas size")
            .write_to(&mut out, image::ImageFormat::Png)
            .expect("PNG encoding into memory");
        out.into_inner()
    }

    /// Writes a PNG (atomically).
    pub fn save(&self, path: &Path) -> Result<(), Error> {
        let bytes = self.to_png();
        crate::tonemap::write_atomic(path, |tmp| {
            std::fs::write(tmp, &bytes).map_err(|e| Error::io(tmp, e))
        })
    }
}

/// About `n` round tick values covering [lo, hi] (steps 1, 2 or 5 times a power of ten).
pub fn nice_ticks(lo: f64, hi: f64, n: usize) -> Vec<f64> {
    if hi <= lo || !lo.is_finite() || !hi.is_finite() {
        return vec![lo];
    }
    let raw = (hi - lo) / n.max(1) as f64;
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 5.0, 10.0]
        .iter()
        .map(|m| m * mag)
        .find(|s| *s >= raw)
        .unwrap_or(10.0 * mag);
    let mut t = (lo / step).ceil() * step;
    let mut v = Vec::new();
    while t <= hi + step * 1e-9 {
        v.push(if t.abs() < step * 1e-9 { 0.0 } else { t });
        t += step;
    }
    v
}

fn tick_label(v: f64) -> String {
    if v == 0.0 {
        "0".into()
    } else if v.abs() >= 1e5 || v.abs() < 1e-3 {
        format!("{v:.0e}")
    } else if v.fract() == 0.0 {
        format!("{v:.0}")
    } else {
        let s = format!("{v:.3}");
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    }
}

/// One curve of a [`LinePlot`].
#[derive(Clone, Debug)]
pub struct Series {
    /// (x, y) in data units.
    pub points: Vec<(f64, f64)>,
    pub colour: Rgb,
    /// Dash length in pixels; 0 for a solid line.
    pub dash: f64,
    /// Legend text.
    pub label: String,
    /// Mark each point with a small square.
    pub markers: bool,
}

/// A 2-D line plot with axes, grid, ticks, labels and a legend.
#[derive(Clone, Debug)]
pub struct LinePlot {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub series: Vec<Series>,
    /// Plot log10(y) (ticks at powers of ten); non-positive values are dropped.
    pub log_y: bool,
    pub width: usize,
    pub height: usize,
    /// Legend in the top right corner instead of the top left.
    pub legend_right: bool,
}

const LEFT: usize = 78;
const RIGHT: usize = 24;
const TOP: usize = 44;
const BOTTOM: usize = 56;

impl LinePlot {
    /// Draws the plot.
    pub fn render(&self) -> Canvas {
        let mut c = Canvas::new(self.width, self.height);
        let ty = |y: f64| if self.log_y { y.log10() } else { y };
        let pts: Vec<Vec<(f64, f64)>> = self
            .series
            .iter()
            .map(|s| {
                s.points
                    .iter()
                    .filter(|p| p.0.is_finite() && p.1.is_finite() && (!self.log_y || p.1 > 0.0))
                    .map(|&(x, y)| (x, ty(y)))
                    .collect()
            })
            .collect();
        let all = pts.iter().flatten();
        let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
        for &(x, y) in all {
            x0 = x0.min(x);
            x1 = x1.max(x);
            y0 = y0.min(y);
            y1 = y1.max(y);
        }
        if x0 > x1 {
            (x0, x1, y0, y1) = (0.0, 1.0, 0.0, 1.0);
        }
        if x1 - x0 < 1e-12 {
            x0 -= 0.5;
            x1 += 0.5;
        }
        if y1 - y0 < 1e-12 {
            y0 -= 0.5;
            y1 += 0.5;
        }
        let pad = 0.03 * (y1 - y0);
        let (y0, y1) = (y0 - pad, y1 + pad);
        let (pw, ph) = (
            (self.width - LEFT - RIGHT) as f64,
            (self.height - TOP - BOTTOM) as f64,
        );
        let sx = |x: f64| LEFT as f64 + (x - x0) / (x1 - x0) * pw;
        let sy = |y: f64| TOP as f64 + (1.0 - (y - y0) / (y1 - y0)) * ph;
        // grid and ticks
        for t in nice_ticks(x0, x1, 8) {
            let x = sx(t).round() as i64;
            c.fill_rect(x, TOP as i64, 1, ph as i64, GRID);
            c.fill_rect(x, (TOP as f64 + ph) as i64, 1, 5, AXIS);
            c.text_centred(x, (TOP as f64 + ph) as i64 + 8, &tick_label(t), 1, BLACK);
        }
        let yt = if self.log_y {
            let v: Vec<f64> = (y0.ceil() as i64..=y1.floor() as i64)
                .map(|e| e as f64)
                .collect();
            if v.len() >= 2 {
                v
            } else {
                nice_ticks(y0, y1, 6)
            }
        } else {
            nice_ticks(y0, y1, 6)
        };
        for t in yt {
            let y = sy(t).round() as i64;
            c.fill_rect(LEFT as i64, y, pw as i64, 1, GRID);
            c.fill_rect(LEFT as i64 - 5, y, 5, 1, AXIS);
            let label = if self.log_y {
                tick_label(10f64.powf(t))
            } else {
                tick_label(t)
            };
            let w = font::text_width(&label, 1) as i64;
            c.text(LEFT as i64 - 8 - w, y - 3, &label, 1, BLACK);
        }
        c.rect(LEFT as i64, TOP as i64, pw as i64 + 1, ph as i64 + 1, AXIS);
        // curves
        for (s, p) in self.series.iter().zip(&pts) {
            for w in p.windows(2) {
                c.line(
                    (sx(w[0].0), sy(w[0].1)),
                    (sx(w[1].0), sy(w[1].1)),
                    2,
                    s.colour,
                    s.dash,
                );
            }
            if s.markers {
                for &(x, y) in p {
                    c.fill_rect(sx(x) as i64 - 2, sy(y) as i64 - 2, 5, 5, s.colour);
                }
            }
        }
        // labels
        c.text_centred(self.width as i64 / 2, 12, &self.title, 2, BLACK);
        c.text_centred(
            LEFT as i64 + pw as i64 / 2,
            self.height as i64 - 22,
            &self.x_label,
            1,
            BLACK,
        );
        c.text_up(10, TOP as i64 + ph as i64 / 2, &self.y_label, 1, BLACK);
        // legend, top left inside the frame
        let mut ly = TOP as i64 + 10;
        let lw = self
            .series
            .iter()
            .map(|s| font::text_width(&s.label, 1))
            .max()
            .unwrap_or(0) as i64;
        if lw > 0 {
            c.fill_rect(
                LEFT as i64 + 8,
                ly - 6,
                lw + 46,
                16 * self.series.len() as i64 + 4,
                WHITE,
            );
            c.rect(
                LEFT as i64 + 8,
                ly - 6,
                lw + 46,
                16 * self.series.len() as i64 + 4,
                GRID,
            );
            for s in &self.series {
                let lx = LEFT as f64 + 14.0;
                c.line(
                    (lx, ly as f64 + 3.0),
                    (lx + 24.0, ly as f64 + 3.0),
                    2,
                    s.colour,
                    s.dash.min(4.0),
                );
                c.text(LEFT as i64 + 44, ly, &s.label, 1, BLACK);
                ly += 16;
            }
        }
        c
    }
}

/// The true response from `simulate`'s truth.json: `"curve_samples"`, f over
/// linspace(0, 1, n) mapping relative exposure to code / 255
/// ([`sharphdr::synth::Truth::read_curve_samples`]).
pub fn read_truth_curve(path: &Path) -> Result<Vec<f64>, Error> {
    sharphdr::synth::Truth::read_curve_samples(path)
}

/// The truth curve as (log2 relative exposure, code), scaled like [`ResponseCurve`]: the
/// exposure that gives code 128 is 1.
pub fn truth_points(samples: &[f64]) -> Vec<(f64, f64)> {
    let n = samples.len();
    let x_at = |i: usize| i as f64 / (n - 1) as f64;
    // exposure at code 128 by linear interpolation on the (monotonic) samples
    let target = 128.0 / 255.0;
    let mut x128 = None;
    for i in 1..n {
        let (a, b) = (samples[i - 1], samples[i]);
        if a <= target && b >= target && b > a {
            x128 = Some(x_at(i - 1) + (target - a) / (b - a) * (x_at(i) - x_at(i - 1)));
            break;
        }
    }
    let Some(x128) = x128 else {
        return Vec::new();
    };
    (1..n)
        .map(|i| ((x_at(i) / x128).log2(), samples[i] * 255.0))
        .collect()
}

/// The response plot: per channel, log2 relative exposure (x) against code (y); the truth
/// (from [`read_truth_curve`]) dashed in black when given.
pub fn response_plot(curve: &ResponseCurve, truth: Option<&[f64]>) -> Canvas {
    let names = ["red", "green", "blue"];
    let nc = curve.n_channels();
    let mut series: Vec<Series> = (0..nc)
        .map(|c| Series {
            points: (0..256)
                .map(|z| (curve.g[c][z] / std::f64::consts::LN_2, z as f64))
                .filter(|p| p.0.is_finite())
                .collect(),
            colour: if nc == 1 { [60, 60, 60] } else { CHANNEL[c] },
            dash: 0.0,
            label: if nc == 1 {
                "recovered".into()
            } else {
                format!("recovered {}", names[c])
            },
            markers: false,
        })
        .collect();
    if let Some(t) = truth {
        let pts: Vec<(f64, f64)> = {
            // clip the truth to the recovered curve's exposure range (plus a stop)
            let lo = series
                .iter()
                .flat_map(|s| s.points.iter().map(|p| p.0))
                .fold(f64::MAX, f64::min)
                - 1.0;
            truth_points(t).into_iter().filter(|p| p.0 >= lo).collect()
        };
        series.push(Series {
            points: pts,
            colour: BLACK,
            dash: 6.0,
            label: "true curve".into(),
            markers: false,
        });
    }
    LinePlot {
        title: "Camera response".into(),
        x_label: "log2 relative exposure (code 128 in green = 0)".into(),
        y_label: "code".into(),
        series,
        log_y: false,
        width: 720,
        height: 480,
        legend_right: false,
    }
    .render()
}

/// The convergence plot: energy per iteration of the deblur loop (log scale when it spans more
/// than a factor of ten).
pub fn convergence_plot(energy: &[f64]) -> Canvas {
    let pos: Vec<f64> = energy
        .iter()
        .copied()
        .filter(|e| *e > 0.0 && e.is_finite())
        .collect();
    let log_y = pos.len() == energy.len()
        && pos.len() >= 2
        && pos.iter().cloned().fold(f64::MIN, f64::max)
            > 10.0 * pos.iter().cloned().fold(f64::MAX, f64::min);
    LinePlot {
        title: "Deblur convergence".into(),
        x_label: "iteration".into(),
        y_label: if log_y {
            "energy (log scale)"
        } else {
            "energy"
        }
        .into(),
        series: vec![Series {
            points: energy
                .iter()
                .enumerate()
                .map(|(i, &e)| ((i + 1) as f64, e))
                .collect(),
            colour: CHANNEL[2],
            dash: 0.0,
            label: "energy".into(),
            markers: true,
        }],
        log_y,
        width: 720,
        height: 420,
        legend_right: true,
    }
    .render()
}

/// An exposure time as photographers write it: `1/250 s`, `0.3 s`, `2 s`.
pub fn format_time(t: f64) -> String {
    if t > 0.0 && t < 0.4 {
        let inv = 1.0 / t;
        return if (inv - inv.round()).abs() < 0.02 * inv {
            format!("1/{} s", inv.round())
        } else {
            format!("1/{inv:.1} s")
        };
    }
    let s = format!("{t:.2}");
    format!("{} s", s.trim_end_matches('0').trim_end_matches('.'))
}

/// A kernel for the montage: taps (row-major, `size * size`), size, and the frame's exposure
/// time in seconds.
pub type KernelTile<'a> = (&'a [f32], usize, f64);

/// The kernels montage: one tile per frame, labelled with the frame number, exposure time and
/// kernel size. All tiles share one scale (the largest kernel fills its tile; smaller ones sit
/// centred), so that extents compare; brightness is normalised to each kernel's peak.
pub fn kernels_montage(kernels: &[KernelTile]) -> Canvas {
    const TILE: usize = 160;
    const GAP: usize = 16;
    let n = kernels.len().max(1);
    let cols = n.min(5);
    let rows = n.div_ceil(cols);
    let w = GAP + cols * (TILE + GAP);
    let h = 44 + rows * (TILE + 40);
    let mut c = Canvas::new(w, h);
    c.text_centred(w as i64 / 2, 12, "Blur kernels", 2, BLACK);
    let common = kernels.iter().map(|k| k.1).max().unwrap_or(1).max(1);
    for (k, &(taps, size, time)) in kernels.iter().enumerate() {
        let (col, row) = (k % cols, k / cols);
        let (ox, oy) = (
            (GAP + col * (TILE + GAP)) as i64,
            (44 + row * (TILE + 40)) as i64,
        );
        let peak = taps.iter().cloned().fold(0f32, f32::max).max(1e-12);
        let size = size.max(1);
        let off = (common - size) / 2;
        for y in 0..TILE {
            for x in 0..TILE {
                let (gx, gy) = (x * common / TILE, y * common / TILE);
                let inside = gx >= off && gy >= off && gx - off < size && gy - off < size;
                let v = if inside {
                    taps.get((gy - off) * size + gx - off)
                        .copied()
                        .unwrap_or(0.0)
                        .max(0.0)
                        / peak
                } else {
                    0.0
                };
                // black background, kernel in a warm ramp (black -> orange -> white)
                let r = (v * 2.0).min(1.0);
                let g = (v * 1.5 - 0.3).clamp(0.0, 1.0);
                let b = (v * 2.0 - 1.0).clamp(0.0, 1.0);
                c.put(
                    ox + x as i64,
                    oy + y as i64,
                    [(r * 255.0) as u8, (g * 255.0) as u8, (b * 255.0) as u8],
                );
            }
        }
        c.rect(ox - 1, oy - 1, TILE as i64 + 2, TILE as i64 + 2, AXIS);
        let label = format!("#{k}  {}  {size}x{size}", format_time(time));
        c.text_centred(ox + TILE as i64 / 2, oy + TILE as i64 + 8, &label, 1, BLACK);
    }
    c
}

/// The trusted-frame map: each output pixel coloured by the frame the merge trusted most
/// (palette [`PALETTE`]), with a legend of frame numbers and exposure times. Large maps are
/// shown at most `max_width` pixels wide (nearest neighbour).
pub fn trusted_map(trusted: &Plane<u8>, times: &[f64], max_width: usize) -> Canvas {
    let (tw, th) = (trusted.width().max(1), trusted.height().max(1));
    let scale = (max_width as f64 / tw as f64).min(1.0);
    let (mw, mh) = (
        ((tw as f64 * scale).round() as usize).max(1),
        ((th as f64 * scale).round() as usize).max(1),
    );
    let legend_h = 30 + 18 * times.len().div_ceil(4).max(1);
    // wide enough for the title and up to four legend columns of 170 px
    let w = mw.max(360).max(170 * times.len().clamp(1, 4)) + 20;
    let h = 40 + mh + legend_h;
    let mut c = Canvas::new(w, h);
    c.text_centred(w as i64 / 2, 10, "Frame trusted most per pixel", 2, BLACK);
    let (ox, oy) = (10i64, 36i64);
    for y in 0..mh {
        for x in 0..mw {
            let sx = ((x as f64 + 0.5) / scale) as usize;
            let sy = ((y as f64 + 0.5) / scale) as usize;
            let f = trusted.get(sx.min(tw - 1), sy.min(th - 1)) as usize;
            c.put(ox + x as i64, oy + y as i64, PALETTE[f % PALETTE.len()]);
        }
    }
    let mut counts = vec![0usize; times.len().max(1)];
    for &f in trusted.data() {
        if let Some(n) = counts.get_mut(f as usize) {
            *n += 1;
        }
    }
    let ly = oy + mh as i64 + 12;
    for (i, &t) in times.iter().enumerate() {
        let (col, row) = ((i % 4) as i64, (i / 4) as i64);
        let (x, y) = (ox + col * 170, ly + row * 18);
        c.fill_rect(x, y, 12, 12, PALETTE[i % PALETTE.len()]);
        c.rect(x, y, 12, 12, AXIS);
        let share =
            100.0 * counts.get(i).copied().unwrap_or(0) as f64 / trusted.len().max(1) as f64;
        c.text(
            x + 18,
            y + 2,
            &format!("#{i} {} {share:.0}%", format_time(t)),
            1,
            BLACK,
        );
    }
    c
}

/// What [`write_plots`] draws from; absent parts are skipped.
#[derive(Default)]
pub struct PlotInput<'a> {
    /// The recovered response.
    pub curve: Option<&'a ResponseCurve>,
    /// The true response samples ([`read_truth_curve`]).
    pub truth: Option<&'a [f64]>,
    /// The kernels, one per frame (sorted order): (taps, size, exposure time in s).
    pub kernels: Vec<KernelTile<'a>>,
    /// Energy per iteration of the deblur loop.
    pub energy: &'a [f64],
    /// Per output pixel, the index of the frame trusted most.
    pub trusted: Option<&'a Plane<u8>>,
    /// Exposure time of each frame, seconds (sorted order).
    pub times: &'a [f64],
}

/// Writes the plots into `dir` (created if missing): response.png, kernels.png,
/// convergence.png, trusted.png, each only when its data is there. Returns the files written.
pub fn write_plots(dir: &Path, input: &PlotInput) -> Result<Vec<PathBuf>, Error> {
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let mut written = Vec::new();
    let mut save = |name: &str, c: Canvas| -> Result<(), Error> {
        let p = dir.join(name);
        c.save(&p)?;
        written.push(p);
        Ok(())
    };
    if let Some(curve) = input.curve {
        save("response.png", response_plot(curve, input.truth))?;
    }
    if !input.kernels.is_empty() {
        save("kernels.png", kernels_montage(&input.kernels))?;
    }
    if !input.energy.is_empty() {
        save("convergence.png", convergence_plot(input.energy))?;
    }
    if let Some(t) = input.trusted {
        save("trusted.png", trusted_map(t, input.times, 1200))?;
    }
    Ok(written)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn count(c: &Canvas, col: Rgb) -> usize {
        c.data.chunks(3).filter(|p| *p == col).count()
    }

    #[test]
    fn ticks_are_round_and_cover() {
        assert_eq!(
            nice_ticks(0.0, 255.0, 6),
            vec![0.0, 50.0, 100.0, 150.0, 200.0, 250.0]
        );
        assert_eq!(nice_ticks(0.0, 255.0, 5), vec![0.0, 100.0, 200.0]);
        assert_eq!(nice_ticks(-7.3, 2.1, 8), vec![-6.0, -4.0, -2.0, 0.0, 2.0]);
        assert_eq!(format_time(1.0 / 250.0), "1/250 s");
        assert_eq!(format_time(0.5), "0.5 s");
        assert_eq!(format_time(2.0), "2 s");
    }

    #[test]
    fn text_draws_ink_inside_its_box() {
        let mut c = Canvas::new(40, 20);
        c.text(2, 2, "Hi", 2, BLACK);
        let ink = count(&c, BLACK);
        // 'H' has 7+1+1+1+7 pixels, 'i' 2+6+1: (17 + 9) * 4 at scale 2
        assert_eq!(ink, 104);
        for y in 0..20 {
            for x in 0..40 {
                if c.get(x, y) == BLACK {
                    assert!((2..2 + 22).contains(&x) && (2..2 + 16).contains(&y));
                }
            }
        }
        let mut u = Canvas::new(20, 40);
        u.text_up(2, 20, "Hi", 2, BLACK);
        assert_eq!(count(&u, BLACK), 104);
    }

    #[test]
    fn response_plot_draws_channels_and_truth() {
        let mut curve = ResponseCurve::linear(3);
        // separate the channels by a stop each so that none hides another
        for c in 0..3 {
            for v in curve.g[c].iter_mut() {
                *v += (c as f64 - 1.0) * std::f64::consts::LN_2;
            }
        }
        let truth: Vec<f64> = (0..1024)
            .map(|i| (i as f64 / 1023.0).powf(1.0 / 2.2))
            .collect();
        let c = response_plot(&curve, Some(&truth));
        assert_eq!((c.width, c.height), (720, 480));
        for col in CHANNEL {
            assert!(count(&c, col) > 300, "{col:?} curve missing");
        }
        // the truth's dashes and the legend's black text
        assert!(count(&c, BLACK) > 500);
        // the truth scaled like the curve: code 128 at exposure 1 (log2 = 0)
        let tp = truth_points(&truth);
        let near = tp
            .iter()
            .min_by(|a, b| a.0.abs().total_cmp(&b.0.abs()))
            .unwrap();
        assert!((near.1 - 128.0).abs() < 1.0, "{near:?}");
    }

    #[test]
    fn kernels_montage_has_a_tile_per_frame() {
        let mut k = vec![0f32; 9 * 9];
        for i in 0..9 {
            k[4 * 9 + i] = 1.0 / 9.0; // horizontal line
        }
        let d = vec![0f32; 25]
            .into_iter()
            .enumerate()
            .map(|(i, _)| if i == 12 { 1.0 } else { 0.0 })
            .collect::<Vec<_>>();
        let c = kernels_montage(&[(&k, 9, 1.0 / 60.0), (&d, 5, 0.25), (&k, 9, 1.0)]);
        assert_eq!(c.width, 16 + 3 * 176);
        // tile 0: the kernel's row is bright at the tile's middle row, black above
        let (ox, oy) = (16, 44);
        assert!(c.get(ox + 80, oy + 80)[0] > 200);
        assert_eq!(c.get(ox + 80, oy + 20), [0, 0, 0]);
        // tile 1 (a delta): bright only at its centre
        let ox1 = 16 + 176;
        assert!(c.get(ox1 + 80, oy + 80)[0] > 200);
        assert_eq!(c.get(ox1 + 10, oy + 80), [0, 0, 0]);
    }

    #[test]
    fn trusted_map_colours_and_legend() {
        let t = Plane::from_fn(300, 100, |x, _| (x / 100) as u8);
        let c = trusted_map(&t, &[0.01, 0.1, 1.0], 1200);
        for (f, &colour) in PALETTE.iter().enumerate().take(3) {
            // each third takes a third of the map
            assert_eq!(count(&c, colour), 100 * 100 + 100, "frame {f}"); // + legend swatch (10x10)
        }
        let big = Plane::from_fn(3000, 100, |_, _| 0u8);
        assert!(trusted_map(&big, &[1.0, 2.0], 1200).width <= 1220);
    }

    #[test]
    fn convergence_plot_uses_log_scale_for_wide_ranges() {
        let c = convergence_plot(&[1000.0, 100.0, 20.0, 10.0]);
        assert!(count(&c, CHANNEL[2]) > 200);
        let d = convergence_plot(&[5.0]);
        assert_eq!((d.width, d.height), (720, 420));
    }

    /// Plots from the evaluation data (true curve with a perturbed copy as "recovered", true
    /// kernels, a made-up energy trace and trusted map) into $SHARPHDR_LOOK (default
    /// /tmp/plots), to look at by hand.
    #[test]
    #[ignore]
    fn look_at_plots() {
        let out = std::env::var("SHARPHDR_LOOK").unwrap_or("/tmp/plots".into());
        let truth_path = Path::new("/work/evalout/dev/Desk-levin5/truth.json");
        let truth = read_truth_curve(truth_path).unwrap();
        let tp = truth_points(&truth);
        let mut curve = ResponseCurve::linear(3);
        for c in 0..3 {
            for z in 1..256 {
                let i = tp
                    .iter()
                    .position(|p| p.1 >= z as f64)
                    .unwrap_or(tp.len() - 1);
                curve.g[c][z] = tp[i].0 * std::f64::consts::LN_2 + 0.05 * (c as f64 - 1.0);
            }
            curve.g[c][0] = curve.g[c][1] - 0.5;
        }
        let v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(truth_path).unwrap()).unwrap();
        let mut ks = Vec::new();
        let mut times = Vec::new();
        for f in v["frames"].as_array().unwrap() {
            let rows = f["kernel"].as_array().unwrap();
            let taps: Vec<f32> = rows
                .iter()
                .flat_map(|r| {
                    r.as_array()
                        .unwrap()
                        .iter()
                        .map(|x| x.as_f64().unwrap() as f32)
                })
                .collect();
            ks.push((taps, rows.len()));
            times.push(f["time"].as_f64().unwrap());
        }
        let tiles: Vec<KernelTile> = ks
            .iter()
            .zip(&times)
            .map(|((t, s), &tm)| (t.as_slice(), *s, tm))
            .collect();
        let energy: Vec<f64> = (0..12).map(|i| 100.0 * 0.6f64.powi(i) + 3.0).collect();
        let trusted = Plane::from_fn(644, 874, |x, y| ((x / 130 + y / 300) % 5) as u8);
        write_plots(
            Path::new(&out),
            &PlotInput {
                curve: Some(&curve),
                truth: Some(&truth),
                kernels: tiles,
                energy: &energy,
                trusted: Some(&trusted),
                times: &times,
            },
        )
        .unwrap();
    }

    #[test]
    fn write_plots_writes_only_what_it_has() {
        let d = tempfile::tempdir().unwrap();
        let curve = ResponseCurve::linear(3);
        let t = Plane::filled(8, 8, 1u8);
        let files = write_plots(
            d.path(),
            &PlotInput {
                curve: Some(&curve),
                trusted: Some(&t),
                times: &[0.1, 0.2],
                ..Default::default()
            },
        )
        .unwrap();
        let names: Vec<_> = files
            .iter()
            .map(|p| p.file_name().unwrap().to_str().unwrap())
            .collect();
        assert_eq!(names, ["response.png", "trusted.png"]);
        let img = image::open(&files[0]).unwrap();
        assert_eq!((img.width(), img.height()), (720, 480));
    }
}
