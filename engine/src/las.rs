//! Point cloud output: the triangulated points as an ASPRS LAS 1.4 file (point data record
//! format 6), the format PDAL, QGIS, CloudCompare, LAStools and laspy read.
//!
//! The CRS is an OGC WKT VLR (required with format 6); two extra-bytes dimensions carry
//! what a stereo point has and a LiDAR return has not: the matcher's `confidence` and the
//! triangulation's `intersection_error` (m). Points are streamed: the header's count and
//! bounds are rewritten by [`LasWriter::finish`].

use std::io::{self, Seek, SeekFrom, Write};

/// One point of the cloud, in the output CRS.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CloudPoint {
    pub x: f64,
    pub y: f64,
    pub z_m: f64,
    /// Brightness of the reference image at the point, normalised to 16 bits.
    pub intensity: u16,
    /// Which stereo pair triangulated it (1 = the first chosen pair).
    pub pair: u16,
    pub confidence: f32,
    pub error_m: f32,
}

/// What a LAS file says about its points besides the points.
#[derive(Debug, Clone, PartialEq)]
pub struct LasSpec {
    /// OGC WKT of the points' CRS (horizontal, or compound with the vertical CRS).
    pub crs_wkt: String,
    /// Coordinate resolution (CRS units for x/y, metres for z): coordinates are stored as
    /// integers times this.
    pub scale: [f64; 3],
    /// Stored integers count from here; near the data keeps them small.
    pub offset: [f64; 3],
    pub generating_software: String,
    /// Creation date: day of the year (1–366) and year.
    pub creation_day_of_year: u16,
    pub creation_year: u16,
}

const HEADER_SIZE: u16 = 375;
const VLR_HEADER_SIZE: usize = 54;
const EXTRA_BYTES_DESCRIPTOR_SIZE: usize = 192;
const POINT_FORMAT: u8 = 6;
const CORE_RECORD_SIZE: u16 = 30;
/// `confidence` and `intersection_error`, one f32 each.
const EXTRA_DIMENSIONS: [(&str, &str); 2] = [
    ("confidence", "matcher confidence, 0 to 1"),
    ("intersection_error", "ray intersection error (m)"),
];
const RECORD_SIZE: u16 = CORE_RECORD_SIZE + 4 * EXTRA_DIMENSIONS.len() as u16;
/// Global encoding bit 4: the CRS is WKT.
const GLOBAL_ENCODING_WKT: u16 = 1 << 4;
const LAS_DATA_TYPE_FLOAT: u8 = 9;

/// Streams points into a LAS 1.4 file.
pub struct LasWriter<W: Write + Seek> {
    out: W,
    spec: LasSpec,
    vlr_bytes: usize,
    count: u64,
    min: [f64; 3],
    max: [f64; 3],
}

impl<W: Write + Seek> LasWriter<W> {
    /// Writes the header (counts and bounds still zero) and the VLRs.
    pub fn create(mut out: W, spec: LasSpec) -> io::Result<Self> {
        let vlrs = vlrs(&spec)?;
        out.write_all(&header(&spec, vlrs.len(), 0, [0.0; 3], [0.0; 3]))?;
        out.write_all(&vlrs)?;
        Ok(Self {
            out,
            spec,
            vlr_bytes: vlrs.len(),
            count: 0,
            min: [f64::INFINITY; 3],
            max: [f64::NEG_INFINITY; 3],
        })
    }

    /// Appends points; a coordinate that the scale and offset cannot store is an error.
    pub fn write(&mut self, points: &[CloudPoint]) -> io::Result<()> {
        let mut records = Vec::with_capacity(points.len() * RECORD_SIZE as usize);
        for p in points {
            self.encode(p, &mut records)?;
            for (axis, v) in [p.x, p.y, p.z_m].into_iter().enumerate() {
                self.min[axis] = self.min[axis].min(v);
                self.max[axis] = self.max[axis].max(v);
            }
        }
        // All or none of the points: a coordinate out of range leaves the file as it was.
        self.out.write_all(&records)?;
        self.count += points.len() as u64;
        Ok(())
    }

    pub fn count(&self) -> u64 {
        self.count
    }

