//! STAC input for images layers: an ItemCollection (GeoJSON FeatureCollection of Items), a
//! single Item, or a Catalog/Collection whose `item` links point at Item files. Each Item
//! names one image through its assets; `datetime`, `platform`, `view:sun_azimuth`,
//! `view:sun_elevation`, `view:azimuth` and `view:incidence_angle` are read when present.

use std::path::{Path, PathBuf};

use engine::camera::Acquisition;
use serde_json::Value;

/// One image named by a STAC Item.
#[derive(Debug, Clone, PartialEq)]
pub struct StacImage {
    pub id: String,
    pub image: PathBuf,
    pub acquisition: Acquisition,
}

/// The images of a STAC document, in document order. Errors name the file and the problem.
pub fn read_items(path: &Path) -> Result<Vec<StacImage>, String> {
    let mut out = Vec::new();
    collect(path, &mut out, 0)?;
    if out.is_empty() {
        return Err(format!(
            "{}: no STAC items with an image asset",
            path.display()
        ));
    }
    Ok(out)
}

fn read_json(path: &Path) -> Result<Value, String> {
    let text =
        std::fs::read_to_string(path).map_err(|e| format!("reading {}: {e}", path.display()))?;
    serde_json::from_str(&text).map_err(|e| format!("{}: not JSON: {e}", path.display()))
}

fn collect(path: &Path, out: &mut Vec<StacImage>, depth: usize) -> Result<(), String> {
    if depth > 4 {
        return Err(format!("{}: STAC links nest too deep", path.display()));
    }
    let doc = read_json(path)?;
    let base = path.parent().unwrap_or(Path::new("."));
    match doc.get("type").and_then(Value::as_str) {
        Some("FeatureCollection") => {
            let features = doc
                .get("features")
                .and_then(Value::as_array)
                .ok_or_else(|| format!("{}: FeatureCollection without features", path.display()))?;
            for (k, item) in features.iter().enumerate() {
                out.push(
                    item_image(item, base)
                        .map_err(|e| format!("{}: feature {k}: {e}", path.display()))?,
                );
            }
        }
        Some("Feature") => {
            out.push(item_image(&doc, base).map_err(|e| format!("{}: {e}", path.display()))?)
        }
        Some("Catalog") | Some("Collection") => {
            let links = doc.get("links").and_then(Value::as_array);
            for link in links.into_iter().flatten() {
                let rel = link.get("rel").and_then(Value::as_str).unwrap_or_default();
                if rel == "item" || rel == "child" {
                    let href = link
                        .get("href")
                        .and_then(Value::as_str)
                        .ok_or_else(|| format!("{}: a link without href", path.display()))?;
                    let target = local_path(href, base)
                        .map_err(|e| format!("{}: link {href}: {e}", path.display()))?;
                    collect(&target, out, depth + 1)?;
                }
            }
        }
        other => {
            return Err(format!(
                "{}: not a STAC ItemCollection, Item or Catalog (type {other:?})",
                path.display()
            ))
        }
    }
    Ok(())
}

/// A local file for an href: relative to the document, or `file://`; remote URLs are refused.
fn local_path(href: &str, base: &Path) -> Result<PathBuf, String> {
    if href.starts_with("http://") || href.starts_with("https://") || href.starts_with("s3://") {
        return Err("remote assets are not supported: download the images first".into());
    }
    let href = href.strip_prefix("file://").unwrap_or(href);
    let p = Path::new(href);
    Ok(if p.is_absolute() {
        p.to_path_buf()
    } else {
        base.join(p)
    })
}

/// The Item's image asset: the one with role `data`, else the key `image`, `data`,
/// `visual` or `pan`, else the first GeoTIFF.
fn image_asset(assets: &serde_json::Map<String, Value>) -> Option<&str> {
    fn href(v: &Value) -> Option<&str> {
        v.get("href").and_then(Value::as_str)
    }
    let with_role = assets.values().find(|a| {
        a.get("roles")
            .and_then(Value::as_array)
            .is_some_and(|roles| roles.iter().any(|r| r == "data"))
    });
    if let Some(h) = with_role.and_then(href) {
        return Some(h);
    }
    for key in ["image", "data", "visual", "pan"] {
        if let Some(h) = assets.get(key).and_then(href) {
            return Some(h);
        }
    }
    assets.values().filter_map(href).find(|h| {
        let l = h.to_ascii_lowercase();
        l.ends_with(".tif") || l.ends_with(".tiff")
    })
}

