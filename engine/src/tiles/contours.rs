//! Contour lines of a height grid: marching squares over the squares of four cell
//! centres, the crossings linearly interpolated along the squares' sides (as
//! `gdal_contour`), joined into polylines.
//!
//! Positions are in the grid's pixel coordinates, GDAL's convention: the centre of cell
//! (col, row) is (col + 0.5, row + 0.5). Every line runs with the higher ground on its
//! right, so closed lines around hills are clockwise on a map. A square with a NaN corner
//! holds no contour: lines stop at the edge of the data.

use std::collections::HashMap;

use crate::image::Image;

/// The heights `offset_m + k · interval_m` for every integer k.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Levels {
    pub interval_m: f64,
    pub offset_m: f64,
}

impl Levels {
    /// The indices k of the levels in `[min, max)`, the heights a square spanning `min`
    /// to `max` crosses (a corner exactly at a level counts as below it).
    fn crossed(&self, min: f64, max: f64) -> std::ops::Range<i64> {
        if !self.is_exact(min) || !self.is_exact(max) {
            return 0..0;
        }
        let first = ((min - self.offset_m) / self.interval_m).floor() as i64;
        let first = if self.height(first) < min {
            first + 1
        } else {
            first
        };
        let end = ((max - self.offset_m) / self.interval_m).ceil() as i64;
        let end = if self.height(end - 1) >= max {
            end - 1
        } else {
            end
        };
        first..end.max(first)
    }

    pub fn height(&self, k: i64) -> f64 {
        self.offset_m + k as f64 * self.interval_m
    }

    /// How many levels lie in `[min, max)`; `None` when they are too many to say exactly
    /// (more than about 10¹⁵ intervals from the offset).
    pub fn count_between(&self, min: f64, max: f64) -> Option<u64> {
        if !self.is_exact(min) || !self.is_exact(max) {
            return None;
        }
        let r = self.crossed(min, max);
        Some((r.end - r.start) as u64)
    }

    /// Whether heights near `h_m` are few enough intervals from the offset to be exact.
    fn is_exact(&self, h_m: f64) -> bool {
        ((h_m - self.offset_m) / self.interval_m).abs() < 9.0e15
    }
}

/// A "nice" interval (1, 2, 2.5 or 5 × 10ⁿ m) giving about `target` levels over
/// `range_m`; 1 m for a flat area.
pub fn nice_interval_m(range_m: f64, target: f64) -> f64 {
    if !(range_m > 0.0 && range_m.is_finite()) {
        return 1.0;
    }
    let raw = range_m / target;
    let decade = 10f64.powf(raw.log10().floor());
    [1.0, 2.0, 2.5, 5.0, 10.0]
        .iter()
        .map(|m| m * decade)
        .find(|&step| step >= raw)
        .unwrap_or(10.0 * decade)
}

/// One contour line: its level and its vertices (pixel coordinates); a closed line ends
/// where it starts.
#[derive(Debug, Clone, PartialEq)]
pub struct ContourLine {
    pub level_m: f64,
    pub points_px: Vec<(f64, f64)>,
}

/// More segments than the caller allows.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("the contours need more than {limit} segments")]
pub struct TooManySegments {
    pub limit: usize,
}

/// A crossing of a level on one side of a square, named by that side so that the two
/// squares sharing it name it alike.
type SideId = u64;

/// A piece of contour inside one square, from one side's crossing to another's.
#[derive(Debug, Clone, Copy)]
struct Segment {
    level: i64,
    from: SideId,
    to: SideId,
    from_px: (f64, f64),
    to_px: (f64, f64),
}

/// The contour lines of `heights` at every level of `levels` within its range, at most
/// `max_segments` squares' pieces in all.
pub fn contour_lines(
    heights: &Image<f32>,
    levels: Levels,
    max_segments: usize,
) -> Result<Vec<ContourLine>, TooManySegments> {
    let segments = square_segments(heights, levels, max_segments)?;
    let mut by_level: HashMap<i64, Vec<Segment>> = HashMap::new();
    for s in segments {
        by_level.entry(s.level).or_default().push(s);
    }
    let mut keys: Vec<i64> = by_level.keys().copied().collect();
    keys.sort_unstable();
    Ok(keys
        .into_iter()
        .flat_map(|k| {
            let level_m = levels.height(k);
            join(&by_level[&k])
                .into_iter()
                .map(move |points_px| ContourLine { level_m, points_px })
        })
        .collect())
}

/// The four corners of a square, clockwise from the upper left.
const UPPER_LEFT: usize = 0;
const UPPER_RIGHT: usize = 1;
const LOWER_RIGHT: usize = 2;
const LOWER_LEFT: usize = 3;