    /// Rewrites the header with the count and bounds, and flushes.
    pub fn finish(mut self) -> io::Result<W> {
        let (min, max) = if self.count == 0 {
            ([0.0; 3], [0.0; 3])
        } else {
            (self.min, self.max)
        };
        self.out.seek(SeekFrom::Start(0))?;
        self.out
            .write_all(&header(&self.spec, self.vlr_bytes, self.count, min, max))?;
        self.out.seek(SeekFrom::End(0))?;
        self.out.flush()?;
        Ok(self.out)
    }

    /// Appends `p`'s record to `r`.
    fn encode(&self, p: &CloudPoint, r: &mut Vec<u8>) -> io::Result<()> {
        for (axis, v) in [p.x, p.y, p.z_m].into_iter().enumerate() {
            r.extend_from_slice(
                &stored(v, self.spec.scale[axis], self.spec.offset[axis])?.to_le_bytes(),
            );
        }
        r.extend_from_slice(&p.intensity.to_le_bytes());
        r.push(0x11); // return 1 of 1: a stereo point is one surface
        r.push(0); // no flags, channel 0, scan direction and edge meaningless for stereo
        r.push(0); // classification: created, never classified
        r.push(0); // user data
        r.extend_from_slice(&0i16.to_le_bytes()); // scan angle
        r.extend_from_slice(&p.pair.to_le_bytes());
        r.extend_from_slice(&0f64.to_le_bytes()); // GPS time: not recorded
        r.extend_from_slice(&p.confidence.to_le_bytes());
        r.extend_from_slice(&p.error_m.to_le_bytes());
        Ok(())
    }
}

fn stored(v: f64, scale: f64, offset: f64) -> io::Result<i32> {
    let n = ((v - offset) / scale).round();
    if n.is_finite() && n >= i32::MIN as f64 && n <= i32::MAX as f64 {
        Ok(n as i32)
    } else {
        Err(io::Error::new(
            io::ErrorKind::InvalidData,
            format!("coordinate {v} cannot be stored with scale {scale} and offset {offset}"),
        ))
    }
}

fn header(spec: &LasSpec, vlr_bytes: usize, count: u64, min: [f64; 3], max: [f64; 3]) -> Vec<u8> {
    let mut h = Vec::with_capacity(HEADER_SIZE as usize);
    h.extend_from_slice(b"LASF");
    h.extend_from_slice(&0u16.to_le_bytes()); // file source ID
    h.extend_from_slice(&GLOBAL_ENCODING_WKT.to_le_bytes());
    h.extend_from_slice(&[0u8; 16]); // project GUID
    h.extend_from_slice(&[1, 4]); // version 1.4
    h.extend_from_slice(&fixed::<32>("OTHER")); // system: derived from stereo imagery
    h.extend_from_slice(&fixed::<32>(&spec.generating_software));
    h.extend_from_slice(&spec.creation_day_of_year.to_le_bytes());
    h.extend_from_slice(&spec.creation_year.to_le_bytes());
    h.extend_from_slice(&HEADER_SIZE.to_le_bytes());
    h.extend_from_slice(&(HEADER_SIZE as u32 + vlr_bytes as u32).to_le_bytes());
    h.extend_from_slice(&2u32.to_le_bytes()); // VLRs: WKT, extra bytes
    h.push(POINT_FORMAT);
    h.extend_from_slice(&RECORD_SIZE.to_le_bytes());
    // Legacy counts stay 0: format 6 cannot be read by LAS 1.3 readers anyway.
    h.extend_from_slice(&[0u8; 4 + 5 * 4]);
    for s in spec.scale {
        h.extend_from_slice(&s.to_le_bytes());
    }
    for o in spec.offset {
        h.extend_from_slice(&o.to_le_bytes());
    }
    for axis in 0..3 {
        h.extend_from_slice(&max[axis].to_le_bytes());
        h.extend_from_slice(&min[axis].to_le_bytes());
    }
    h.extend_from_slice(&0u64.to_le_bytes()); // waveform data
    h.extend_from_slice(&0u64.to_le_bytes()); // first EVLR
    h.extend_from_slice(&0u32.to_le_bytes()); // EVLRs
    h.extend_from_slice(&count.to_le_bytes());
    let mut by_return = [0u64; 15];
    by_return[0] = count;
    for n in by_return {
        h.extend_from_slice(&n.to_le_bytes());
    }
    debug_assert_eq!(h.len(), HEADER_SIZE as usize);
    h
}

