//! Mapbox Vector Tiles (MVT 2.1) of lines: one layer, one feature per group of lines with
//! its properties, geometry in tile units (`extent` per tile side, origin at the top
//! left). Written by hand: the format is a few protobuf messages.

/// A property value of a feature.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Value {
    Double(f64),
    Bool(bool),
}

/// A MultiLineString feature: its lines in tile pixels (any scale; see [`encode_lines`])
/// and its properties.
#[derive(Debug, Clone, PartialEq)]
pub struct LineFeature {
    pub properties: Vec<(&'static str, Value)>,
    pub lines: Vec<Vec<(f64, f64)>>,
}

/// The parts of a polyline inside the square `[0, side]²` (Liang–Barsky per segment):
/// a line leaving and entering again gives two parts.
pub fn clip_to_square(line: &[(f64, f64)], side: f64) -> Vec<Vec<(f64, f64)>> {
    let mut parts = Vec::new();
    let mut current: Vec<(f64, f64)> = Vec::new();
    for w in line.windows(2) {
        let Some((a, b, exits)) = clip_segment(w[0], w[1], side) else {
            if current.len() >= 2 {
                parts.push(std::mem::take(&mut current));
            }
            current.clear();
            continue;
        };
        if current.last() != Some(&a) {
            if current.len() >= 2 {
                parts.push(std::mem::take(&mut current));
            }
            current = vec![a];
        }
        current.push(b);
        if exits {
            parts.push(std::mem::take(&mut current));
        }
    }
    if current.len() >= 2 {
        parts.push(current);
    }
    parts
}

type Point = (f64, f64);

/// The part of segment p→q inside the square, and whether it stops before q.
fn clip_segment(p: Point, q: Point, side: f64) -> Option<(Point, Point, bool)> {
    let (dx, dy) = (q.0 - p.0, q.1 - p.1);
    let (mut t0, mut t1) = (0.0f64, 1.0f64);
    for (step, room) in [(-dx, p.0), (dx, side - p.0), (-dy, p.1), (dy, side - p.1)] {
        if step == 0.0 {
            if room < 0.0 {
                return None;
            }
            continue;
        }
        let t = room / step;
        if step < 0.0 {
            t0 = t0.max(t);
        } else {
            t1 = t1.min(t);
        }
    }
    if t0 > t1 || (t0 == t1 && (dx, dy) != (0.0, 0.0)) {
        return None;
    }
    let at = |t: f64| (p.0 + t * dx, p.1 + t * dy);
    Some((
        if t0 > 0.0 { at(t0) } else { p },
        if t1 < 1.0 { at(t1) } else { q },
        t1 < 1.0,
    ))
}

/// One layer `name` of `features`, their coordinates scaled by `extent / tile_side`
/// and rounded to whole units; parts that shrink to one point are dropped.
pub fn encode_lines(name: &str, features: &[LineFeature], tile_side: f64, extent: u32) -> Vec<u8> {
    let scale = f64::from(extent) / tile_side;
    let mut keys: Vec<&str> = Vec::new();
    let mut values: Vec<Value> = Vec::new();
    let mut encoded_features = Vec::new();
    for (id, feature) in features.iter().enumerate() {
        let geometry = line_geometry(&feature.lines, scale);
        if geometry.is_empty() {
            continue;
        }
        let mut tags = Vec::new();
        for &(key, value) in &feature.properties {
            tags.push(index_of(&mut keys, key));
            tags.push(index_of(&mut values, value));
        }
        let mut f = Vec::new();
        varint_field(&mut f, 1, id as u64 + 1);
        packed_field(&mut f, 2, &tags);
        varint_field(&mut f, 3, 2); // LINESTRING
        packed_field(&mut f, 4, &geometry);
        encoded_features.push(f);
    }
    let mut layer = Vec::new();
    varint_field(&mut layer, 15, 2);
    bytes_field(&mut layer, 1, name.as_bytes());
    for f in &encoded_features {
        bytes_field(&mut layer, 2, f);
    }
    for k in &keys {
        bytes_field(&mut layer, 3, k.as_bytes());
    }
    for v in &values {
        let mut message = Vec::new();
        match *v {
            Value::Double(d) => {
                key(&mut message, 3, 1);
                message.extend_from_slice(&d.to_le_bytes());
            }
            Value::Bool(b) => varint_field(&mut message, 7, u64::from(b)),
        }
        bytes_field(&mut layer, 4, &message);
    }
    varint_field(&mut layer, 5, u64::from(extent));
    let mut tile = Vec::new();
    if !encoded_features.is_empty() {
        bytes_field(&mut tile, 3, &layer);
    }
    tile
}

fn index_of<T: PartialEq + Copy>(list: &mut Vec<T>, item: T) -> u32 {
    let i = list.iter().position(|&x| x == item).unwrap_or_else(|| {
        list.push(item);
        list.len() - 1
    });
    i as u32
}

/// MoveTo / LineTo commands of each part, the cursor carried from part to part; no LineTo
/// of zero length (the specification forbids them).
fn line_geometry(lines: &[Vec<(f64, f64)>], scale: f64) -> Vec<u32> {
    let mut commands = Vec::new();
    let mut cursor = (0i64, 0i64);
    for line in lines {
        let mut points: Vec<(i64, i64)> = line
            .iter()
            .map(|&(x, y)| ((x * scale).round() as i64, (y * scale).round() as i64))
            .collect();
        points.dedup();
        if points.len() < 2 {
            continue;
        }
        commands.push(command(1, 1));
        push_delta(&mut commands, &mut cursor, points[0]);
        commands.push(command(2, points.len() as u32 - 1));
        for &p in &points[1..] {
            push_delta(&mut commands, &mut cursor, p);
        }
    }
    commands
}

fn command(id: u32, count: u32) -> u32 {
    (id & 0x7) | (count << 3)
}

fn push_delta(commands: &mut Vec<u32>, cursor: &mut (i64, i64), p: (i64, i64)) {
    commands.push(zigzag(p.0 - cursor.0));
    commands.push(zigzag(p.1 - cursor.1));
    *cursor = p;
}

fn zigzag(n: i64) -> u32 {
    ((n << 1) ^ (n >> 63)) as u32
}

fn key(out: &mut Vec<u8>, field: u32, wire_type: u32) {
    varint(out, u64::from((field << 3) | wire_type));
}

fn varint(out: &mut Vec<u8>, mut v: u64) {
    while v >= 0x80 {
        out.push((v as u8) | 0x80);
        v >>= 7;
    }
    out.push(v as u8);
}

fn varint_field(out: &mut Vec<u8>, field: u32, v: u64) {
    key(out, field, 0);
    varint(out, v);
}

fn bytes_field(out: &mut Vec<u8>, field: u32, bytes: &[u8]) {
    key(out, field, 2);
    varint(out, bytes.len() as u64);
    out.extend_from_slice(bytes);
}

fn packed_field(out: &mut Vec<u8>, field: u32, values: &[u32]) {
    let mut packed = Vec::new();
    for &v in values {
        varint(&mut packed, u64::from(v));
    }
    bytes_field(out, field, &packed);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lines_are_clipped_to_the_square_and_split_where_they_leave_it() {
        // Out through the right side, never back.
        let parts = clip_to_square(&[(1.0, 1.0), (3.0, 1.0), (3.0, 3.0), (1.0, 3.0)], 2.0);
        assert_eq!(parts, vec![vec![(1.0, 1.0), (2.0, 1.0)]]);
        // Out through the right side and back in.
        let parts = clip_to_square(&[(1.0, 1.0), (3.0, 1.0), (3.0, 1.5), (1.0, 1.5)], 2.0);
        assert_eq!(
            parts,
            vec![vec![(1.0, 1.0), (2.0, 1.0)], vec![(2.0, 1.5), (1.0, 1.5)]]
        );
        assert!(clip_to_square(&[(3.0, 3.0), (4.0, 4.0)], 2.0).is_empty());
        // Along the edge counts as inside.
        assert_eq!(
            clip_to_square(&[(0.0, 0.5), (0.0, 1.5)], 2.0),
            vec![vec![(0.0, 0.5), (0.0, 1.5)]]
        );
    }

    #[test]
    fn geometry_commands_follow_the_specification_example() {
        // The MVT 2.1 specification's example 4.3.5.2: a line (2,2) → (2,10) → (10,10)
        // and a second one (1,1) → (3,5).
        let g = line_geometry(
            &[
                vec![(2.0, 2.0), (2.0, 10.0), (10.0, 10.0)],
                vec![(1.0, 1.0), (3.0, 5.0)],
            ],
            1.0,
        );
        assert_eq!(g, vec![9, 4, 4, 18, 0, 16, 16, 0, 9, 17, 17, 10, 4, 8]);
    }

    #[test]
    fn a_tile_is_one_layer_of_the_features_with_shared_keys_and_values() {
        let feature = |elev: f64| LineFeature {
            properties: vec![
                ("elev_m", Value::Double(elev)),
                ("index", Value::Bool(false)),
            ],
            lines: vec![vec![(0.0, 0.0), (256.0, 256.0)]],
        };
        let tile = encode_lines("contours", &[feature(10.0), feature(20.0)], 256.0, 4096);
        // Tile.layers (field 3, length-delimited) first.
        assert_eq!(tile[0], 3 << 3 | 2);
        let text = String::from_utf8_lossy(&tile);
        assert_eq!(text.matches("elev_m").count(), 1, "keys are shared");
        assert_eq!(text.matches("contours").count(), 1);
        // Nothing to draw, no layer.
        let empty = LineFeature {
            properties: vec![],
            lines: vec![vec![(1.0, 1.0), (1.001, 1.0)]],
        };
        assert!(encode_lines("contours", &[empty], 256.0, 4096).is_empty());
    }
}
