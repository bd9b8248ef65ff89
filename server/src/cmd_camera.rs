//! `dsmtiles camera`: project and localise points through an image's RPC camera, and show
//! what the camera says about an image.
//!
//! Pixel coordinates follow GDAL's convention (centre of the top-left pixel at (0.5, 0.5)),
//! so the numbers agree with `gdaltransform -rpc`.

use std::io::{BufRead, Write};
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use clap::{Args, Subcommand};
use engine::camera::view::{footprint, view_angles, ViewAngles};
use engine::camera::{read_camera, Acquisition, CameraFile, GroundBox};
use serde::Serialize;

#[derive(Debug, Args)]
#[command(after_help = "Examples:
  echo \"55.65 -21.23 1200\" | dsmtiles camera project img_01.tif
  echo \"512 512 1200\" | dsmtiles camera localize img_01.tif
  dsmtiles camera info img_01.tif --json")]
pub struct CameraArgs {
    #[command(subcommand)]
    pub command: CameraCommand,
}

#[derive(Debug, Subcommand)]
pub enum CameraCommand {
    /// Ground → image. Reads lines `lon lat h` (degrees, degrees, metres above the WGS84
    /// ellipsoid) on standard input and writes one line `col row` per input line.
    ///
    /// A line that cannot be projected (not three numbers, far outside the RPC's validity
    /// box) gives `nan nan` on standard output, an error naming the line on standard error,
    /// and a failing exit status at the end. Empty lines and `#` comments are echoed empty.
    ///
    /// Example: echo "55.65 -21.23 1200" | dsmtiles camera project img_01.tif
    Project {
        /// Image with an RPC (GeoTIFF, NITF, raster with .RPB/_RPC.TXT) or vendor RPC XML.
        image: PathBuf,
    },
    /// Image → ground. Reads lines `col row h` (GDAL pixel convention, metres) on standard
    /// input and writes one line `lon lat` per input line (degrees), same error rules as
    /// `project`.
    Localize {
        /// Image with an RPC (GeoTIFF, NITF, raster with .RPB/_RPC.TXT) or vendor RPC XML.
        image: PathBuf,
    },
    /// What the camera says about an image: RPC validity box, ground footprint, acquisition
    /// metadata and view angles at the image centre.
    Info {
        /// Image with an RPC (GeoTIFF, NITF, raster with .RPB/_RPC.TXT) or vendor RPC XML.
        image: PathBuf,
        /// Write JSON instead of text.
        #[arg(long)]
        json: bool,
        /// Height (m) at which the image centre is localised for the view angles; default
        /// the RPC's height offset.
        #[arg(long)]
        height: Option<f64>,
        /// Height range (m) of the footprint, `MIN,MAX`; default the RPC's validity range.
        #[arg(long, value_delimiter = ',', num_args = 2)]
        footprint_heights: Option<Vec<f64>>,
    },
}

pub fn run(args: CameraArgs) -> Result<()> {
    match args.command {
        CameraCommand::Project { image } => {
            let camera = load(&image)?;
            stream(&image, "lon lat h", |[lon, lat, h]| {
                let (col, row) = camera.rpc.project_checked(lon, lat, h)?;
                Ok(format!("{col:.9} {row:.9}"))
            })
        }
        CameraCommand::Localize { image } => {
            let camera = load(&image)?;
            stream(&image, "col row h", |[col, row, h]| {
                let (lon, lat) = camera.rpc.localize(col, row, h)?;
                Ok(format!("{lon:.12} {lat:.12}"))
            })
        }
        CameraCommand::Info {
            image,
            json,
            height,
            footprint_heights,
        } => {
            let camera = load(&image)?;
            let info = info(&camera, height, footprint_heights.as_deref())?;
            let mut out = std::io::stdout().lock();
            if json {
                serde_json::to_writer_pretty(&mut out, &info).context("writing JSON")?;
                writeln!(out)?;
            } else {
                write!(out, "{}", info.to_text())?;
            }
            Ok(())
        }
    }
}

fn load(image: &Path) -> Result<CameraFile> {
    // the engine's error names the file
    read_camera(image).context("reading the camera")
}

