//! Owned image buffers: [`Plane`] (one channel, row-major, contiguous, no stride) and
//! [`Image`] (one or three planes of `f32`).
//!
//! Conventions: pixel (x, y) has x to the right and y down, index `y * width + x`. Pixel
//! centres sit at integer coordinates; the image centre is `((w - 1) / 2, (h - 1) / 2)`.

/// One channel of `T`, row-major and contiguous.
#[derive(Clone, Debug, PartialEq)]
pub struct Plane<T> {
    width: usize,
    height: usize,
    data: Vec<T>,
}

impl<T: Copy + Default> Plane<T> {
    /// A plane of `T::default()`.
    pub fn new(width: usize, height: usize) -> Self {
        Self::filled(width, height, T::default())
    }

    /// A plane filled with `value`.
    pub fn filled(width: usize, height: usize, value: T) -> Self {
        Plane {
            width,
            height,
            data: vec![value; width * height],
        }
    }

    /// Wraps `data` (row-major). Panics if `data.len() != width * height` (a programming error).
    pub fn from_vec(width: usize, height: usize, data: Vec<T>) -> Self {
        assert_eq!(data.len(), width * height, "plane data length");
        Plane {
            width,
            height,
            data,
        }
    }

    /// Builds a plane from a function of (x, y).
    pub fn from_fn(width: usize, height: usize, mut f: impl FnMut(usize, usize) -> T) -> Self {
        let mut data = Vec::with_capacity(width * height);
        for y in 0..height {
            for x in 0..width {
                data.push(f(x, y));
            }
        }
        Plane {
            width,
            height,
            data,
        }
    }

    pub fn width(&self) -> usize {
        self.width
    }
    pub fn height(&self) -> usize {
        self.height
    }
    /// Number of pixels.
    pub fn len(&self) -> usize {
        self.data.len()
    }
    pub fn is_empty(&self) -> bool {
        self.data.is_empty()
    }
    pub fn data(&self) -> &[T] {
        &self.data
    }
    pub fn data_mut(&mut self) -> &mut [T] {
        &mut self.data
    }
    pub fn into_vec(self) -> Vec<T> {
        self.data
    }
    #[inline]
    pub fn get(&self, x: usize, y: usize) -> T {
        self.data[y * self.width + x]
    }
    #[inline]
    pub fn set(&mut self, x: usize, y: usize, v: T) {
        self.data[y * self.width + x] = v;
    }
    pub fn row(&self, y: usize) -> &[T] {
        &self.data[y * self.width..(y + 1) * self.width]
    }
    pub fn row_mut(&mut self, y: usize) -> &mut [T] {
        &mut self.data[y * self.width..(y + 1) * self.width]
    }
    /// Applies `f` to every pixel, giving a new plane.
    pub fn map<U: Copy + Default>(&self, f: impl Fn(T) -> U) -> Plane<U> {
        Plane {
            width: self.width,
            height: self.height,
            data: self.data.iter().map(|&v| f(v)).collect(),
        }
    }
}

impl Plane<f32> {
    /// Bilinear sample at real coordinates (x, y); `None` outside `[0, w-1] x [0, h-1]`.
    #[inline]
    pub fn sample_bilinear(&self, x: f32, y: f32) -> Option<f32> {
        let (w, h) = (self.width as f32, self.height as f32);
        if !(x >= 0.0 && y >= 0.0 && x <= w - 1.0 && y <= h - 1.0) {
            return None;
        }
        let x0 = (x.floor() as usize).min(self.width.saturating_sub(2));
        let y0 = (y.floor() as usize).min(self.height.saturating_sub(2));
        let fx = x - x0 as f32;
        let fy = y - y0 as f32;
        let x1 = (x0 + 1).min(self.width - 1);
        let y1 = (y0 + 1).min(self.height - 1);
        let a = self.get(x0, y0) * (1.0 - fx) + self.get(x1, y0) * fx;
        let b = self.get(x0, y1) * (1.0 - fx) + self.get(x1, y1) * fx;
        Some(a * (1.0 - fy) + b * fy)
    }
}

/// A planar `f32` image of one (grey) or three (R, G, B) channels, all the same size.
///
/// What the values mean depends on where it is used: code values in `[0, 255]` for warped
/// frames (decoded frames keep their compact [`Codes`]), linear scene-referred radiance for
/// results.
#[derive(Clone, Debug, PartialEq)]
pub struct Image {
    pub channels: Vec<Plane<f32>>,
}

