//! HTTP side of the driver: the layer's TileJSON, and its Float32 GeoTIFF tiles.

use std::collections::HashMap;
use std::io::Read;
use std::sync::Mutex;
use std::time::Duration;

use crate::mercator::{DatasetLayout, TILE_SIZE_PX};

/// Driver open options (`-oo KEY=VALUE`).
#[derive(Debug, Clone, PartialEq)]
pub struct OpenOptions {
    /// Full resolution zoom; the layer's `maxzoom` when absent.
    pub max_zoom: Option<u32>,
    pub timeout: Duration,
    pub max_connections: usize,
    /// `user:password` for HTTP basic authentication.
    pub userpwd: Option<String>,
    /// A bearer token sent as `Authorization: Bearer …`.
    pub token: Option<String>,
    /// Heights above the EGM96 geoid (the server converts them) instead of the ellipsoid.
    pub geoid_heights: bool,
    /// The heights' confidence (0–1, the `.confidence.tif` tiles) instead of the heights.
    pub confidence: bool,
}

impl Default for OpenOptions {
    fn default() -> Self {
        Self {
            max_zoom: None,
            timeout: Duration::from_secs(60),
            max_connections: 4,
            userpwd: None,
            token: None,
            geoid_heights: false,
            confidence: false,
        }
    }
}

impl OpenOptions {
    /// From GDAL's `KEY=VALUE` open options; unknown keys are an error naming them.
    pub fn parse<'a>(items: impl IntoIterator<Item = &'a str>) -> Result<Self, String> {
        let mut options = Self::default();
        for item in items {
            let (key, value) = item
                .split_once('=')
                .ok_or_else(|| format!("open option '{item}' is not KEY=VALUE"))?;
            let number = |what: &str| -> Result<u64, String> {
                value
                    .trim()
                    .parse::<u64>()
                    .map_err(|_| format!("open option {what}={value}: expected a whole number"))
            };
            match key.to_ascii_uppercase().as_str() {
                "MAXZOOM" => options.max_zoom = Some(number("MAXZOOM")?.min(30) as u32),
                "TIMEOUT" => options.timeout = Duration::from_secs(number("TIMEOUT")?.max(1)),
                "MAX_CONNECTIONS" => options.max_connections = number("MAX_CONNECTIONS")?.clamp(1, 64) as usize,
                "USERPWD" => options.userpwd = Some(value.to_string()),
                "TOKEN" => options.token = Some(value.to_string()),
                "HEIGHTS" => {
                    options.geoid_heights = match value.trim().to_ascii_uppercase().as_str() {
                        "ELLIPSOID" => false,
                        "EGM96" => true,
                        _ => return Err(format!("open option HEIGHTS={value}: expected ELLIPSOID or EGM96")),
                    }
                }
                "VALUES" => {
                    options.confidence = match value.trim().to_ascii_uppercase().as_str() {
                        "HEIGHTS" => false,
                        "CONFIDENCE" => true,
                        _ => return Err(format!("open option VALUES={value}: expected HEIGHTS or CONFIDENCE")),
                    }
                }
                other => return Err(format!("unknown open option '{other}' (known: MAXZOOM, TIMEOUT, MAX_CONNECTIONS, USERPWD, TOKEN, HEIGHTS, VALUES)")),
            }
        }
        Ok(options)
    }
}

/// What the layer's TileJSON says, as far as the driver needs it.
#[derive(Debug, Clone, PartialEq)]
pub struct LayerInfo {
    pub name: String,
    pub bounds: [f64; 4],
    pub min_zoom: u32,
    pub max_zoom: u32,
    /// Height range of the layer in metres, when the server knows it.
    pub height_range_m: Option<(f64, f64)>,
}

/// Outcome of reading one tile.
#[derive(Debug, Clone, PartialEq)]
pub enum TileRead {
    Data(Vec<f32>),
    /// 204: no coverage; the block is all nodata.
    Empty,
}

/// An open layer: base URL, keep-alive HTTP agent, layout, and tiles fetched ahead.
pub struct Connection {
    base_url: String,
    agent: ureq::Agent,
    auth_header: Option<String>,
    pub options: OpenOptions,
    pub layer: LayerInfo,
    pub layout: DatasetLayout,
    prefetched: Mutex<HashMap<TileKey, Result<TileRead, String>>>,
}

/// `(zoom, x, y)` of a tile.
type TileKey = (u32, u32, u32);

/// The most tiles kept from a prefetch before they are read.
const PREFETCH_LIMIT: usize = 256;

