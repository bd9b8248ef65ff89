//! Tiles below a layer's lowest computed zoom, built from their four children (one zoom
//! finer) by NaN-aware 2×2 averaging into the parent's pixel grid.

use engine::image::Image;

use crate::source::TileData;

/// The parent of four `n × n` children (NW, NE, SW, SE, as [`engine::tiles::TileId::children`]
/// orders them; `None`: no data there) on the same `n × n` grid: each parent pixel is the
/// mean of the finite values of its 2×2 children pixels, NaN where all four are NaN.
/// `None` when no child holds data.
pub fn downsample_children(children: [Option<&TileData>; 4], n: usize) -> Option<TileData> {
    if children.iter().all(Option::is_none) {
        return None;
    }
    let mut heights = Image::filled(n, n, f32::NAN);
    let mut confidence = Image::filled(n, n, f32::NAN);
    for (quadrant, child) in children.iter().enumerate() {
        let Some(child) = child else { continue };
        let (c0, r0) = ((quadrant % 2) * n / 2, (quadrant / 2) * n / 2);
        for r in 0..n / 2 {
            for c in 0..n / 2 {
                let i = (r0 + r) * n + c0 + c;
                heights.data[i] = mean_of_block(&child.heights, 2 * c, 2 * r);
                confidence.data[i] = mean_of_block(&child.confidence, 2 * c, 2 * r);
            }
        }
    }
    if heights.data.iter().all(|h| h.is_nan()) {
        return None;
    }
    Some(TileData {
        heights,
        confidence,
        stage_timings: Vec::new(),
    })
}

/// Mean of the finite values of the 2×2 block at (`col`, `row`); NaN when there are none.
fn mean_of_block(image: &Image<f32>, col: usize, row: usize) -> f32 {
    let mut sum = 0.0f64;
    let mut count = 0u32;
    for (c, r) in [
        (col, row),
        (col + 1, row),
        (col, row + 1),
        (col + 1, row + 1),
    ] {
        if c < image.width && r < image.height {
            let v = *image.get(c, r);
            if v.is_finite() {
                sum += v as f64;
                count += 1;
            }
        }
    }
    if count == 0 {
        f32::NAN
    } else {
        (sum / count as f64) as f32
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tile(n: usize, f: impl Fn(usize, usize) -> f32) -> TileData {
        let mut heights = Image::filled(n, n, f32::NAN);
        for r in 0..n {
            for c in 0..n {
                *heights.get_mut(c, r) = f(c, r);
            }
        }
        TileData {
            confidence: heights.clone(),
            heights,
            stage_timings: Vec::new(),
        }
    }

    #[test]
    fn parents_average_finite_children_pixels_per_quadrant() {
        let n = 4;
        let nw = tile(n, |c, r| (c + 10 * r) as f32);
        // One NaN in the NE child's first block: the mean of the other three.
        let ne = tile(n, |c, r| if (c, r) == (0, 0) { f32::NAN } else { 100.0 });
        let se = tile(n, |_, _| f32::NAN);
        let parent = downsample_children([Some(&nw), Some(&ne), None, Some(&se)], n).unwrap();
        // NW block (0,0): values 0, 1, 10, 11.
        assert_eq!(*parent.heights.get(0, 0), 5.5);
        // NW block (1,1) → child pixels (2..4, 2..4): 22, 23, 32, 33.
        assert_eq!(*parent.heights.get(1, 1), 27.5);
        assert_eq!(*parent.heights.get(2, 0), 100.0);
        assert!(parent.heights.get(0, 2).is_nan(), "absent SW child");
        assert!(parent.heights.get(3, 3).is_nan(), "all-NaN SE child");
        assert_eq!(*parent.confidence.get(1, 1), 27.5);
    }

    #[test]
    fn no_data_in_any_child_is_no_parent() {
        let empty = tile(4, |_, _| f32::NAN);
        assert!(downsample_children([None, None, None, None], 4).is_none());
        assert!(downsample_children([Some(&empty), None, None, None], 4).is_none());
    }
}