fn vlrs(spec: &LasSpec) -> io::Result<Vec<u8>> {
    let mut wkt = spec.crs_wkt.as_bytes().to_vec();
    wkt.push(0);
    let mut out = vlr("LASF_Projection", 2112, "OGC WKT coordinate system", &wkt)?;
    let mut descriptors = Vec::new();
    for (name, description) in EXTRA_DIMENSIONS {
        descriptors.extend_from_slice(&extra_bytes_descriptor(name, description));
    }
    out.extend(vlr("LASF_Spec", 4, "extra bytes", &descriptors)?);
    Ok(out)
}

fn vlr(user: &str, record_id: u16, description: &str, data: &[u8]) -> io::Result<Vec<u8>> {
    let length = u16::try_from(data.len()).map_err(|_| {
        io::Error::new(
            io::ErrorKind::InvalidInput,
            format!("{description}: {} bytes do not fit a VLR", data.len()),
        )
    })?;
    let mut v = Vec::with_capacity(VLR_HEADER_SIZE + data.len());
    v.extend_from_slice(&0u16.to_le_bytes());
    v.extend_from_slice(&fixed::<16>(user));
    v.extend_from_slice(&record_id.to_le_bytes());
    v.extend_from_slice(&length.to_le_bytes());
    v.extend_from_slice(&fixed::<32>(description));
    v.extend_from_slice(data);
    Ok(v)
}

fn extra_bytes_descriptor(name: &str, description: &str) -> [u8; EXTRA_BYTES_DESCRIPTOR_SIZE] {
    let mut d = [0u8; EXTRA_BYTES_DESCRIPTOR_SIZE];
    d[2] = LAS_DATA_TYPE_FLOAT;
    d[4..36].copy_from_slice(&fixed::<32>(name));
    d[160..192].copy_from_slice(&fixed::<32>(description));
    d
}

/// `text` in a zero-padded field of `N` bytes (cut to fit, keeping a final zero).
fn fixed<const N: usize>(text: &str) -> [u8; N] {
    let mut field = [0u8; N];
    let bytes = text.as_bytes();
    let n = bytes.len().min(N - 1);
    field[..n].copy_from_slice(&bytes[..n]);
    field
}

/// (day of the year 1–366, year) of a time in seconds since 1970-01-01 UTC.
pub fn day_of_year(unix_s: u64) -> (u16, u16) {
    let mut days = unix_s / 86_400;
    let mut year = 1970u64;
    loop {
        let length = if is_leap(year) { 366 } else { 365 };
        if days < length {
            return ((days + 1) as u16, year as u16);
        }
        days -= length;
        year += 1;
    }
}