impl Connection {
    /// The band's description, the heights' vertical reference ("" for a confidence) and
    /// the band's unit ("" for a confidence).
    pub fn band_labels(&self) -> [&'static std::ffi::CStr; 3] {
        if self.options.confidence {
            [c"confidence of the height, 0 to 1", c"", c""]
        } else if self.options.geoid_heights {
            [c"height above the EGM96 geoid", c"EGM96 geoid", c"m"]
        } else {
            [
                c"height above the WGS 84 ellipsoid",
                c"WGS 84 ellipsoid",
                c"m",
            ]
        }
    }

    /// Opens `http://HOST:PORT/layers/LAYER` (the part after `DSMTILES:`).
    pub fn open(url: &str, options: OpenOptions) -> Result<Self, String> {
        let base_url = url.trim_end_matches('/').to_string();
        if !base_url.starts_with("http://") && !base_url.starts_with("https://") {
            return Err(format!(
                "'{url}' is not a layer URL: expected DSMTILES:http://HOST:PORT/layers/LAYER"
            ));
        }
        let agent = ureq::AgentBuilder::new()
            .timeout(options.timeout)
            .max_idle_connections_per_host(options.max_connections)
            .build();
        let auth_header = auth_header(&options);
        let mut connection = Self {
            base_url,
            agent,
            auth_header,
            layer: LayerInfo {
                name: String::new(),
                bounds: [0.0; 4],
                min_zoom: 0,
                max_zoom: 0,
                height_range_m: None,
            },
            layout: DatasetLayout::new([0.0; 4], 0, 0),
            options,
            prefetched: Mutex::new(HashMap::new()),
        };
        let tilejson = connection.get_json("tilejson.json")?;
        connection.layer = parse_tilejson(&tilejson)?;
        // The server's range is ellipsoidal: a geoid layer reports none rather than a wrong one.
        connection.layer.height_range_m = if connection.options.confidence {
            Some((0.0, 1.0))
        } else if connection.options.geoid_heights {
            None
        } else {
            connection.height_range_from_layer_list()
        };
        let max_zoom = connection
            .options
            .max_zoom
            .unwrap_or(connection.layer.max_zoom);
        if max_zoom < connection.layer.min_zoom {
            return Err(format!(
                "MAXZOOM={max_zoom} is below the layer's minzoom {}",
                connection.layer.min_zoom
            ));
        }
        connection.layout =
            DatasetLayout::new(connection.layer.bounds, connection.layer.min_zoom, max_zoom);
        Ok(connection)
    }

    fn request(&self, path: &str) -> ureq::Request {
        let request = self.agent.get(&format!("{}/{path}", self.base_url));
        match &self.auth_header {
            Some(value) => request.set("Authorization", value),
            None => request,
        }
    }

    /// The server lists each layer's height range in `GET /layers`, beside this layer's URL.
    fn height_range_from_layer_list(&self) -> Option<(f64, f64)> {
        let (layers_url, name) = self.base_url.rsplit_once('/')?;
        let response = self.agent.get(layers_url).call().ok()?;
        let list: serde_json::Value =
            serde_json::from_reader(response.into_reader().take(16 << 20)).ok()?;
        let layer = list
            .as_array()?
            .iter()
            .find(|l| l.get("name").and_then(|n| n.as_str()) == Some(name))?;
        let number = |key: &str| layer.get(key).and_then(serde_json::Value::as_f64);
        Some((number("height_min_m")?, number("height_max_m")?))
    }

    fn get_json(&self, path: &str) -> Result<serde_json::Value, String> {
        let response = self
            .request(path)
            .call()
            .map_err(|e| describe_error(&self.base_url, path, e))?;
        let mut body = String::new();
        response
            .into_reader()
            .take(16 << 20)
            .read_to_string(&mut body)
            .map_err(|e| format!("{}/{path}: reading the response failed: {e}", self.base_url))?;
        serde_json::from_str(&body)
            .map_err(|e| format!("{}/{path}: not valid JSON: {e}", self.base_url))
    }

    /// One tile, from the prefetched ones or over HTTP.
    pub fn read_tile(&self, zoom: u32, x: u32, y: u32) -> Result<TileRead, String> {
        if let Some(tile) = self
            .prefetched
            .lock()
            .map_err(|_| "tile cache poisoned")?
            .remove(&(zoom, x, y))
        {
            return tile;
        }
        self.fetch_tile(zoom, x, y)
    }

