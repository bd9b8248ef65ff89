//! Layers: named tile sources with their encoding settings, configured from a TOML file
//! (`--config dsmtiles.toml`) and/or `--layer NAME=PATH` flags.
//!
//! ```toml
//! listen = "127.0.0.1:8080"
//! cache_dir = "/var/cache/dsmtiles"
//! memory_cache_mb = 512
//! cors_origins = "*"        # or "none", or "https://maps.example.org,http://localhost:5173"
//!
//! [[layer]]
//! name = "reunion"
//! path = "dsm.tif"          # relative to this file
//! kind = "raster"           # an existing DSM raster (default for .tif files)
//! nodata_height_m = 0.0     # height PNG tiles show where there is no data
//!
//! [[layer]]
//! name = "city"
//! path = "scene/view_*.tif" # a directory or glob of images with RPCs
//! kind = "images"           # computed lazily per tile by the stereo pipeline
//! [layer.pipeline]          # all optional
//! matcher = "sgm"           # or "net": the paper's network
//! weights = "run/weights.safetensors"  # net only; net.json beside it; relative to this file
//! device = "cpu"            # net only: cpu, cuda (every GPU) or cuda:0,1
//! pairs_per_tile = 3
//! overlap_px = 16
//! resolution_m = 0.5        # default: the images' ground sample distance
//! height_range_m = [50.0, 250.0]  # default: a coarse pass at start-up
//! pyramid_levels = 3        # zooms down to native − 3 use 1/2 … 1/8 images
//! min_compute_zoom = 16     # lowest zoom computed; default: native − pyramid_levels
//! zooms_from_children = 3   # zooms below it down-sampled from their children (≤ 64 tiles)
//! [layer.pipeline.sgm]      # SGM parameters, keys as `dsmtiles dsm --sgm` (all optional)
//! census = "5x5"
//! p1 = 24
//! p2 = 100
//! lr_check = 1              # pixels, or false
//! ```

use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{bail, Context, Result};
use serde::Deserialize;

use crate::pipeline_source::{is_image_set, PipelineSettings, PipelineSource};
use crate::raster_source::{fnv1a64, RasterSource};
use crate::source::TileSource;

/// The whole configuration file.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ConfigFile {
    pub listen: Option<String>,
    pub cache_dir: Option<PathBuf>,
    pub memory_cache_mb: Option<u64>,
    pub workers: Option<usize>,
    pub queue_capacity: Option<usize>,
    pub max_job_area_km2: Option<f64>,
    pub max_job_pixels: Option<u64>,
    pub cors_origins: Option<crate::cors::CorsOrigins>,
    #[serde(default, rename = "layer")]
    pub layers: Vec<LayerConfig>,
}

/// Kinds of layer data.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LayerKind {
    /// An existing DSM raster (GeoTIFF or anything GDAL reads), in any CRS.
    Raster,
    /// Overlapping images with RPCs (a directory or a file-name glob), computed per tile by
    /// the stereo pipeline.
    Images,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LayerConfig {
    pub name: String,
    pub path: PathBuf,
    pub kind: Option<LayerKind>,
    /// Height written into PNG tiles where there is no data (m). Default 0.
    pub nodata_height_m: Option<f32>,
    /// Processing settings of an `images` layer.
    pub pipeline: Option<PipelineSettings>,
}

impl ConfigFile {
    pub fn read(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("reading config {}", path.display()))?;
        let mut config: ConfigFile =
            toml::from_str(&text).with_context(|| format!("parsing config {}", path.display()))?;
        let base = path.parent().unwrap_or(Path::new("."));
        for layer in &mut config.layers {
            if layer.path.is_relative() {
                layer.path = base.join(&layer.path);
            }
            let weights = layer.pipeline.as_mut().and_then(|p| p.weights.as_mut());
            if let Some(weights) = weights.filter(|w| w.is_relative()) {
                *weights = base.join(&*weights);
            }
        }
        Ok(config)
    }
}

