//! Heights above the EGM96 geoid instead of the WGS 84 ellipsoid: `H = h − N`, the geoid
//! undulation `N` from PROJ's EGM96 grid (Debian's proj-data: `egm96_15.gtx`).
//!
//! The RPCs give ellipsoidal heights; most DEMs a GIS user compares with (SRTM, national
//! height systems, "above sea level") are orthometric.

use gdal::spatial_ref::{AxisMappingStrategy, CoordTransform, SpatialRef};

use super::{CrsTransform, GisError};
pub use crate::height_reference::{HeightReference, EGM96_HEIGHT_EPSG};
use crate::image::Image;
use crate::rasterize::GridSpec;

/// The EGM96 geoid through PROJ.
pub struct Geoid {
    to_egm96: CoordTransform,
}

/// EGM96's undulation at (0°, 0°) is +17.16 m; without its grid PROJ falls back to a
/// "ballpark" transformation that leaves heights as they are.
const PROBE_UNDULATION_M: f64 = 17.16;

impl Geoid {
    pub fn egm96() -> Result<Self, GisError> {
        let transform_error = |message: String| GisError::Transform {
            from: "EPSG:4979".into(),
            to: format!("EPSG:4326+{EGM96_HEIGHT_EPSG}"),
            message,
        };
        let srs = |definition: &str| {
            let mut srs = SpatialRef::from_definition(definition)
                .map_err(|e| transform_error(e.to_string()))?;
            srs.set_axis_mapping_strategy(AxisMappingStrategy::TraditionalGisOrder);
            Ok::<_, GisError>(srs)
        };
        let ellipsoidal = srs("EPSG:4979")?;
        let orthometric = srs(&format!("EPSG:4326+{EGM96_HEIGHT_EPSG}"))?;
        let to_egm96 = CoordTransform::new(&ellipsoidal, &orthometric)
            .map_err(|e| transform_error(e.to_string()))?;
        let geoid = Self { to_egm96 };
        let probe = geoid.undulation_m(&[0.0], &[0.0])?[0];
        if (probe - PROBE_UNDULATION_M).abs() > 0.5 {
            return Err(transform_error(format!(
                "PROJ has no EGM96 grid (the undulation at 0°, 0° came out {probe:.2} m, not \
                 {PROBE_UNDULATION_M} m): install it (Debian: apt install proj-data, which \
                 has egm96_15.gtx) or point PROJ_DATA at a folder holding it"
            )));
        }
        Ok(geoid)
    }

    /// For a height reference: `None` where heights stay ellipsoidal.
    pub fn for_reference(reference: HeightReference) -> Result<Option<Self>, GisError> {
        match reference {
            HeightReference::Ellipsoid => Ok(None),
            HeightReference::Egm96 => Self::egm96().map(Some),
        }
    }

    /// Runs `f` with this thread's EGM96 geoid, made on its first use: making one costs
    /// about 8 ms (PROJ opens the grid and the probe runs), too much per tile or request.
    /// A failure is not kept, so a later call tries again.
    pub fn with_egm96<R>(f: impl FnOnce(&Geoid) -> R) -> Result<R, GisError> {
        thread_local! {
            // PROJ objects are not Send: one per thread.
            static EGM96: std::cell::OnceCell<Geoid> = const { std::cell::OnceCell::new() };
        }
        EGM96.with(|cell| {
            if cell.get().is_none() {
                let _ = cell.set(Self::egm96()?);
            }
            Ok(f(cell.get().expect("set just above")))
        })
    }

    /// Geoid undulation `N` (m, geoid above the ellipsoid) at each lon/lat (degrees).
    pub fn undulation_m(&self, lon_deg: &[f64], lat_deg: &[f64]) -> Result<Vec<f64>, GisError> {
        let (mut x, mut y) = (lon_deg.to_vec(), lat_deg.to_vec());
        let mut h = vec![0.0; x.len()];
        self.to_egm96
            .transform_coords(&mut x, &mut y, &mut h)
            .map_err(|e| GisError::Transform {
                from: "EPSG:4979".into(),
                to: format!("EPSG:4326+{EGM96_HEIGHT_EPSG}"),
                message: e.to_string(),
            })?;
        // An ellipsoidal height of 0 is −N above the geoid.
        Ok(h.into_iter().map(|v| -v).collect())
    }

    /// Turns the ellipsoidal heights of a grid window into heights above the geoid, in
    /// place (NaN stays NaN).
    pub fn to_geoid_heights(
        &self,
        heights: &mut Image<f32>,
        window: &GridSpec,
    ) -> Result<(), GisError> {
        self.add_undulation(heights, &window.crs, &window.geotransform(), -1.0)
    }