    /// Fetch tiles in parallel (at most `MAX_CONNECTIONS` at once) so that the blocks of a
    /// multi-block read are then served from memory.
    pub fn prefetch(&self, tiles: &[(u32, u32, u32)]) {
        let wanted: Vec<_> = {
            let Ok(cache) = self.prefetched.lock() else {
                return;
            };
            let room = PREFETCH_LIMIT.saturating_sub(cache.len());
            tiles
                .iter()
                .copied()
                .filter(|t| !cache.contains_key(t))
                .take(room)
                .collect()
        };
        if wanted.len() < 2 {
            return;
        }
        let workers = self.options.max_connections.min(wanted.len());
        let chunk = wanted.len().div_ceil(workers);
        let results: Vec<_> = std::thread::scope(|scope| {
            let handles: Vec<_> = wanted
                .chunks(chunk)
                .map(|part| {
                    scope.spawn(move || {
                        part.iter()
                            .map(|&(z, x, y)| ((z, x, y), self.fetch_tile(z, x, y)))
                            .collect::<Vec<_>>()
                    })
                })
                .collect();
            handles
                .into_iter()
                .filter_map(|h| h.join().ok())
                .flatten()
                .collect()
        });
        if let Ok(mut cache) = self.prefetched.lock() {
            cache.extend(results);
        }
    }

    fn fetch_tile(&self, zoom: u32, x: u32, y: u32) -> Result<TileRead, String> {
        let (suffix, query) = match (self.options.confidence, self.options.geoid_heights) {
            (true, _) => ("confidence.tif", ""),
            (false, true) => ("tif", "?heights=egm96"),
            (false, false) => ("tif", ""),
        };
        let path = format!("tiles/{zoom}/{x}/{y}.{suffix}{query}");
        let response = self
            .request(&path)
            .call()
            .map_err(|e| describe_error(&self.base_url, &path, e))?;
        if response.status() == 204 {
            return Ok(TileRead::Empty);
        }
        let mut body = Vec::new();
        response
            .into_reader()
            .take(64 << 20)
            .read_to_end(&mut body)
            .map_err(|e| format!("{}/{path}: reading the tile failed: {e}", self.base_url))?;
        decode_tile(&body)
            .map(TileRead::Data)
            .map_err(|e| format!("{}/{path}: {e}", self.base_url))
    }
}

fn auth_header(options: &OpenOptions) -> Option<String> {
    if let Some(token) = &options.token {
        return Some(format!("Bearer {token}"));
    }
    options
        .userpwd
        .as_ref()
        .map(|userpwd| format!("Basic {}", base64(userpwd.as_bytes())))
}

fn base64(bytes: &[u8]) -> String {
    const ALPHABET: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut out = String::with_capacity(bytes.len().div_ceil(3) * 4);
    for chunk in bytes.chunks(3) {
        let b = [
            chunk[0],
            *chunk.get(1).unwrap_or(&0),
            *chunk.get(2).unwrap_or(&0),
        ];
        let n = (u32::from(b[0]) << 16) | (u32::from(b[1]) << 8) | u32::from(b[2]);
        for i in 0..4 {
            if i <= chunk.len() {
                out.push(ALPHABET[((n >> (18 - 6 * i)) & 63) as usize] as char);
            } else {
                out.push('=');
            }
        }
    }
    out
}

/// A readable message for a failed request, with the server's problem+json detail if any.
fn describe_error(base_url: &str, path: &str, error: ureq::Error) -> String {
    match error {
        ureq::Error::Status(code, response) => {
            let mut body = String::new();
            let _ = response
                .into_reader()
                .take(64 << 10)
                .read_to_string(&mut body);
            let detail = serde_json::from_str::<serde_json::Value>(&body)
                .ok()
                .and_then(|v| {
                    let title = v.get("title").and_then(|t| t.as_str()).map(str::to_string);
                    let detail = v.get("detail").and_then(|t| t.as_str()).map(str::to_string);
                    match (title, detail) {
                        (Some(t), Some(d)) => Some(format!("{t}: {d}")),
                        (t, d) => t.or(d),
                    }
                })
                .unwrap_or_else(|| body.trim().chars().take(300).collect());
            format!("{base_url}/{path}: HTTP {code}: {detail}")
        }
        ureq::Error::Transport(t) => t.to_string(),
    }
}

