//! Reading cameras: GDAL's `RPC` metadata domain (GeoTIFF RPC tag, NITF RPC00A/B — GDAL
//! already remaps RPC00A —, `.RPB` and `_RPC.TXT` sidecars) and vendor XML files
//! (Pléiades/SPOT DIMAP `RPC_*.XML` with 1-based image offsets, Maxar/DigitalGlobe `.XML`
//! with RPC00A or RPC00B coefficients).

use std::path::{Path, PathBuf};

use serde::Serialize;

use super::acquisition::{read_json_sidecar, Acquisition};
use super::rpc::{parse_coefficients, parse_scalar, rpc00a_to_b, Rpc};
use super::CameraError;

/// A camera read from a file: its RPC, the image size when known, acquisition metadata.
#[derive(Debug, Clone, Serialize)]
pub struct CameraFile {
    pub path: PathBuf,
    pub rpc: Rpc,
    pub width_px: Option<usize>,
    pub height_px: Option<usize>,
    pub acquisition: Acquisition,
}

/// Reads the camera of `path`: vendor XML when the file is XML, any GDAL raster otherwise.
/// Every error names `path`.
pub fn read_camera(path: &Path) -> Result<CameraFile, CameraError> {
    read_camera_inner(path).map_err(|e| e.in_file(path))
}

fn read_camera_inner(path: &Path) -> Result<CameraFile, CameraError> {
    let mut camera = if let Some(kind) = sidecar_kind(path) {
        let text = std::fs::read_to_string(path)?;
        CameraFile {
            path: path.to_path_buf(),
            rpc: parse_sidecar(kind, &text)?,
            width_px: None,
            height_px: None,
            acquisition: Acquisition::default(),
        }
    } else if looks_like_xml(path)? {
        read_dimap_pair_or_xml(path)?
    } else {
        read_gdal(path)?
    };
    camera.acquisition = read_json_sidecar(path)?.or(camera.acquisition);
    tracing::debug!(path = %path.display(), validity = ?camera.rpc.validity(), "read RPC camera");
    Ok(camera)
}

/// A Pléiades/SPOT product keeps its RPC in `RPC_<id>.XML` and the acquisition angles and
/// raster size in `DIM_<id>.XML` beside it: given either file, read both when both exist.
fn read_dimap_pair_or_xml(path: &Path) -> Result<CameraFile, CameraError> {
    let sibling = |from: &str, to: &str| -> Option<PathBuf> {
        let name = path.file_name()?.to_str()?;
        let rest = name.strip_prefix(from)?;
        Some(path.with_file_name(format!("{to}{rest}"))).filter(|p| p.is_file())
    };
    if let Some(rpc_file) = sibling("DIM_", "RPC_") {
        let dim_text = std::fs::read_to_string(path)?;
        let dim =
            roxmltree::Document::parse(&dim_text).map_err(|e| CameraError::Xml(e.to_string()))?;
        let rpc_text = std::fs::read_to_string(&rpc_file)
            .map_err(|e| CameraError::Io(e).in_file(&rpc_file))?;
        let mut camera = read_vendor_xml(&rpc_file, &rpc_text).map_err(|e| e.in_file(&rpc_file))?;
        camera.path = path.to_path_buf();
        camera.acquisition = Acquisition::from_xml(&dim).or(camera.acquisition);
        let size =
            |name: &str| find_text(dim.root_element(), name).and_then(|t| t.parse::<usize>().ok());
        camera.width_px = size("NCOLS").or(camera.width_px);
        camera.height_px = size("NROWS").or(camera.height_px);
        return Ok(camera);
    }
    let text = std::fs::read_to_string(path)?;
    let mut camera = read_vendor_xml(path, &text)?;
    if let Some(dim_file) = sibling("RPC_", "DIM_") {
        // the acquisition is optional: an unreadable DIM file only loses it
        match std::fs::read_to_string(&dim_file) {
            Ok(dim_text) => match roxmltree::Document::parse(&dim_text) {
                Ok(dim) => {
                    camera.acquisition = Acquisition::from_xml(&dim).or(camera.acquisition);
                    let size = |name: &str| {
                        find_text(dim.root_element(), name).and_then(|t| t.parse::<usize>().ok())
                    };
                    camera.width_px = size("NCOLS").or(camera.width_px);
                    camera.height_px = size("NROWS").or(camera.height_px);
                }
                Err(e) => {
                    tracing::warn!(path = %dim_file.display(), "ignoring malformed DIMAP file: {e}")
                }
            },
            Err(e) => tracing::warn!(path = %dim_file.display(), "cannot read DIMAP file: {e}"),
        }
    }
    Ok(camera)
}