impl Image {
    /// An image of `n` zero channels.
    pub fn new(width: usize, height: usize, n: usize) -> Self {
        Image {
            channels: (0..n).map(|_| Plane::new(width, height)).collect(),
        }
    }
    /// Wraps planes; panics if they differ in size or there are none (a programming error).
    pub fn from_planes(channels: Vec<Plane<f32>>) -> Self {
        assert!(!channels.is_empty());
        let (w, h) = (channels[0].width(), channels[0].height());
        assert!(channels.iter().all(|p| p.width() == w && p.height() == h));
        Image { channels }
    }
    pub fn width(&self) -> usize {
        self.channels[0].width()
    }
    pub fn height(&self) -> usize {
        self.channels[0].height()
    }
    pub fn n_channels(&self) -> usize {
        self.channels.len()
    }
    /// Rec. 709 luminance for RGB, the channel itself for grey.
    pub fn luminance(&self) -> Plane<f32> {
        if self.channels.len() < 3 {
            return self.channels[0].clone();
        }
        let (r, g, b) = (
            self.channels[0].data(),
            self.channels[1].data(),
            self.channels[2].data(),
        );
        let data = r
            .iter()
            .zip(g)
            .zip(b)
            .map(|((&r, &g), &b)| 0.2126 * r + 0.7152 * g + 0.0722 * b)
            .collect();
        Plane::from_vec(self.width(), self.height(), data)
    }
    /// The channel used for geometry (alignment, kernels): green for RGB, the only one for grey.
    pub fn guide_channel(&self) -> &Plane<f32> {
        if self.channels.len() >= 3 {
            &self.channels[1]
        } else {
            &self.channels[0]
        }
    }
}

/// The stored samples of [`Codes`]: 8-bit or 16-bit, interleaved by pixel.
#[derive(Clone, Debug, PartialEq)]
pub enum CodeData {
    /// 8-bit samples; the code value is the sample itself.
    U8(Vec<u8>),
    /// 16-bit samples; the code value is the sample divided by 257 (so 65535 is 255).
    U16(Vec<u16>),
}

/// A decoded frame's code values, compact: the decoder's own 8- or 16-bit samples,
/// interleaved by pixel (`(y * width + x) * n_channels + c`), one or three channels.
///
/// This is 4x (8-bit) or 2x (16-bit) smaller than planar `f32` codes; stages read it as `f32`
/// code values in `[0, 255]` through [`Codes::get`], [`Codes::row_into`], [`Codes::channel`]
/// or [`Codes::to_image`]: 8-bit samples convert exactly, 16-bit ones as `v as f32 / 257.0`.
#[derive(Clone, Debug, PartialEq)]
pub struct Codes {
    width: usize,
    height: usize,
    n_channels: usize,
    data: CodeData,
}

impl Codes {
    /// Wraps interleaved samples. Panics if `data` does not hold `width * height *
    /// n_channels` samples or `n_channels` is not 1 or 3 (a programming error).
    pub fn new(width: usize, height: usize, n_channels: usize, data: CodeData) -> Self {
        let len = match &data {
            CodeData::U8(v) => v.len(),
            CodeData::U16(v) => v.len(),
        };
        assert!(n_channels == 1 || n_channels == 3, "1 or 3 channels");
        assert_eq!(len, width * height * n_channels, "code data length");
        Codes {
            width,
            height,
            n_channels,
            data,
        }
    }

    /// Quantises an `f32` code image (values in `[0, 255]`) to `bits` (8 or 16) per sample:
    /// rounds `v` (8-bit) or `v * 257` (16-bit) to the nearest sample, clamped. Integer codes
    /// (8-bit) and codes written as `k / 257` (16-bit) round-trip exactly through
    /// [`Codes::to_image`].
    pub fn from_image(img: &Image, bits: u8) -> Self {
        let (w, h, nc) = (img.width(), img.height(), img.n_channels());
        let at = |i: usize| img.channels[i % nc].data()[i / nc];
        let data = if bits <= 8 {
            CodeData::U8(
                (0..w * h * nc)
                    .map(|i| at(i).round().clamp(0.0, 255.0) as u8)
                    .collect(),
            )
        } else {
            CodeData::U16(
                (0..w * h * nc)
                    .map(|i| (at(i) * 257.0).round().clamp(0.0, 65535.0) as u16)
                    .collect(),
            )
        };
        Codes::new(w, h, nc, data)
    }

    /// Width in pixels.
    pub fn width(&self) -> usize {
        self.width
    }
    /// Height in pixels.
    pub fn height(&self) -> usize {
        self.height
    }
    /// 1 (grey) or 3 (R, G, B).
    pub fn n_channels(&self) -> usize {
        self.n_channels
    }
    /// Bits per stored sample: 8 or 16.
    pub fn bits(&self) -> u8 {
        match self.data {
            CodeData::U8(_) => 8,
            CodeData::U16(_) => 16,
        }
    }
    /// The stored samples.
    pub fn data(&self) -> &CodeData {
        &self.data
    }
    /// The stored samples, taken out (no copy).
    pub fn into_data(self) -> CodeData {
        self.data
    }
    /// Bytes held by the samples.
    pub fn bytes(&self) -> usize {
        match &self.data {
            CodeData::U8(v) => v.len(),
            CodeData::U16(v) => v.len() * 2,
        }
    }
    /// The channel used for geometry: green for RGB, the only one for grey.
    pub fn guide_index(&self) -> usize {
        if self.n_channels >= 3 {
            1
        } else {
            0
        }
    }