/// Parses a `--layer NAME=PATH` flag.
pub fn parse_layer_flag(flag: &str) -> Result<LayerConfig, String> {
    let (name, path) = flag
        .split_once('=')
        .ok_or_else(|| format!("'{flag}' is not NAME=PATH"))?;
    validate_name(name)?;
    if path.is_empty() {
        return Err(format!("layer '{name}' has an empty path"));
    }
    Ok(LayerConfig {
        name: name.to_string(),
        path: PathBuf::from(path),
        kind: None,
        nodata_height_m: None,
        pipeline: None,
    })
}

/// Layer names appear in URLs: letters, digits, '-', '_' and '.', not starting with '.'.
pub fn validate_name(name: &str) -> Result<(), String> {
    let ok = !name.is_empty()
        && name.len() <= 64
        && !name.starts_with('.')
        && name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.'));
    if ok {
        Ok(())
    } else {
        Err(format!(
            "layer name '{name}' must be 1–64 letters, digits, '-', '_' or '.' (not starting with '.')"
        ))
    }
}

/// A layer ready to serve.
pub struct Layer {
    pub name: String,
    pub source: Arc<dyn TileSource>,
    /// Height PNG encodings give nodata pixels (m).
    pub nodata_height_m: f32,
    /// Source version + encoding settings: the cache key prefix of this layer's tiles.
    pub cache_version: String,
}

impl Layer {
    pub fn open(config: &LayerConfig) -> Result<Self> {
        validate_name(&config.name).map_err(anyhow::Error::msg)?;
        let kind = match config.kind {
            Some(kind) => kind,
            None => infer_kind(&config.path)?,
        };
        let source: Arc<dyn TileSource> = match kind {
            LayerKind::Raster => Arc::new(RasterSource::open(&config.path).with_context(|| {
                format!("layer '{}': opening {}", config.name, config.path.display())
            })?),
            LayerKind::Images => {
                let settings = config.pipeline.clone().unwrap_or_default();
                Arc::new(
                    PipelineSource::open(&config.path, &settings).with_context(|| {
                        format!(
                            "layer '{}': opening the images {}",
                            config.name,
                            config.path.display()
                        )
                    })?,
                )
            }
        };
        if config.pipeline.is_some() && kind != LayerKind::Images {
            bail!(
                "layer '{}': [layer.pipeline] settings apply to images layers only",
                config.name
            );
        }
        let nodata_height_m = config.nodata_height_m.unwrap_or(0.0);
        if !nodata_height_m.is_finite() {
            bail!("layer '{}': nodata_height_m must be finite", config.name);
        }
        // `tiff=…` names the tile encoding, so tiles cached by an older encoding are not served.
        let settings = format!(
            "{}|nodata={nodata_height_m}|tiff=deflate,gdal-metadata",
            source.metadata().version
        );
        Ok(Self {
            name: config.name.clone(),
            cache_version: format!("{:016x}", fnv1a64(settings.as_bytes())),
            source,
            nodata_height_m,
        })
    }
}