fn looks_like_xml(path: &Path) -> Result<bool, CameraError> {
    if path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("xml"))
    {
        return Ok(true);
    }
    let mut head = [0u8; 64];
    let n = std::io::Read::read(&mut std::fs::File::open(path)?, &mut head)?;
    let text = String::from_utf8_lossy(&head[..n]);
    Ok(text
        .trim_start_matches('\u{feff}')
        .trim_start()
        .starts_with('<'))
}

/// Parses a Pléiades/SPOT DIMAP (`Dimap_Document`) or Maxar/DigitalGlobe (`isd` with
/// `RPB`) document.
pub fn read_vendor_xml(path: &Path, text: &str) -> Result<CameraFile, CameraError> {
    let doc = roxmltree::Document::parse(text).map_err(|e| CameraError::Xml(e.to_string()))?;
    let root = doc.root_element();
    let (rpc, width_px, height_px) = if root.has_tag_name("Dimap_Document") {
        dimap_rpc(&doc)?
    } else if let Some(image) = find(root, "RPB").and_then(|rpb| find(rpb, "IMAGE")) {
        let rpc = digitalglobe_rpc(image)?;
        let size = |name: &str| find_text(root, name).and_then(|t| t.parse::<usize>().ok());
        (rpc, size("NUMCOLUMNS"), size("NUMROWS"))
    } else {
        return Err(CameraError::NoRpc(format!(
            "XML root <{}> is neither a DIMAP document nor a DigitalGlobe file with an <RPB> block",
            root.tag_name().name()
        )));
    };
    rpc.validate()?;
    Ok(CameraFile {
        path: path.to_path_buf(),
        rpc,
        width_px,
        height_px,
        acquisition: Acquisition::from_xml(&doc),
    })
}

fn find<'a, 'i>(node: roxmltree::Node<'a, 'i>, name: &str) -> Option<roxmltree::Node<'a, 'i>> {
    node.descendants().find(|n| n.has_tag_name(name))
}

fn find_text<'a>(node: roxmltree::Node<'a, '_>, name: &str) -> Option<&'a str> {
    find(node, name).and_then(|n| n.text()).map(str::trim)
}

fn required_text<'a>(node: roxmltree::Node<'a, '_>, name: &str) -> Result<&'a str, CameraError> {
    find_text(node, name).ok_or_else(|| CameraError::MissingField { field: name.into() })
}