    /// Adds `factor` × N to the heights of a north-up grid (`geo_transform` in `crs`), in
    /// place, NaN staying NaN: −1 turns ellipsoidal heights into heights above the geoid,
    /// +1 turns those back. `N` changes by centimetres over kilometres, so it is computed
    /// on a lattice of [`LATTICE_CELLS`] and interpolated bilinearly between its nodes.
    pub fn add_undulation(
        &self,
        heights: &mut Image<f32>,
        crs: &str,
        geo_transform: &[f64; 6],
        factor: f64,
    ) -> Result<(), GisError> {
        let (w, h) = (heights.width, heights.height);
        if w == 0 || h == 0 {
            return Ok(());
        }
        let gt = geo_transform;
        let cols = lattice_nodes(w);
        let rows = lattice_nodes(h);
        let to_lonlat = CrsTransform::new(crs, "EPSG:4326")?;
        let (mut lon, mut lat) = (Vec::new(), Vec::new());
        for &row in &rows {
            for &col in &cols {
                let x = gt[0] + (col as f64 + 0.5) * gt[1];
                let y = gt[3] + (row as f64 + 0.5) * gt[5];
                let (lo, la) = to_lonlat.apply(x, y)?;
                lon.push(lo);
                lat.push(la);
            }
        }
        let n = self.undulation_m(&lon, &lat)?;
        let node = |i: usize, j: usize| n[j * cols.len() + i];
        for (row, line) in heights.data.chunks_mut(w).enumerate() {
            let (j, fy) = bracket(&rows, row);
            for (col, value) in line.iter_mut().enumerate() {
                if !value.is_finite() {
                    continue;
                }
                let (i, fx) = bracket(&cols, col);
                let top = node(i, j) * (1.0 - fx) + node(i + 1, j) * fx;
                let bottom = node(i, j + 1) * (1.0 - fx) + node(i + 1, j + 1) * fx;
                *value += (factor * (top * (1.0 - fy) + bottom * fy)) as f32;
            }
        }
        Ok(())
    }
}

/// Spacing (cells) of the lattice the undulation is computed on.
pub const LATTICE_CELLS: usize = 32;

/// Lattice positions along a side of `len` cells: every [`LATTICE_CELLS`], and the last
/// cell; at least two, so that every cell lies between two nodes.
fn lattice_nodes(len: usize) -> Vec<usize> {
    let mut nodes: Vec<usize> = (0..len).step_by(LATTICE_CELLS).collect();
    if *nodes.last().unwrap_or(&0) != len - 1 || nodes.len() < 2 {
        nodes.push(len - 1);
    }
    nodes
}

/// The lattice interval holding `pos` (index of its first node) and the fraction along it.
fn bracket(nodes: &[usize], pos: usize) -> (usize, f64) {
    let i = (nodes.partition_point(|&n| n <= pos).max(1) - 1).min(nodes.len() - 2);
    let (a, b) = (nodes[i], nodes[i + 1]);
    let fraction = if b > a {
        (pos - a) as f64 / (b - a) as f64
    } else {
        0.0
    };
    (i, fraction.clamp(0.0, 1.0))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn egm96_undulations_are_the_published_ones() {
        let geoid = Geoid::egm96().expect("EGM96 grid installed (proj-data)");
        // EGM96 at (0°, 0°) and at Everest's summit (86.925° E, 27.988° N).
        let n = geoid.undulation_m(&[0.0, 86.925], &[0.0, 27.988]).unwrap();
        assert!((n[0] - 17.16).abs() < 0.05, "N(0, 0) = {}", n[0]);
        assert!((n[1] + 28.9).abs() < 0.3, "N(Everest) = {}", n[1]);
    }

    #[test]
    fn grid_heights_drop_by_the_undulation_and_nodata_stays() {
        let geoid = Geoid::egm96().unwrap();
        // 100 × 70 cells of 10 m in UTM 40S around Réunion.
        let grid = GridSpec {
            crs: "EPSG:32740".into(),
            origin_x: 340_000.0,
            origin_y: 7_690_000.0,
            pixel_size_m: 10.0,
            width: 100,
            height: 70,
        };
        let mut heights = Image::filled(100, 70, 100.0f32);
        heights.data[5] = f32::NAN;
        geoid.to_geoid_heights(&mut heights, &grid).unwrap();
        assert!(heights.data[5].is_nan());
        let to_lonlat = CrsTransform::new("EPSG:32740", "EPSG:4326").unwrap();
        for (col, row) in [(0, 0), (99, 69), (17, 45), (64, 33)] {
            let (x, y) = grid.cell_center(col, row);
            let (lon, lat) = to_lonlat.apply(x, y).unwrap();
            let n = geoid.undulation_m(&[lon], &[lat]).unwrap()[0];
            let got = heights.data[row * 100 + col] as f64;
            assert!(
                (got - (100.0 - n)).abs() < 0.005,
                "({col}, {row}): {got} vs {}",
                100.0 - n
            );
        }
    }

    #[test]
    fn lattice_brackets_every_cell() {
        for len in [1, 2, 31, 32, 33, 100] {
            let nodes = lattice_nodes(len);
            assert!(nodes.len() >= 2 || len == 1);
            for pos in 0..len {
                let (i, f) = bracket(&nodes, pos);
                let at = nodes[i] as f64 + f * (nodes[i + 1] - nodes[i]) as f64;
                assert!((at - pos as f64).abs() < 1e-9, "len {len} pos {pos}");
            }
        }
    }

    #[test]
    fn height_references_parse_and_name_the_choices() {
        assert_eq!(
            "EGM96".parse::<HeightReference>(),
            Ok(HeightReference::Egm96)
        );
        let err = "geoid".parse::<HeightReference>().unwrap_err();
        assert!(err.contains("ellipsoid or egm96"), "{err}");
    }
}