fn item_image(item: &Value, base: &Path) -> Result<StacImage, String> {
    let id = item
        .get("id")
        .and_then(Value::as_str)
        .unwrap_or("(no id)")
        .to_string();
    let assets = item
        .get("assets")
        .and_then(Value::as_object)
        .ok_or_else(|| format!("item '{id}' has no assets"))?;
    let href = image_asset(assets).ok_or_else(|| format!("item '{id}' has no image asset"))?;
    let image = local_path(href, base).map_err(|e| format!("item '{id}': {e}"))?;
    let props = item.get("properties").cloned().unwrap_or(Value::Null);
    let number = |key: &str| props.get(key).and_then(Value::as_f64);
    let acquisition = Acquisition {
        satellite: props
            .get("platform")
            .and_then(Value::as_str)
            .map(String::from),
        datetime: props
            .get("datetime")
            .and_then(Value::as_str)
            .map(String::from),
        satellite_azimuth_deg: number("view:azimuth"),
        satellite_elevation_deg: number("view:incidence_angle").map(|i| 90.0 - i),
        sun_azimuth_deg: number("view:sun_azimuth"),
        sun_elevation_deg: number("view:sun_elevation"),
    };
    Ok(StacImage {
        id,
        image,
        acquisition,
    })
}

/// Fields the STAC item gives replace those read from the file.
pub fn override_acquisition(file: &mut Acquisition, given: &Acquisition) {
    let pick = |a: &mut Option<f64>, b: Option<f64>| {
        if b.is_some() {
            *a = b;
        }
    };
    if given.satellite.is_some() {
        file.satellite.clone_from(&given.satellite);
    }
    if given.datetime.is_some() {
        file.datetime.clone_from(&given.datetime);
    }
    pick(&mut file.satellite_azimuth_deg, given.satellite_azimuth_deg);
    pick(
        &mut file.satellite_elevation_deg,
        given.satellite_elevation_deg,
    );
    pick(&mut file.sun_azimuth_deg, given.sun_azimuth_deg);
    pick(&mut file.sun_elevation_deg, given.sun_elevation_deg);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn item_collections_and_catalogs_name_their_images_and_angles() {
        let dir = tempfile::tempdir().unwrap();
        let collection = serde_json::json!({
            "type": "FeatureCollection",
            "features": [
                {"type": "Feature", "id": "a", "properties": {
                    "datetime": "2024-01-02T03:04:05Z", "platform": "sim-1",
                    "view:sun_azimuth": 120.5, "view:sun_elevation": 55.0,
                    "view:incidence_angle": 20.0, "view:azimuth": 10.0},
                 "assets": {"thumbnail": {"href": "a.png"},
                            "pan": {"href": "views/a.tif", "roles": ["data"]}}},
                {"type": "Feature", "id": "b", "properties": {"datetime": null},
                 "assets": {"image": {"href": "file:///abs/b.tif"}}}
            ]
        });
        let path = dir.path().join("items.json");
        std::fs::write(&path, collection.to_string()).unwrap();
        let items = read_items(&path).unwrap();
        assert_eq!(items.len(), 2);
        assert_eq!(items[0].image, dir.path().join("views/a.tif"));
        let a = &items[0].acquisition;
        assert_eq!(a.datetime.as_deref(), Some("2024-01-02T03:04:05Z"));
        assert_eq!(a.satellite.as_deref(), Some("sim-1"));
        assert_eq!(a.sun_azimuth_deg, Some(120.5));
        assert_eq!(a.satellite_elevation_deg, Some(70.0));
        assert_eq!(items[1].image, PathBuf::from("/abs/b.tif"));
        assert!(items[1].acquisition.is_empty());

        // A catalog linking to one item file.
        let item = dir.path().join("c.json");
        std::fs::write(
            &item,
            r#"{"type":"Feature","id":"c","properties":{},"assets":{"x":{"href":"c.TIF"}}}"#,
        )
        .unwrap();
        let catalog = dir.path().join("catalog.json");
        std::fs::write(
            &catalog,
            r#"{"type":"Catalog","links":[{"rel":"self","href":"catalog.json"},{"rel":"item","href":"./c.json"}]}"#,
        )
        .unwrap();
        let items = read_items(&catalog).unwrap();
        assert_eq!(items[0].image, dir.path().join("./c.TIF"));

        // The file's own metadata stays where the item is silent.
        let mut file = Acquisition {
            datetime: Some("file time".into()),
            sun_elevation_deg: Some(40.0),
            ..Default::default()
        };
        override_acquisition(&mut file, &items[0].acquisition);
        assert_eq!(file.datetime.as_deref(), Some("file time"));
        assert_eq!(file.sun_elevation_deg, Some(40.0));
    }

    #[test]
    fn bad_stac_documents_are_named() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("x.json");
        std::fs::write(&path, "{not json").unwrap();
        assert!(read_items(&path).unwrap_err().contains("not JSON"));
        std::fs::write(&path, r#"{"type":"Polygon"}"#).unwrap();
        assert!(read_items(&path).unwrap_err().contains("not a STAC"));
        std::fs::write(
            &path,
            r#"{"type":"Feature","id":"r","assets":{"image":{"href":"https://example.org/r.tif"}}}"#,
        )
        .unwrap();
        let e = read_items(&path).unwrap_err();
        assert!(e.contains("remote") && e.contains("'r'"), "{e}");
        std::fs::write(&path, r#"{"type":"FeatureCollection","features":[]}"#).unwrap();
        assert!(read_items(&path).unwrap_err().contains("no STAC items"));
    }
}