fn parse_tilejson(value: &serde_json::Value) -> Result<LayerInfo, String> {
    let number = |key: &str| value.get(key).and_then(serde_json::Value::as_f64);
    let bounds: Vec<f64> = value
        .get("bounds")
        .and_then(|b| b.as_array())
        .map(|b| b.iter().filter_map(serde_json::Value::as_f64).collect())
        .unwrap_or_default();
    let bounds: [f64; 4] = bounds.try_into().map_err(|_| {
        "the layer's TileJSON has no valid 'bounds' [west, south, east, north]".to_string()
    })?;
    let max_zoom = number("maxzoom").ok_or("the layer's TileJSON has no 'maxzoom'")?;
    Ok(LayerInfo {
        name: value
            .get("name")
            .and_then(|n| n.as_str())
            .unwrap_or_default()
            .to_string(),
        bounds,
        min_zoom: number("minzoom").unwrap_or(0.0).clamp(0.0, 30.0) as u32,
        max_zoom: max_zoom.clamp(0.0, 30.0) as u32,
        height_range_m: None,
    })
}

/// Decode a server tile: a 256×256 single-band Float32 GeoTIFF.
pub fn decode_tile(bytes: &[u8]) -> Result<Vec<f32>, String> {
    let mut decoder = tiff::decoder::Decoder::new(std::io::Cursor::new(bytes))
        .map_err(|e| format!("not a GeoTIFF tile: {e}"))?;
    let (w, h) = decoder
        .dimensions()
        .map_err(|e| format!("bad tile header: {e}"))?;
    if (w as usize, h as usize) != (TILE_SIZE_PX, TILE_SIZE_PX) {
        return Err(format!(
            "tile is {w}×{h}, expected {TILE_SIZE_PX}×{TILE_SIZE_PX}"
        ));
    }
    match decoder
        .read_image()
        .map_err(|e| format!("cannot decode tile: {e}"))?
    {
        tiff::decoder::DecodingResult::F32(values)
            if values.len() == TILE_SIZE_PX * TILE_SIZE_PX =>
        {
            Ok(values)
        }
        tiff::decoder::DecodingResult::F32(values) => Err(format!(
            "tile has {} values, expected one band",
            values.len()
        )),
        _ => Err("tile is not Float32".to_string()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn open_options_parse_and_reject_unknown() {
        let o = OpenOptions::parse(["MAXZOOM=17", "timeout=5", "MAX_CONNECTIONS=8"]).unwrap();
        assert_eq!(o.max_zoom, Some(17));
        assert_eq!(o.timeout, Duration::from_secs(5));
        assert_eq!(o.max_connections, 8);
        assert!(OpenOptions::parse(["COLOR=red"])
            .unwrap_err()
            .contains("COLOR"));
        assert!(OpenOptions::parse(["MAXZOOM=high"])
            .unwrap_err()
            .contains("whole number"));
        assert!(
            OpenOptions::parse(["values=confidence"])
                .unwrap()
                .confidence
        );
        assert!(!OpenOptions::parse(["VALUES=HEIGHTS"]).unwrap().confidence);
        assert!(OpenOptions::parse(["VALUES=slope"])
            .unwrap_err()
            .contains("expected HEIGHTS or CONFIDENCE"));
    }

    #[test]
    fn basic_auth_header_is_base64() {
        let options = OpenOptions {
            userpwd: Some("Aladdin:open sesame".into()),
            ..Default::default()
        };
        assert_eq!(
            auth_header(&options).as_deref(),
            Some("Basic QWxhZGRpbjpvcGVuIHNlc2FtZQ==")
        );
        assert_eq!(base64(b"a"), "YQ==");
        assert_eq!(base64(b"ab"), "YWI=");
    }

    #[test]
    fn tilejson_needs_bounds_and_maxzoom() {
        let ok = serde_json::json!({"name": "demo", "bounds": [1.0, 2.0, 3.0, 4.0], "minzoom": 10, "maxzoom": 18});
        let info = parse_tilejson(&ok).unwrap();
        assert_eq!(
            (info.min_zoom, info.max_zoom, info.bounds),
            (10, 18, [1.0, 2.0, 3.0, 4.0])
        );
        assert!(parse_tilejson(&serde_json::json!({"maxzoom": 3}))
            .unwrap_err()
            .contains("bounds"));
    }

    #[test]
    fn corrupt_tile_is_an_error_not_a_panic() {
        assert!(decode_tile(b"definitely not a tiff")
            .unwrap_err()
            .contains("not a GeoTIFF"));
        assert!(decode_tile(&[]).is_err());
    }
}
