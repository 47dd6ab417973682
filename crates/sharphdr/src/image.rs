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
/// What the values mean depends on where it is used: code values in `[0, 255]` for decoded
/// frames ([`crate::bracket::Frame`]), linear scene-referred radiance for results.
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
