//! A plain row-major 2-D grid, the data passed between pipeline stages.

use serde::{Deserialize, Serialize};

/// A `width × height` grid of `T`, row-major (`data[row * width + col]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Image<T> {
    pub width: usize,
    pub height: usize,
    pub data: Vec<T>,
}

impl<T: Clone> Image<T> {
    pub fn filled(width: usize, height: usize, value: T) -> Self {
        Self {
            width,
            height,
            data: vec![value; width * height],
        }
    }
}

impl<T> Image<T> {
    /// Wraps `data`; `None` when its length is not `width × height`.
    pub fn from_vec(width: usize, height: usize, data: Vec<T>) -> Option<Self> {
        (data.len() == width * height).then_some(Self {
            width,
            height,
            data,
        })
    }

    #[inline]
    pub fn index(&self, col: usize, row: usize) -> usize {
        row * self.width + col
    }

    #[inline]
    pub fn get(&self, col: usize, row: usize) -> &T {
        &self.data[row * self.width + col]
    }

    #[inline]
    pub fn get_mut(&mut self, col: usize, row: usize) -> &mut T {
        let i = row * self.width + col;
        &mut self.data[i]
    }

    pub fn row(&self, row: usize) -> &[T] {
        &self.data[row * self.width..(row + 1) * self.width]
    }

    pub fn rows(&self) -> std::slice::ChunksExact<'_, T> {
        self.data.chunks_exact(self.width.max(1))
    }

    pub fn len(&self) -> usize {
        self.data.len()
    }

    pub fn is_empty(&self) -> bool {
        self.data.is_empty()
    }
}

/// A grayscale image in floating point (radiometry as read, or normalised).
pub type GrayImage = Image<f32>;

/// A validity mask: `true` where the pixel holds data.
pub type Mask = Image<bool>;

impl Image<f32> {
    /// Bilinear value at fractional pixel-centre coordinates (the centre of pixel (0, 0) is
    /// (0, 0)), clamped to the outermost centres; non-finite neighbours are left out and the
    /// others' weights renormalised, so that voids do not grow.
    pub fn bilinear(&self, col: f64, row: f64) -> Option<f32> {
        if self.is_empty() || !(col.is_finite() && row.is_finite()) {
            return None;
        }
        let fc = col.clamp(0.0, (self.width - 1) as f64);
        let fr = row.clamp(0.0, (self.height - 1) as f64);
        let (c0, r0) = (fc.floor() as usize, fr.floor() as usize);
        let (c1, r1) = ((c0 + 1).min(self.width - 1), (r0 + 1).min(self.height - 1));
        let (tx, ty) = (fc - c0 as f64, fr - r0 as f64);
        let (mut sum, mut weight) = (0.0f64, 0.0f64);
        for (c, r, w) in [
            (c0, r0, (1.0 - tx) * (1.0 - ty)),
            (c1, r0, tx * (1.0 - ty)),
            (c0, r1, (1.0 - tx) * ty),
            (c1, r1, tx * ty),
        ] {
            let v = *self.get(c, r);
            if w > 0.0 && v.is_finite() {
                sum += v as f64 * w;
                weight += w;
            }
        }
        (weight > 1e-9).then(|| (sum / weight) as f32)
    }
}