/// DIMAP v2: `Global_RFM/Inverse_Model` (ground → image, `SAMP_NUM_COEFF_1…20` …) and
/// `RFM_Validity` (offsets and scales). Pléiades and SPOT 6/7 count pixels from 1, so their
/// image offsets are shifted by −1; Pléiades Neo (`GroundtoImage_Values`) counts from 0.
fn dimap_rpc(
    doc: &roxmltree::Document,
) -> Result<(Rpc, Option<usize>, Option<usize>), CameraError> {
    let root = doc.root_element();
    let (model, one_based) = match find(root, "Inverse_Model") {
        Some(m) => (m, true),
        None => match find(root, "GroundtoImage_Values") {
            Some(m) => (m, false),
            None => {
                return Err(CameraError::NoRpc(
                    "DIMAP document without Rational_Function_Model/Global_RFM/Inverse_Model"
                        .into(),
                ))
            }
        },
    };
    let validity = find(root, "RFM_Validity").ok_or_else(|| CameraError::MissingField {
        field: "RFM_Validity".into(),
    })?;
    let coeffs = |prefix: &str| -> Result<[f64; 20], CameraError> {
        let mut out = [0.0; 20];
        for (i, c) in out.iter_mut().enumerate() {
            let field = format!("{prefix}_{}", i + 1);
            *c = parse_scalar(&field, required_text(model, &field)?)?;
        }
        Ok(out)
    };
    let scalar = |name: &str| required_text(validity, name).and_then(|t| parse_scalar(name, t));
    let shift = if one_based { 1.0 } else { 0.0 };
    let rpc = Rpc {
        line_num: coeffs("LINE_NUM_COEFF")?,
        line_den: coeffs("LINE_DEN_COEFF")?,
        samp_num: coeffs("SAMP_NUM_COEFF")?,
        samp_den: coeffs("SAMP_DEN_COEFF")?,
        line_off: scalar("LINE_OFF")? - shift,
        line_scale: scalar("LINE_SCALE")?,
        samp_off: scalar("SAMP_OFF")? - shift,
        samp_scale: scalar("SAMP_SCALE")?,
        lat_off: scalar("LAT_OFF")?,
        lat_scale: scalar("LAT_SCALE")?,
        lon_off: scalar("LONG_OFF")?,
        lon_scale: scalar("LONG_SCALE")?,
        height_off: scalar("HEIGHT_OFF")?,
        height_scale: scalar("HEIGHT_SCALE")?,
    };
    let size = |name: &str| find_text(root, name).and_then(|t| t.parse::<usize>().ok());
    // In an RPC_*.XML the raster size is the last row/col of the direct model's domain.
    let width = size("NCOLS").or_else(|| size("LAST_COL"));
    let height = size("NROWS").or_else(|| size("LAST_ROW"));
    Ok((rpc, width, height))
}

/// Maxar/DigitalGlobe `RPB/IMAGE`: `LINEOFFSET` …, `LINENUMCOEFList/LINENUMCOEF` (20
/// numbers); `SPECID` RPC00A coefficients are remapped to RPC00B order.
fn digitalglobe_rpc(image: roxmltree::Node) -> Result<Rpc, CameraError> {
    let rpc00a = find_text(image, "SPECID").is_some_and(|s| s.eq_ignore_ascii_case("RPC00A"));
    let coeffs = |name: &str| -> Result<[f64; 20], CameraError> {
        let c = parse_coefficients(name, required_text(image, name)?)?;
        Ok(if rpc00a { rpc00a_to_b(&c) } else { c })
    };
    let scalar = |name: &str| required_text(image, name).and_then(|t| parse_scalar(name, t));
    Ok(Rpc {
        line_num: coeffs("LINENUMCOEF")?,
        line_den: coeffs("LINEDENCOEF")?,
        samp_num: coeffs("SAMPNUMCOEF")?,
        samp_den: coeffs("SAMPDENCOEF")?,
        line_off: scalar("LINEOFFSET")?,
        line_scale: scalar("LINESCALE")?,
        samp_off: scalar("SAMPOFFSET")?,
        samp_scale: scalar("SAMPSCALE")?,
        lat_off: scalar("LATOFFSET")?,
        lat_scale: scalar("LATSCALE")?,
        lon_off: scalar("LONGOFFSET")?,
        lon_scale: scalar("LONGSCALE")?,
        height_off: scalar("HEIGHTOFFSET")?,
        height_scale: scalar("HEIGHTSCALE")?,
    })
}