/// Reads three numbers per stdin line, writes `f`'s answer (or `nan nan`) per line.
fn stream(
    image: &Path,
    fields: &str,
    f: impl Fn([f64; 3]) -> std::result::Result<String, engine::camera::CameraError>,
) -> Result<()> {
    let stdin = std::io::stdin().lock();
    let mut stdout = std::io::BufWriter::new(std::io::stdout().lock());
    let mut stderr = std::io::stderr().lock();
    let (lines, failures) = process_lines(stdin, &mut stdout, &mut stderr, fields, f)?;
    stdout.flush()?;
    if failures > 0 {
        bail!(
            "{failures} of {lines} input lines could not be processed with the camera of {}",
            image.display()
        );
    }
    Ok(())
}

/// The line loop of `project`/`localize`: `(lines read, lines failed)`.
pub fn process_lines(
    input: impl BufRead,
    out: &mut impl Write,
    err: &mut impl Write,
    fields: &str,
    f: impl Fn([f64; 3]) -> std::result::Result<String, engine::camera::CameraError>,
) -> Result<(usize, usize)> {
    let mut count = 0;
    let mut failures = 0;
    for (i, line) in input.lines().enumerate() {
        let line = line.context("reading standard input")?;
        count += 1;
        let content = line.split('#').next().unwrap_or("").trim();
        if content.is_empty() {
            writeln!(out)?;
            continue;
        }
        let answer = parse_three(content)
            .map_err(|problem| {
                format!("expected three numbers `{fields}`, got '{content}' ({problem})")
            })
            .and_then(|p| f(p).map_err(|e| e.to_string()));
        match answer {
            Ok(text) => writeln!(out, "{text}")?,
            Err(message) => {
                failures += 1;
                writeln!(out, "nan nan")?;
                writeln!(err, "line {}: {message}", i + 1)?;
            }
        }
    }
    Ok((count, failures))
}

fn parse_three(text: &str) -> std::result::Result<[f64; 3], String> {
    let tokens: Vec<&str> = text
        .split(|c: char| c.is_whitespace() || c == ',')
        .filter(|t| !t.is_empty())
        .collect();
    if tokens.len() != 3 {
        return Err(format!("{} fields", tokens.len()));
    }
    let mut out = [0.0; 3];
    for (o, t) in out.iter_mut().zip(&tokens) {
        *o = t
            .parse::<f64>()
            .ok()
            .filter(|v| v.is_finite())
            .ok_or_else(|| format!("'{t}' is not a finite number"))?;
    }
    Ok(out)
}

/// The report of `dsmtiles camera info`.
#[derive(Debug, Serialize)]
pub struct CameraInfo {
    pub path: PathBuf,
    pub width_px: Option<usize>,
    pub height_px: Option<usize>,
    pub validity: GroundBox,
    /// Footprint polygon (lon°, lat°), counter-clockwise, between the two heights.
    pub footprint: Option<Footprint>,
    pub acquisition: Acquisition,
    pub centre: Option<Centre>,
}

#[derive(Debug, Serialize)]
pub struct Footprint {
    pub h_min_m: f64,
    pub h_max_m: f64,
    pub lon_lat_deg: Vec<(f64, f64)>,
}

#[derive(Debug, Serialize)]
pub struct Centre {
    pub col_px: f64,
    pub row_px: f64,
    pub h_m: f64,
    pub lon_deg: f64,
    pub lat_deg: f64,
    pub view: ViewAngles,
}