    /// The code value of channel `c` at pixel (x, y), in `[0, 255]`.
    #[inline]
    pub fn get(&self, c: usize, x: usize, y: usize) -> f32 {
        self.at((y * self.width + x) * self.n_channels + c)
    }

    /// The code value of the sample at interleaved index `i`.
    #[inline]
    pub(crate) fn at(&self, i: usize) -> f32 {
        match &self.data {
            CodeData::U8(v) => v[i] as f32,
            CodeData::U16(v) => v[i] as f32 / 257.0,
        }
    }

    /// Writes row `y` of channel `c` as `f32` code values into `out` (length `width`).
    pub fn row_into(&self, c: usize, y: usize, out: &mut [f32]) {
        self.span_into(c, y, 0, &mut out[..self.width]);
    }

    /// Writes the code values of channel `c` at pixels `(x0 + i, y)` into `out[i]` (the span
    /// must lie inside the row). The samples are read a pixel's worth at a time, so that
    /// the loop vectorises for one, three and four channels.
    pub fn span_into(&self, c: usize, y: usize, x0: usize, out: &mut [f32]) {
        // inlined with a constant `nc` for the common layouts, so that each loop vectorises
        #[inline(always)]
        fn gather<T: Copy>(src: &[T], nc: usize, c: usize, out: &mut [f32], f: impl Fn(T) -> f32) {
            let src = &src[..out.len() * nc];
            for (o, px) in out.iter_mut().zip(src.chunks_exact(nc)) {
                *o = f(px[c]);
            }
        }
        fn any<T: Copy>(src: &[T], nc: usize, c: usize, out: &mut [f32], f: impl Fn(T) -> f32) {
            match nc {
                1 => gather(src, 1, c, out, f),
                3 => gather(src, 3, c, out, f),
                4 => gather(src, 4, c, out, f),
                _ => gather(src, nc, c, out, f),
            }
        }
        let (w, nc) = (self.width, self.n_channels);
        assert!(c < nc && x0 + out.len() <= w, "span outside the frame");
        let start = (y * w + x0) * nc;
        match &self.data {
            CodeData::U8(v) => any(&v[start..], nc, c, out, |z| z as f32),
            CodeData::U16(v) => any(&v[start..], nc, c, out, |z| z as f32 / 257.0),
        }
    }

    /// Channel `c` as a planar `f32` code plane (a new buffer; rows in parallel).
    pub fn channel(&self, c: usize) -> Plane<f32> {
        use rayon::prelude::*;
        let mut p = Plane::<f32>::new(self.width, self.height);
        p.data_mut()
            .par_chunks_mut(self.width.max(1))
            .enumerate()
            .for_each(|(y, row)| self.row_into(c, y, row));
        p
    }

    /// The guide channel ([`Codes::guide_index`]) as an `f32` plane.
    pub fn guide(&self) -> Plane<f32> {
        self.channel(self.guide_index())
    }

    /// Every channel as a planar `f32` [`Image`] of code values (a new buffer, 4 bytes per
    /// sample).
    pub fn to_image(&self) -> Image {
        Image::from_planes((0..self.n_channels).map(|c| self.channel(c)).collect())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// 8-bit codes are exact; 16-bit ones read as v / 257 and round-trip through
    /// `from_image`; accessors agree with each other.
    #[test]
    fn codes_round_trip_and_accessors_agree() {
        let img = Image::from_planes(
            (0..3)
                .map(|c| Plane::from_fn(5, 4, |x, y| ((x * 50 + y * 7 + c * 3) % 256) as f32))
                .collect(),
        );
        let c8 = Codes::from_image(&img, 8);
        assert_eq!((c8.bits(), c8.bytes(), c8.n_channels()), (8, 60, 3));
        assert_eq!(c8.to_image(), img);
        assert_eq!(c8.get(2, 3, 1), img.channels[2].get(3, 1));
        assert_eq!(c8.guide(), img.channels[1]);
        let mut row = vec![0.0; 5];
        c8.row_into(0, 2, &mut row);
        assert_eq!(row, img.channels[0].row(2));

        let g16 = Plane::from_fn(6, 2, |x, y| (x * 9000 + y * 11) as f32 / 257.0);
        let c16 = Codes::from_image(&Image::from_planes(vec![g16.clone()]), 16);
        assert_eq!((c16.bits(), c16.bytes(), c16.guide_index()), (16, 24, 0));
        assert_eq!(c16.to_image().channels[0], g16);
        assert_eq!(c16.get(0, 5, 1), (5 * 9000 + 11) as f32 / 257.0);
        // out of range values are clamped, fractions rounded
        let odd = Image::from_planes(vec![Plane::from_vec(2, 1, vec![-3.0, 300.7])]);
        assert_eq!(
            Codes::from_image(&odd, 8).to_image().channels[0].data(),
            &[0.0, 255.0]
        );
    }
}