#[cfg(feature = "gis")]
fn read_gdal(path: &Path) -> Result<CameraFile, CameraError> {
    use gdal::Metadata;
    let dataset = crate::gis::open_raster(path).map_err(|message| crate::gis::GisError::Open {
        path: path.display().to_string(),
        message,
    })?;
    let domain = |name: &str| -> Vec<(String, String)> {
        dataset
            .metadata_domain(name)
            .unwrap_or_default()
            .iter()
            .filter_map(|item| item.split_once('='))
            .map(|(k, v)| (k.to_string(), v.to_string()))
            .collect()
    };
    let items = domain("RPC");
    if items.is_empty() {
        return Err(CameraError::NoRpc(
            "GDAL finds no RPC metadata in this raster (no RPC tag, RPC00B TRE, .RPB or _RPC.TXT sidecar)"
                .into(),
        ));
    }
    let rpc = Rpc::from_gdal_metadata(&items)?;
    let (width, height) = dataset.raster_size();
    let imd = domain("IMD");
    let mut acquisition =
        Acquisition::from_imd_pairs(imd.iter().map(|(k, v)| (k.as_str(), v.as_str())));
    let default = domain("");
    acquisition = acquisition.or(Acquisition::from_tiff_items(
        default.iter().map(|(k, v)| (k.as_str(), v.as_str())),
    ));
    if let Some(imd_file) = sidecar_with_extension(path, "IMD") {
        if let Ok(text) = std::fs::read_to_string(&imd_file) {
            acquisition = acquisition.or(Acquisition::from_imd_text(&text));
        }
    }
    Ok(CameraFile {
        path: path.to_path_buf(),
        rpc,
        width_px: Some(width),
        height_px: Some(height),
        acquisition,
    })
}

#[cfg(not(feature = "gis"))]
fn read_gdal(_path: &Path) -> Result<CameraFile, CameraError> {
    Err(CameraError::UnknownFormat(
        "not XML, and this build has no GDAL support (feature `gis`) to read rasters".into(),
    ))
}

#[cfg(feature = "gis")]
fn sidecar_with_extension(path: &Path, ext: &str) -> Option<PathBuf> {
    [ext.to_ascii_uppercase(), ext.to_ascii_lowercase()]
        .iter()
        .map(|e| path.with_extension(e))
        .find(|p| p.is_file())
}

/// The two text sidecar formats GDAL reads beside an image.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SidecarKind {
    /// DigitalGlobe `IMAGE.RPB`: `lineOffset = 123.5;`, `lineNumCoef = ( a, b, … );`.
    Rpb,
    /// `IMAGE_RPC.TXT` (Ikonos/GeoEye convention): `LINE_OFF: +000123.50 pixels`,
    /// `LINE_NUM_COEFF_1: …`.
    RpcTxt,
}

fn sidecar_kind(path: &Path) -> Option<SidecarKind> {
    let name = path.file_name()?.to_str()?.to_ascii_uppercase();
    if name.ends_with(".RPB") {
        Some(SidecarKind::Rpb)
    } else if name.ends_with("_RPC.TXT") {
        Some(SidecarKind::RpcTxt)
    } else {
        None
    }
}

const RPB_KEYS: [(&str, &str); 14] = [
    ("lineOffset", "LINE_OFF"),
    ("sampOffset", "SAMP_OFF"),
    ("latOffset", "LAT_OFF"),
    ("longOffset", "LONG_OFF"),
    ("heightOffset", "HEIGHT_OFF"),
    ("lineScale", "LINE_SCALE"),
    ("sampScale", "SAMP_SCALE"),
    ("latScale", "LAT_SCALE"),
    ("longScale", "LONG_SCALE"),
    ("heightScale", "HEIGHT_SCALE"),
    ("lineNumCoef", "LINE_NUM_COEFF"),
    ("lineDenCoef", "LINE_DEN_COEFF"),
    ("sampNumCoef", "SAMP_NUM_COEFF"),
    ("sampDenCoef", "SAMP_DEN_COEFF"),
];