fn info(
    camera: &CameraFile,
    height: Option<f64>,
    footprint_heights: Option<&[f64]>,
) -> Result<CameraInfo> {
    let rpc = &camera.rpc;
    let validity = rpc.validity();
    let h_centre = height.unwrap_or(rpc.height_off);
    let (h_min, h_max) = match footprint_heights {
        Some([a, b]) => (a.min(*b), a.max(*b)),
        _ => (validity.h_min_m, validity.h_max_m),
    };
    let (footprint, centre) = match (camera.width_px, camera.height_px) {
        (Some(w), Some(h)) => {
            let ring = footprint(rpc, w, h, h_min, h_max).with_context(|| {
                format!(
                    "footprint of {} between {h_min} m and {h_max} m",
                    camera.path.display()
                )
            })?;
            let (col, row) = (w as f64 / 2.0, h as f64 / 2.0);
            let (lon, lat) = rpc
                .localize(col, row, h_centre)
                .with_context(|| format!("localising the image centre at {h_centre} m"))?;
            let view =
                view_angles(rpc, lon, lat, h_centre).context("view angles at the image centre")?;
            (
                Some(Footprint {
                    h_min_m: h_min,
                    h_max_m: h_max,
                    lon_lat_deg: ring,
                }),
                Some(Centre {
                    col_px: col,
                    row_px: row,
                    h_m: h_centre,
                    lon_deg: lon,
                    lat_deg: lat,
                    view,
                }),
            )
        }
        _ => (None, None),
    };
    Ok(CameraInfo {
        path: camera.path.clone(),
        width_px: camera.width_px,
        height_px: camera.height_px,
        validity,
        footprint,
        acquisition: camera.acquisition.clone(),
        centre,
    })
}

impl CameraInfo {
    fn to_text(&self) -> String {
        let mut s = String::new();
        let v = &self.validity;
        s += &format!("Image:      {}\n", self.path.display());
        match (self.width_px, self.height_px) {
            (Some(w), Some(h)) => s += &format!("Size:       {w} × {h} px\n"),
            _ => s += "Size:       unknown (vendor RPC file without raster size)\n",
        }
        s += &format!(
            "RPC validity: lon [{:.6}, {:.6}]°, lat [{:.6}, {:.6}]°, h [{:.1}, {:.1}] m\n",
            v.lon_min_deg, v.lon_max_deg, v.lat_min_deg, v.lat_max_deg, v.h_min_m, v.h_max_m
        );
        if let Some(fp) = &self.footprint {
            s += &format!("Footprint ({:.1} m to {:.1} m):\n", fp.h_min_m, fp.h_max_m);
            for (lon, lat) in &fp.lon_lat_deg {
                s += &format!("  {lon:.7} {lat:.7}\n");
            }
        }
        if let Some(c) = &self.centre {
            s += &format!(
                "Centre:     pixel ({}, {}) at {:.1} m → lon {:.7}°, lat {:.7}°\n",
                c.col_px, c.row_px, c.h_m, c.lon_deg, c.lat_deg
            );
            s += &format!(
                "View:       incidence {:.3}°, satellite elevation {:.3}°, azimuth {:.3}°\n",
                c.view.incidence_deg, c.view.elevation_deg, c.view.azimuth_deg
            );
        }
        let a = &self.acquisition;
        let opt = |v: &Option<f64>| v.map_or("unknown".to_string(), |x| format!("{x}°"));
        s += "Acquisition:\n";
        s += &format!(
            "  satellite:            {}\n",
            a.satellite.as_deref().unwrap_or("unknown")
        );
        s += &format!(
            "  date/time:            {}\n",
            a.datetime.as_deref().unwrap_or("unknown")
        );
        s += &format!(
            "  satellite azimuth:    {}\n",
            opt(&a.satellite_azimuth_deg)
        );
        s += &format!(
            "  satellite elevation:  {}\n",
            opt(&a.satellite_elevation_deg)
        );
        s += &format!("  sun azimuth:          {}\n", opt(&a.sun_azimuth_deg));
        s += &format!("  sun elevation:        {}\n", opt(&a.sun_elevation_deg));
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bad_lines_give_nan_and_a_named_error_and_keep_alignment() {
        let input = "1 2 3\n\n# comment\n1 2\nx 2 3\n4,5,6\n";
        let mut out = Vec::new();
        let mut err = Vec::new();
        let (n, failed) =
            process_lines(input.as_bytes(), &mut out, &mut err, "a b c", |[a, b, c]| {
                Ok(format!("{}", a + b + c))
            })
            .expect("in-memory io");
        assert_eq!((n, failed), (6, 2));
        assert_eq!(
            String::from_utf8_lossy(&out),
            "6\n\n\nnan nan\nnan nan\n15\n"
        );
        let err = String::from_utf8_lossy(&err);
        assert!(
            err.contains("line 4: expected three numbers `a b c`, got '1 2' (2 fields)"),
            "{err}"
        );
        assert!(
            err.contains("line 5:") && err.contains("'x' is not a finite number"),
            "{err}"
        );
    }
}