/// The sides of a square, each from corner `i` to corner `i + 1` (clockwise): upper,
/// right, lower, left. The sides next to corner `i` are `i` and `i + 3` (mod 4).
fn sides_next_to(corner: usize) -> (usize, usize) {
    (corner, (corner + 3) % 4)
}

fn square_segments(
    heights: &Image<f32>,
    levels: Levels,
    max_segments: usize,
) -> Result<Vec<Segment>, TooManySegments> {
    let (w, h) = (heights.width, heights.height);
    let mut segments = Vec::new();
    for row in 0..h.saturating_sub(1) {
        for col in 0..w.saturating_sub(1) {
            let values = [
                *heights.get(col, row),
                *heights.get(col + 1, row),
                *heights.get(col + 1, row + 1),
                *heights.get(col, row + 1),
            ]
            .map(f64::from);
            if values.iter().any(|v| v.is_nan()) {
                continue;
            }
            let min = values.iter().copied().fold(f64::INFINITY, f64::min);
            let max = values.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            for level in levels.crossed(min, max) {
                let square = Square {
                    col,
                    row,
                    width: w,
                    values,
                    level_m: levels.height(level),
                };
                square.add_segments(level, &mut segments);
                if segments.len() > max_segments {
                    return Err(TooManySegments {
                        limit: max_segments,
                    });
                }
            }
        }
    }
    Ok(segments)
}

/// One square of four cell centres, at one level.
struct Square {
    col: usize,
    row: usize,
    width: usize,
    values: [f64; 4],
    level_m: f64,
}

impl Square {
    fn corner_px(&self, corner: usize) -> (f64, f64) {
        let (dc, dr) = [(0, 0), (1, 0), (1, 1), (0, 1)][corner];
        ((self.col + dc) as f64 + 0.5, (self.row + dr) as f64 + 0.5)
    }

    fn is_high(&self, corner: usize) -> bool {
        self.values[corner] > self.level_m
    }

    /// The side's name shared with the neighbouring square, and where the level crosses
    /// it, interpolated in one fixed direction (left to right, top to bottom) so that
    /// both squares compute the same point.
    fn crossing(&self, side: usize) -> (SideId, (f64, f64)) {
        let (a, b) = match side {
            0 => (UPPER_LEFT, UPPER_RIGHT),
            1 => (UPPER_RIGHT, LOWER_RIGHT),
            2 => (LOWER_LEFT, LOWER_RIGHT),
            _ => (UPPER_LEFT, LOWER_LEFT),
        };
        let (pa, pb) = (self.corner_px(a), self.corner_px(b));
        let t = (self.level_m - self.values[a]) / (self.values[b] - self.values[a]);
        let point = (pa.0 + t * (pb.0 - pa.0), pa.1 + t * (pb.1 - pa.1));
        // The side's first corner and its direction name it.
        let (c, r) = (pa.0 as u64, pa.1 as u64);
        let vertical = u64::from(pa.0 == pb.0);
        let id = ((r * (self.width as u64 + 1) + c) << 1) | vertical;
        (id, point)
    }

    /// The piece from the crossing on side `from` to the one on side `to`.
    fn piece(&self, level: i64, from: usize, to: usize) -> Segment {
        let (from, from_px) = self.crossing(from);
        let (to, to_px) = self.crossing(to);
        Segment {
            level,
            from,
            to,
            from_px,
            to_px,
        }
    }

    /// The piece separating the corners `first..=last` (clockwise, one or two of them,
    /// all high or all low) from the rest, with the high side on its right.
    ///
    /// Decided from the corners alone, not the crossings' positions, which coincide
    /// where a corner lies exactly at the level. Going from the side that leaves the
    /// corners (clockwise) to the side that enters them keeps them on the right.
    fn cut_off(&self, level: i64, first: usize, last: usize) -> Segment {
        let leaving = sides_next_to(last).0;
        let entering = sides_next_to(first).1;
        if self.is_high(first) {
            self.piece(level, leaving, entering)
        } else {
            self.piece(level, entering, leaving)
        }
    }

    fn add_segments(&self, level: i64, out: &mut Vec<Segment>) {
        let high: Vec<usize> = (0..4).filter(|&c| self.is_high(c)).collect();
        let low: Vec<usize> = (0..4).filter(|&c| !self.is_high(c)).collect();
        match (high.len(), low.len()) {
            (1, _) => out.push(self.cut_off(level, high[0], high[0])),
            (_, 1) => out.push(self.cut_off(level, low[0], low[0])),
            (2, 2) if high[1] - high[0] == 2 => {
                // A saddle: the mean of the corners decides which pair is joined.
                let centre = self.values.iter().sum::<f64>() / 4.0;
                let isolated = if centre > self.level_m { &low } else { &high };
                out.extend(isolated.iter().map(|&c| self.cut_off(level, c, c)));
            }
            (2, 2) => {
                // Two neighbouring high corners; the first is the one after a low one.
                let first = if self.is_high((high[0] + 3) % 4) {
                    high[1]
                } else {
                    high[0]
                };
                out.push(self.cut_off(level, first, (first + 1) % 4));
            }
            _ => {}
        }
    }
}