fn is_leap(year: u64) -> bool {
    (year.is_multiple_of(4) && !year.is_multiple_of(100)) || year.is_multiple_of(400)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Cursor;

    fn spec() -> LasSpec {
        LasSpec {
            crs_wkt: "PROJCS[\"WGS 84 / UTM zone 40S\"]".into(),
            scale: [0.001, 0.001, 0.001],
            offset: [500_000.0, 7_000_000.0, 0.0],
            generating_software: "dsmtiles test".into(),
            creation_day_of_year: 356,
            creation_year: 2026,
        }
    }

    fn u16_at(b: &[u8], at: usize) -> u16 {
        u16::from_le_bytes([b[at], b[at + 1]])
    }
    fn u32_at(b: &[u8], at: usize) -> u32 {
        u32::from_le_bytes(b[at..at + 4].try_into().unwrap())
    }
    fn i32_at(b: &[u8], at: usize) -> i32 {
        i32::from_le_bytes(b[at..at + 4].try_into().unwrap())
    }
    fn f64_at(b: &[u8], at: usize) -> f64 {
        f64::from_le_bytes(b[at..at + 8].try_into().unwrap())
    }
    fn f32_at(b: &[u8], at: usize) -> f32 {
        f32::from_le_bytes(b[at..at + 4].try_into().unwrap())
    }

    fn point(x: f64, y: f64, z: f64) -> CloudPoint {
        CloudPoint {
            x,
            y,
            z_m: z,
            intensity: 4000,
            pair: 2,
            confidence: 0.75,
            error_m: 0.125,
        }
    }

    #[test]
    fn header_vlrs_and_records_sit_where_the_specification_puts_them() {
        let mut w = LasWriter::create(Cursor::new(Vec::new()), spec()).unwrap();
        w.write(&[point(500_010.5, 7_000_020.25, 61.5)]).unwrap();
        w.write(&[
            point(500_001.0, 7_000_030.0, 58.0),
            point(500_020.0, 7_000_005.0, 70.125),
        ])
        .unwrap();
        let b = w.finish().unwrap().into_inner();

        assert_eq!(&b[0..4], b"LASF");
        assert_eq!((b[24], b[25]), (1, 4));
        assert_eq!(u16_at(&b, 94), 375);
        let point_offset = u32_at(&b, 96) as usize;
        assert_eq!(u32_at(&b, 100), 2);
        assert_eq!(b[104], 6);
        assert_eq!(u16_at(&b, 105), 38);
        assert_eq!(f64_at(&b, 131), 0.001);
        assert_eq!(f64_at(&b, 155), 500_000.0);
        // max x, min x, max y, min y, max z, min z
        assert_eq!(f64_at(&b, 179), 500_020.0);
        assert_eq!(f64_at(&b, 187), 500_001.0);
        assert_eq!(f64_at(&b, 195), 7_000_030.0);
        assert_eq!(f64_at(&b, 203), 7_000_005.0);
        assert_eq!(f64_at(&b, 211), 70.125);
        assert_eq!(f64_at(&b, 219), 58.0);
        assert_eq!(u64::from_le_bytes(b[247..255].try_into().unwrap()), 3);
        assert_eq!(u64::from_le_bytes(b[255..263].try_into().unwrap()), 3);

        // First VLR: the WKT, NUL-terminated.
        assert_eq!(&b[377..392], b"LASF_Projection");
        assert_eq!(u16_at(&b, 393), 2112);
        let wkt_len = u16_at(&b, 395) as usize;
        assert_eq!(
            &b[429..429 + wkt_len],
            b"PROJCS[\"WGS 84 / UTM zone 40S\"]\0"
        );
        // Second: two extra-bytes descriptors.
        let second = 429 + wkt_len;
        assert_eq!(u16_at(&b, second + 18), 4);
        assert_eq!(u16_at(&b, second + 20), 2 * 192);
        let first_descriptor = second + 54;
        assert_eq!(b[first_descriptor + 2], 9);
        assert_eq!(
            &b[first_descriptor + 4..first_descriptor + 14],
            b"confidence"
        );
        assert_eq!(point_offset, second + 54 + 2 * 192);
        assert_eq!(b.len(), point_offset + 3 * 38);

        let r = &b[point_offset..point_offset + 38];
        assert_eq!(i32_at(r, 0), 10_500);
        assert_eq!(i32_at(r, 4), 20_250);
        assert_eq!(i32_at(r, 8), 61_500);
        assert_eq!(u16_at(r, 12), 4000);
        assert_eq!(r[14], 0x11);
        assert_eq!(u16_at(r, 20), 2);
        assert_eq!(f32_at(r, 30), 0.75);
        assert_eq!(f32_at(r, 34), 0.125);
    }

    #[test]
    fn an_empty_cloud_is_a_valid_file_with_zero_points() {
        let w = LasWriter::create(Cursor::new(Vec::new()), spec()).unwrap();
        let b = w.finish().unwrap().into_inner();
        assert_eq!(u64::from_le_bytes(b[247..255].try_into().unwrap()), 0);
        assert_eq!(b.len(), u32_at(&b, 96) as usize);
    }

    #[test]
    fn a_coordinate_beyond_the_integer_range_is_refused() {
        let mut w = LasWriter::create(Cursor::new(Vec::new()), spec()).unwrap();
        let err = w.write(&[point(5.0e7, 7_000_000.0, 0.0)]).unwrap_err();
        assert!(err.to_string().contains("cannot be stored"), "{err}");
        assert!(w.write(&[point(f64::NAN, 7_000_000.0, 0.0)]).is_err());
    }

    #[test]
    fn days_of_the_year_count_leap_days() {
        assert_eq!(day_of_year(0), (1, 1970));
        // 2024-12-31 is day 366 of a leap year; 2026-12-22 is day 356.
        assert_eq!(day_of_year(1_735_603_200), (366, 2024));
        assert_eq!(day_of_year(1_797_897_600), (356, 2026));
    }
}