/// Parses an `.RPB` or `_RPC.TXT` sidecar's text.
pub fn parse_sidecar(kind: SidecarKind, text: &str) -> Result<Rpc, CameraError> {
    let items: Vec<(String, String)> = match kind {
        SidecarKind::Rpb => {
            // statements end with ';' and lists span lines inside parentheses
            let mut items = Vec::new();
            for statement in text.split(';') {
                let Some((key, value)) = statement.split_once('=') else {
                    continue;
                };
                let key = key.split_whitespace().last().unwrap_or("");
                if let Some((_, gdal_key)) =
                    RPB_KEYS.iter().find(|(k, _)| k.eq_ignore_ascii_case(key))
                {
                    let value = value.replace(['(', ')'], " ");
                    items.push(((*gdal_key).to_string(), value.trim().to_string()));
                }
            }
            items
        }
        SidecarKind::RpcTxt => {
            let mut scalars = Vec::new();
            let mut lists: [Vec<String>; 4] = Default::default();
            let list_keys = [
                "LINE_NUM_COEFF",
                "LINE_DEN_COEFF",
                "SAMP_NUM_COEFF",
                "SAMP_DEN_COEFF",
            ];
            for line in text.lines() {
                let Some((key, value)) = line.split_once(':') else {
                    continue;
                };
                let key = key.trim().to_ascii_uppercase();
                let value = value.split_whitespace().next().unwrap_or("").to_string();
                if let Some((i, _)) = list_keys
                    .iter()
                    .enumerate()
                    .find(|(_, k)| key.starts_with(&format!("{k}_")))
                {
                    lists[i].push(value);
                } else {
                    scalars.push((key, value));
                }
            }
            for (key, values) in list_keys.iter().zip(lists) {
                if !values.is_empty() {
                    scalars.push(((*key).to_string(), values.join(" ")));
                }
            }
            scalars
        }
    };
    Rpc::from_gdal_metadata(&items)
}

/// The camera as a DigitalGlobe `.RPB` sidecar (GDAL reads `IMAGE.RPB` beside `IMAGE.tif`).
pub fn to_rpb_text(rpc: &Rpc) -> String {
    let list = |c: &[f64; 20]| {
        let items: Vec<String> = c.iter().map(|v| format!("\t\t\t{v:e}")).collect();
        format!("(\n{})", items.join(",\n"))
    };
    format!(
        "satId = \"UNKNOWN\";\nbandId = \"P\";\nSpecId = \"RPC00B\";\nBEGIN_GROUP = IMAGE\n\
         \terrBias = -1;\n\terrRand = -1;\n\
         \tlineOffset = {};\n\tsampOffset = {};\n\tlatOffset = {};\n\tlongOffset = {};\n\theightOffset = {};\n\
         \tlineScale = {};\n\tsampScale = {};\n\tlatScale = {};\n\tlongScale = {};\n\theightScale = {};\n\
         \tlineNumCoef = {};\n\tlineDenCoef = {};\n\tsampNumCoef = {};\n\tsampDenCoef = {};\n\
         END_GROUP = IMAGE\nEND;\n",
        rpc.line_off,
        rpc.samp_off,
        rpc.lat_off,
        rpc.lon_off,
        rpc.height_off,
        rpc.line_scale,
        rpc.samp_scale,
        rpc.lat_scale,
        rpc.lon_scale,
        rpc.height_scale,
        list(&rpc.line_num),
        list(&rpc.line_den),
        list(&rpc.samp_num),
        list(&rpc.samp_den),
    )
}

/// The camera as an `_RPC.TXT` sidecar (GDAL reads `IMAGE_RPC.TXT` beside `IMAGE.tif`).
pub fn to_rpc_txt(rpc: &Rpc) -> String {
    let mut out = String::new();
    for (key, value) in rpc.to_gdal_metadata() {
        if key.ends_with("_COEFF") {
            for (i, v) in value.split_whitespace().enumerate() {
                out += &format!("{key}_{}: {v}\n", i + 1);
            }
        } else {
            out += &format!("{key}: {value}\n");
        }
    }
    out
}