/// The segments of one level joined head to tail: every crossing starts at most one
/// segment and ends at most one, since all run with the high side on the right.
fn join(segments: &[Segment]) -> Vec<Vec<(f64, f64)>> {
    let starting: HashMap<SideId, usize> = segments
        .iter()
        .enumerate()
        .map(|(i, s)| (s.from, i))
        .collect();
    let ending: HashMap<SideId, usize> = segments
        .iter()
        .enumerate()
        .map(|(i, s)| (s.to, i))
        .collect();
    let mut used = vec![false; segments.len()];
    let mut lines = Vec::new();
    // Open lines first, each from the segment nothing leads into; what is left are rings.
    let heads = (0..segments.len()).filter(|&i| !ending.contains_key(&segments[i].from));
    let rest: Vec<usize> = (0..segments.len()).collect();
    for first in heads.chain(rest) {
        if used[first] {
            continue;
        }
        let mut points = vec![segments[first].from_px];
        let mut current = first;
        loop {
            used[current] = true;
            let s = &segments[current];
            if points.last() != Some(&s.to_px) {
                points.push(s.to_px);
            }
            match starting.get(&s.to) {
                Some(&next) if !used[next] => current = next,
                _ => break,
            }
        }
        if points.len() >= 2 {
            lines.push(points);
        }
    }
    lines
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid(w: usize, h: usize, f: impl Fn(f64, f64) -> f64) -> Image<f32> {
        let data = (0..h)
            .flat_map(|r| (0..w).map(move |c| (c, r)))
            .map(|(c, r)| f(c as f64 + 0.5, r as f64 + 0.5) as f32)
            .collect();
        Image::from_vec(w, h, data).unwrap()
    }

    fn is_closed(line: &ContourLine) -> bool {
        line.points_px.len() > 2 && line.points_px.first() == line.points_px.last()
    }

    fn length_px(line: &ContourLine) -> f64 {
        line.points_px
            .windows(2)
            .map(|w| (w[1].0 - w[0].0).hypot(w[1].1 - w[0].1))
            .sum()
    }

    const EVERY_METRE: Levels = Levels {
        interval_m: 1.0,
        offset_m: 0.0,
    };

    #[test]
    fn a_cone_gives_closed_clockwise_circles_of_the_right_radius() {
        // Height 20 m at (32, 32), falling 1 m per pixel to a plain at 0 m: the level L
        // is the circle of radius 20 − L.
        let cone = grid(64, 64, |x, y| (20.0 - (x - 32.0).hypot(y - 32.0)).max(0.0));
        let half_metres = Levels {
            interval_m: 1.0,
            offset_m: 0.5,
        };
        let lines = contour_lines(&cone, half_metres, 1_000_000).unwrap();
        let levels: Vec<f64> = lines.iter().map(|l| l.level_m).collect();
        assert_eq!(levels, (0..19).map(|k| k as f64 + 0.5).collect::<Vec<_>>());
        for line in &lines {
            assert!(is_closed(line), "level {} is open", line.level_m);
            let radius = 20.0 - line.level_m;
            if radius < 3.0 {
                // Near the apex, straight pieces between a few cell centres.
                continue;
            }
            let circumference = std::f64::consts::TAU * radius;
            assert!(
                (length_px(line) / circumference - 1.0).abs() < 0.02,
                "level {}: {} px against {circumference}",
                line.level_m,
                length_px(line)
            );
            for &(x, y) in &line.points_px {
                assert!(((x - 32.0).hypot(y - 32.0) - radius).abs() < 0.1);
            }
        }
        for line in &lines {
            // Shoelace in pixel coordinates (rows down): positive = clockwise on a map.
            let area2: f64 = line
                .points_px
                .windows(2)
                .map(|w| w[0].0 * w[1].1 - w[1].0 * w[0].1)
                .sum();
            assert!(area2 > 0.0, "level {} runs anticlockwise", line.level_m);
        }
    }

    #[test]
    fn a_level_exactly_at_a_plateau_stays_one_closed_line() {
        // The plain lies exactly at 0 m: the line runs through its cells next to the cone.
        let cone = grid(32, 32, |x, y| (10.0 - (x - 16.0).hypot(y - 16.0)).max(0.0));
        let lines = contour_lines(&cone, EVERY_METRE, 100_000).unwrap();
        let at_0: Vec<&ContourLine> = lines.iter().filter(|l| l.level_m == 0.0).collect();
        assert_eq!(at_0.len(), 1);
        assert!(is_closed(at_0[0]));
    }

    #[test]
    fn a_slope_gives_one_straight_open_line_per_level_with_the_high_side_on_the_right() {
        // Rising eastwards, 0.5 m per column, over 9 columns: centres 0.25 … 4.25 m.
        let slope = grid(9, 5, |x, _| 0.5 * x);
        let lines = contour_lines(&slope, EVERY_METRE, 1000).unwrap();
        assert_eq!(lines.len(), 4);
        for line in &lines {
            assert!(!is_closed(line));
            let x = 2.0 * line.level_m;
            assert!(line.points_px.iter().all(|p| (p.0 - x).abs() < 1e-9));
            // High ground east, on the right: the line runs north (rows decreasing).
            assert_eq!(line.points_px.first().unwrap().1, 4.5);
            assert_eq!(line.points_px.last().unwrap().1, 0.5);
            assert_eq!(line.points_px.len(), 5);
        }
    }

    #[test]
    fn lines_stop_at_nodata_and_a_hole_splits_them() {
        let mut slope = grid(9, 9, |x, _| 0.5 * x);
        *slope.get_mut(4, 4) = f32::NAN;
        let lines = contour_lines(&slope, EVERY_METRE, 1000).unwrap();
        // Level L runs at x = 2L. Level 2 (x = 4) crosses the squares between columns
        // 3 and 4, two of which have the hole as a corner; level 1 (x = 2) passes by.
        let at_2: Vec<&ContourLine> = lines.iter().filter(|l| l.level_m == 2.0).collect();
        assert_eq!(at_2.len(), 2, "{at_2:?}");
        let at_1: Vec<&ContourLine> = lines.iter().filter(|l| l.level_m == 1.0).collect();
        assert_eq!(at_1.len(), 1);
    }

    #[test]
    fn a_saddle_is_decided_by_the_mean_of_its_corners() {
        // High upper-left and lower-right corners; the mean above the level joins them.
        let saddle = Image::from_vec(2, 2, vec![3.0, 0.0, 0.0, 3.0]).unwrap();
        let joined = contour_lines(
            &saddle,
            Levels {
                interval_m: 10.0,
                offset_m: 1.0,
            },
            10,
        )
        .unwrap();
        // Two pieces cutting off the low corners (upper right and lower left).
        assert_eq!(joined.len(), 2);
        for line in &joined {
            let mid = (
                (line.points_px[0].0 + line.points_px[1].0) / 2.0,
                (line.points_px[0].1 + line.points_px[1].1) / 2.0,
            );
            let near_low = (mid.0 > 1.0 && mid.1 < 1.0) || (mid.0 < 1.0 && mid.1 > 1.0);
            assert!(near_low, "{line:?}");
        }
        let separated = contour_lines(
            &saddle,
            Levels {
                interval_m: 10.0,
                offset_m: 2.0,
            },
            10,
        )
        .unwrap();
        for line in &separated {
            let mid = (
                (line.points_px[0].0 + line.points_px[1].0) / 2.0,
                (line.points_px[0].1 + line.points_px[1].1) / 2.0,
            );
            let near_high = (mid.0 < 1.0 && mid.1 < 1.0) || (mid.0 > 1.0 && mid.1 > 1.0);
            assert!(near_high, "{line:?}");
        }
    }

    #[test]
    fn levels_count_only_heights_strictly_crossed_from_below() {
        let l = EVERY_METRE;
        assert_eq!(l.crossed(0.0, 3.0), 0..3);
        assert_eq!(l.crossed(0.5, 3.0), 1..3);
        assert_eq!(l.crossed(0.5, 3.5), 1..4);
        assert_eq!(l.crossed(2.0, 2.0), 2..2);
        let offset = Levels {
            interval_m: 5.0,
            offset_m: 2.5,
        };
        assert_eq!(offset.crossed(0.0, 10.0), 0..2);
        assert_eq!(offset.count_between(-100.0, 100.0), Some(40));
        // Levels too far from the offset to be exact are not counted, never overflow.
        let far = Levels {
            interval_m: 1e-300,
            offset_m: 0.0,
        };
        assert_eq!(far.count_between(0.0, 10.0), None);
        assert!(far.crossed(0.0, 10.0).is_empty());
    }

    #[test]
    fn nice_intervals() {
        assert_eq!(nice_interval_m(100.0, 20.0), 5.0);
        assert_eq!(nice_interval_m(43.0, 20.0), 2.5);
        assert_eq!(nice_interval_m(3.0, 20.0), 0.2);
        assert_eq!(nice_interval_m(0.0, 20.0), 1.0);
    }

    #[test]
    fn too_many_segments_are_refused() {
        let slope = grid(100, 100, |x, _| x);
        let e = contour_lines(&slope, EVERY_METRE, 50).unwrap_err();
        assert_eq!(e.limit, 50);
    }
}