fn infer_kind(path: &Path) -> Result<LayerKind> {
    let ext = path
        .extension()
        .map(|e| e.to_string_lossy().to_ascii_lowercase())
        .unwrap_or_default();
    // By content: a directory, a glob or a raster with an RPC camera is imagery to match;
    // any other raster is a DSM.
    if is_image_set(path) {
        return Ok(LayerKind::Images);
    }
    if path.is_file() && matches!(ext.as_str(), "tif" | "tiff" | "vrt" | "img") {
        return Ok(LayerKind::Raster);
    }
    if !path.exists() {
        bail!("{} does not exist", path.display());
    }
    bail!(
        "{}: cannot tell the layer kind; give a DSM raster (.tif), a directory or glob of images with RPCs, or set `kind` in the config",
        path.display()
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layer_flags_parse_and_reject_bad_names() {
        let l = parse_layer_flag("demo=/data/dsm.tif").unwrap();
        assert_eq!(l.name, "demo");
        assert_eq!(l.path, PathBuf::from("/data/dsm.tif"));
        assert!(parse_layer_flag("nopath")
            .unwrap_err()
            .contains("NAME=PATH"));
        assert!(parse_layer_flag("a/b=x.tif").unwrap_err().contains("a/b"));
        assert!(parse_layer_flag("x=").is_err());
    }

    #[test]
    fn config_paths_are_relative_to_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("dsmtiles.toml");
        std::fs::write(
            &path,
            "memory_cache_mb = 64\n[[layer]]\nname = \"a\"\npath = \"dsm.tif\"\n",
        )
        .unwrap();
        let c = ConfigFile::read(&path).unwrap();
        assert_eq!(c.memory_cache_mb, Some(64));
        assert_eq!(c.layers[0].path, dir.path().join("dsm.tif"));
        std::fs::write(&path, "cors_origins = \"https://maps.example.org\"\n").unwrap();
        assert_eq!(
            ConfigFile::read(&path).unwrap().cors_origins,
            Some(crate::cors::CorsOrigins::List(vec![
                "https://maps.example.org".into()
            ]))
        );
        std::fs::write(&path, "cors_origins = \"maps.example.org\"\n").unwrap();
        let e = format!("{:#}", ConfigFile::read(&path).unwrap_err());
        assert!(e.contains("http:// or https://"), "{e}");
        std::fs::write(
            &path,
            "[[layer]]\nname = \"city\"\npath = \"scene\"\nkind = \"images\"\n[layer.pipeline]\npairs_per_tile = 2\nheight_range_m = [10.0, 250.0]\n",
        )
        .unwrap();
        let c = ConfigFile::read(&path).unwrap();
        assert_eq!(c.layers[0].kind, Some(LayerKind::Images));
        let p = c.layers[0].pipeline.clone().unwrap();
        assert_eq!(p.pairs_per_tile, 2);
        assert_eq!(p.height_range_m, Some([10.0, 250.0]));
        assert_eq!(p.matcher, "sgm", "unset settings keep their defaults");
        std::fs::write(
            &path,
            "[[layer]]\nname = \"city\"\npath = \"scene\"\n[layer.pipeline]\npairs = 2\n",
        )
        .unwrap();
        let e = format!("{:#}", ConfigFile::read(&path).unwrap_err());
        assert!(e.contains("pairs"), "{e}");
        std::fs::write(
            &path,
            "[[layer]]\nname = \"city\"\npath = \"scene\"\n[layer.pipeline]\nmatcher = \"net\"\nweights = \"run/w.safetensors\"\ndevice = \"cuda:0,1\"\n",
        )
        .unwrap();
        let p = ConfigFile::read(&path).unwrap().layers[0]
            .pipeline
            .clone()
            .unwrap();
        assert_eq!(p.matcher, "net");
        assert_eq!(p.weights, Some(dir.path().join("run/w.safetensors")));
        assert_eq!(p.device.as_deref(), Some("cuda:0,1"));
        std::fs::write(
            &path,
            "[[layer]]\nname = \"city\"\npath = \"scene\"\n[layer.pipeline.sgm]\ncensus = \"7x7\"\np1 = 16\nlr_check = false\n",
        )
        .unwrap();
        let p = ConfigFile::read(&path).unwrap().layers[0]
            .pipeline
            .clone()
            .unwrap();
        assert_eq!(p.sgm.census.as_deref(), Some("7x7"));
        assert_eq!(p.sgm.p1, Some(16));
        std::fs::write(
            &path,
            "[[layer]]\nname = \"city\"\npath = \"scene\"\n[layer.pipeline.sgm]\ncensus_size = 7\n",
        )
        .unwrap();
        let e = format!("{:#}", ConfigFile::read(&path).unwrap_err());
        assert!(e.contains("census_size"), "{e}");
        std::fs::write(&path, "bogus = 1\n").unwrap();
        let e = format!("{:#}", ConfigFile::read(&path).unwrap_err());
        assert!(e.contains("bogus"), "{e}");
    }
}
