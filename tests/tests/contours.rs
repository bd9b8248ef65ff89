//! `GET /layers/{layer}/contours` against GDAL: `gdal_contour` draws the same levels
//! through the same tiles, and OGR opens the answer straight from its URL.

use std::collections::HashMap;
use std::process::Command;

use dsmtiles_tests::gdal::{cs2cs_egm96_heights, gdalinfo_json, geotransform, run};
use dsmtiles_tests::{
    http_get, qgis_render_tiles, qgis_script, serve_small_city, tiles_vrt, ServerProcess,
};
use serde_json::Value;

fn contours(server: &ServerProcess, query: &str) -> dsmtiles_tests::HttpResponse {
    http_get(&server.url(&format!("/layers/demo/contours?{query}")))
}

fn lonlat_to_mercator(lon: f64, lat: f64) -> (f64, f64) {
    let x = lon.to_radians() * 6_378_137.0;
    let y = (std::f64::consts::FRAC_PI_4 + lat.to_radians() / 2.0)
        .tan()
        .ln()
        * 6_378_137.0;
    (x, y)
}

/// Every vertex of every line, with its level.
fn vertices(collection: &Value) -> Vec<(f64, [f64; 2])> {
    collection["features"]
        .as_array()
        .unwrap()
        .iter()
        .flat_map(|f| {
            let level = f["properties"]["elev_m"]
                .as_f64()
                .or_else(|| f["properties"]["elev"].as_f64())
                .unwrap();
            f["geometry"]["coordinates"]
                .as_array()
                .unwrap()
                .iter()
                .map(move |p| (level, [p[0].as_f64().unwrap(), p[1].as_f64().unwrap()]))
        })
        .collect()
}

/// Vertices of one level, hashed on a 0.1 px grid, to find each other's nearest.
struct VertexIndex(HashMap<(i64, i64, i64), Vec<[f64; 2]>>);

impl VertexIndex {
    fn new(points: &[(f64, [f64; 2])]) -> Self {
        let mut map: HashMap<(i64, i64, i64), Vec<[f64; 2]>> = HashMap::new();
        for &(level, p) in points {
            map.entry(key(level, p)).or_default().push(p);
        }
        Self(map)
    }

    fn has_within(&self, level: f64, p: [f64; 2], tolerance_px: f64) -> bool {
        let (l, kx, ky) = key(level, p);
        (-1..=1).any(|dx| {
            (-1..=1).any(|dy| {
                self.0.get(&(l, kx + dx, ky + dy)).is_some_and(|ps| {
                    ps.iter()
                        .any(|q| (q[0] - p[0]).hypot(q[1] - p[1]) <= tolerance_px)
                })
            })
        })
    }
}

fn key(level: f64, p: [f64; 2]) -> (i64, i64, i64) {
    (
        (level * 1000.0).round() as i64,
        (p[0] * 10.0).floor() as i64,
        (p[1] * 10.0).floor() as i64,
    )
}

/// A vertex and its line's level.
type LevelVertex = (f64, [f64; 2]);

/// Asserts that at most 0.1 % of the checked vertices of each side (`a_checked`,
/// `b_checked`) lack a vertex of the same level within `tolerance_px` among all the other
/// side's vertices (`a_all`, `b_all`: partners near the checked area's limits count too).
fn assert_vertices_match(
    [a_name, b_name]: [&str; 2],
    (a_checked, a_all): (&[LevelVertex], &[LevelVertex]),
    (b_checked, b_all): (&[LevelVertex], &[LevelVertex]),
    tolerance_px: f64,
) {
    let unmatched = |checked: &[LevelVertex], others: &[LevelVertex]| {
        let index = VertexIndex::new(others);
        checked
            .iter()
            .filter(|(l, p)| !index.has_within(*l, *p, tolerance_px))
            .count()
    };
    let (a_unmatched, b_unmatched) = (unmatched(a_checked, b_all), unmatched(b_checked, a_all));
    let summary = format!(
        "{a_unmatched} of {a_name} {} vertices and {b_unmatched} of {b_name} {} unmatched",
        a_checked.len(),
        b_checked.len()
    );
    eprintln!("{summary}");
    assert!(
        a_unmatched * 1000 <= a_checked.len() && b_unmatched * 1000 <= b_checked.len(),
        "{summary}"
    );
}

#[test]
fn contours_are_gdal_contours_of_the_same_tiles_and_ogr_reads_them_from_the_url() {
    let server = serve_small_city(&[]);
    let [w, s, e, n] = server.layer_bounds("demo");
    // A box inside the layer, off the tile grid.
    let (dw, dh) = (e - w, n - s);
    let bbox = [w + 0.13 * dw, s + 0.17 * dh, e - 0.11 * dw, n - 0.19 * dh];
    let bbox_text = bbox.map(|v| v.to_string()).join(",");
    let query = format!("bbox={bbox_text}&interval_m=2.5&offset_m=0.3");
    let response = contours(&server, &query);
    assert_eq!(response.status, 200, "{}", response.text());
    assert_eq!(
        response.header("content-type"),
        Some("application/geo+json")
    );
    let ours = response.json();
    assert_eq!(ours["type"], "FeatureCollection");
    assert_eq!(ours["interval_m"], 2.5);
    let z = ours["zoom"].as_u64().unwrap() as u32;
    let features = ours["features"].as_array().unwrap();
    assert!(features.len() > 20, "{} lines", features.len());
    for f in features {
        let level = f["properties"]["elev_m"].as_f64().unwrap();
        let k = (level - 0.3) / 2.5;
        assert!((k - k.round()).abs() < 1e-6, "level {level}");
        assert_eq!(f["geometry"]["type"], "LineString");
        let positions = f["geometry"]["coordinates"].as_array().unwrap();
        assert!(positions.len() >= 2);
        assert!(
            positions.windows(2).all(|p| p[0] != p[1]),
            "a line repeats a position: {f}"
        );
    }

    // GDAL's lines through the same tiles, in the VRT's pixel coordinates.
    let dir = tempfile::tempdir().unwrap();
    let vrt = tiles_vrt(&server, "demo", z, bbox, dir.path());
    let gt = geotransform(&gdalinfo_json(&vrt));
    let to_px = |x_m: f64, y_m: f64| [(x_m - gt[0]) / gt[1], (y_m - gt[3]) / gt[5]];
    let gdal_lines = dir.path().join("gdal.geojson");
    run(Command::new("gdal_contour")
        .args([
            "-q", "-a", "elev", "-i", "2.5", "-off", "0.3", "-f", "GeoJSON",
        ])
        .arg(&vrt)
        .arg(&gdal_lines));
    let theirs: Value =
        serde_json::from_str(&std::fs::read_to_string(&gdal_lines).unwrap()).unwrap();
    let theirs: Vec<(f64, [f64; 2])> = vertices(&theirs)
        .into_iter()
        .map(|(l, p)| (l, to_px(p[0], p[1])))
        .collect();
    let ours_px: Vec<(f64, [f64; 2])> = vertices(&ours)
        .into_iter()
        .map(|(l, p)| {
            let (x, y) = lonlat_to_mercator(p[0], p[1]);
            (l, to_px(x, y))
        })
        .collect();

    // Compared away from the box's edges, where only ours stop.
    let (bx0, by0) = lonlat_to_mercator(bbox[0], bbox[3]);
    let (bx1, by1) = lonlat_to_mercator(bbox[2], bbox[1]);
    let ([x0, y0], [x1, y1]) = (to_px(bx0, by0), to_px(bx1, by1));
    let inside =
        |p: &[f64; 2]| p[0] > x0 + 1.5 && p[0] < x1 - 1.5 && p[1] > y0 + 1.5 && p[1] < y1 - 1.5;
    let (ours_in, theirs_in): (Vec<_>, Vec<_>) = (
        ours_px.iter().filter(|v| inside(&v.1)).copied().collect(),
        theirs.iter().filter(|v| inside(&v.1)).copied().collect(),
    );
    assert!(ours_in.len() > 2000, "{} vertices", ours_in.len());
    // 7 decimals of a degree are about 1 cm, 0.04 px at these zooms.
    let tolerance_px = 0.05;
    // Vertices are where the levels cross the sides between cell centres: the same
    // points, whichever way a saddle is joined.
    assert_vertices_match(
        ["our", "GDAL's"],
        (&ours_in, &ours_px),
        (&theirs_in, &theirs),
        tolerance_px,
    );

    // OGR opens the URL itself, with the height as a real field.
    let info = run(Command::new("ogrinfo")
        .args(["-ro", "-so", "-al"])
        .arg(server.url(&format!("/layers/demo/contours?{query}"))));
    assert!(
        info.contains(&format!("Feature Count: {}", features.len())),
        "{info}"
    );
    assert!(info.contains("elev_m: Real"), "{info}");

    // Above the geoid, the default levels: the lowest line lowered by about the undulation.
    let egm = contours(
        &server,
        &format!("bbox={bbox_text}&interval_m=1&heights=egm96"),
    )
    .json();
    let ell = contours(&server, &format!("bbox={bbox_text}&interval_m=1")).json();
    let lowest = |c: &Value| {
        vertices(c)
            .iter()
            .map(|v| v.0)
            .fold(f64::INFINITY, f64::min)
    };
    let (lon, lat) = server.layer_centre("demo");
    let undulation = 100.0 - cs2cs_egm96_heights(&[(lon, lat, 100.0)])[0];
    assert_eq!(egm["heights"], "egm96");
    assert!(
        (lowest(&ell) - lowest(&egm) - undulation).abs() <= 1.0,
        "lowest lines {} / {} m, N = {undulation} m",
        lowest(&ell),
        lowest(&egm)
    );
}

#[test]
fn bad_queries_get_problems_that_name_them_and_a_box_elsewhere_gets_no_lines() {
    let server = serve_small_city(&[]);
    let [w, s, e, n] = server.layer_bounds("demo");
    let inside = format!("{w},{s},{e},{n}");
    let cases = [
        ("bbox=1,2,3".to_string(), 400, "has 3 numbers"),
        ("bbox=a,b,c,d".to_string(), 400, "is not four numbers"),
        (format!("bbox={e},{s},{w},{n}"), 422, "bbox:"),
        (format!("bbox={w},-89,{e},{n}"), 422, "bbox:"),
        ("interval_m=5".to_string(), 400, "bbox"),
        (
            format!("bbox={inside}&interval_m=0"),
            422,
            "interval_m must be positive",
        ),
        (
            format!("bbox={inside}&interval_m=0.001"),
            413,
            "over the limit of 1000",
        ),
        (
            format!("bbox={inside}&zoom=30"),
            422,
            "outside the layer's zooms",
        ),
        (format!("bbox={inside}&offset_m=inf"), 422, "offset_m"),
        (format!("bbox={inside}&offset_m=x"), 400, "offset_m"),
    ];
    for (query, status, says) in cases {
        let r = contours(&server, &query);
        assert_eq!(r.status, status, "{query}: {}", r.text());
        assert!(r.text().contains(says), "{query}: {}", r.text());
        assert_eq!(
            r.header("content-type"),
            Some("application/problem+json"),
            "{query}"
        );
    }
    let (lon, lat) = server.layer_centre("demo");
    let (x, y) = dsmtiles_tests::gdal::tile_of(lon, lat, 19);
    let tile_cases = [
        (
            format!("19/{x}/{y}.contours.mvt?interval_m=0"),
            422,
            "interval_m must be positive",
        ),
        (
            format!("19/{x}/{y}.contours.mvt?interval_m=0.00001"),
            413,
            "over the limit of 1000",
        ),
        (
            format!("19/{x}/{y}.contours.mvt?interval_m=x"),
            400,
            "interval_m",
        ),
        (format!("19/{x}/a.contours.mvt"), 400, "tile y 'a'"),
        (
            format!("19/{x}/{}.contours.mvt", 1u64 << 20),
            404,
            "out of range",
        ),
    ];
    for (path, status, says) in tile_cases {
        let r = http_get(&server.url(&format!("/layers/demo/tiles/{path}")));
        assert_eq!(r.status, status, "{path}: {}", r.text());
        assert!(r.text().contains(says), "{path}: {}", r.text());
    }
    let far = http_get(&server.url("/layers/demo/tiles/19/0/0.contours.mvt"));
    assert_eq!(far.status, 204);
    let far = http_get(&server.url("/layers/demo/tiles/19/0/0.contours.mvt?empty=tile"));
    assert_eq!(
        (far.status, far.body.len()),
        (200, 0),
        "an empty vector tile"
    );
    let unknown = http_get(&server.url(&format!("/layers/nope/contours?bbox={inside}")));
    assert_eq!(unknown.status, 404);

    let elsewhere = contours(&server, "bbox=10,10,10.01,10.01");
    assert_eq!(elsewhere.status, 200, "{}", elsewhere.text());
    let empty = elsewhere.json();
    assert_eq!(empty["features"].as_array().unwrap().len(), 0);
    assert!(empty["zoom"].is_null(), "{empty}");
}

#[test]
fn qgis_opens_the_contours_url_as_a_vector_layer() {
    let server = serve_small_city(&[]);
    let [w, s, e, n] = server.layer_bounds("demo");
    let url = server.url(&format!(
        "/layers/demo/contours?bbox={w},{s},{e},{n}&interval_m=5"
    ));
    let ours = http_get(&url).json();
    let layer = qgis_script("open_vector.py", &[&url]);
    eprintln!("QGIS opened {url}: {}", {
        let mut l = layer.clone();
        l["values"] = Value::Null;
        l
    });
    assert_eq!(layer["valid"], true, "{layer}");
    assert_eq!(layer["crs"], "EPSG:4326");
    assert_eq!(layer["geometry_type"], "LineString");
    assert_eq!(layer["fields"]["elev_m"], "Real", "{layer}");
    let levels: Vec<f64> = ours["features"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| f["properties"]["elev_m"].as_f64().unwrap())
        .collect();
    assert_eq!(layer["features"].as_u64().unwrap() as usize, levels.len());
    let read: Vec<f64> = layer["values"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    assert_eq!(read, levels);
    // The lines lie inside the layer.
    let extent: Vec<f64> = layer["extent"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    assert!(
        extent[0] >= w && extent[1] >= s && extent[2] <= e && extent[3] <= n,
        "{extent:?} in {:?}",
        [w, s, e, n]
    );
}

/// Vertices of a Mapbox Vector Tile as GDAL's MVT driver reads it (EPSG:3857 m), with each
/// feature's `elev_m` and `index`.
fn mvt_vertices(tile_path: &std::path::Path) -> Vec<(f64, bool, [f64; 2])> {
    let geojson = tile_path.with_extension("geojson");
    run(Command::new("ogr2ogr")
        .args(["-f", "GeoJSON", "-oo", "CLIP=NO"])
        .arg(&geojson)
        .arg(tile_path));
    let doc: Value = serde_json::from_str(&std::fs::read_to_string(&geojson).unwrap()).unwrap();
    let mut out = Vec::new();
    for f in doc["features"].as_array().unwrap() {
        let level = f["properties"]["elev_m"].as_f64().unwrap();
        let index = f["properties"]["index"].as_bool().unwrap();
        let g = &f["geometry"];
        let lines: Vec<&Value> = match g["type"].as_str().unwrap() {
            "LineString" => vec![&g["coordinates"]],
            "MultiLineString" => g["coordinates"].as_array().unwrap().iter().collect(),
            other => panic!("a {other} in a contour tile"),
        };
        for line in lines {
            for p in line.as_array().unwrap() {
                out.push((
                    level,
                    index,
                    [p[0].as_f64().unwrap(), p[1].as_f64().unwrap()],
                ));
            }
        }
    }
    out
}

#[test]
fn contour_tiles_hold_the_areas_lines_and_join_their_neighbours() {
    let server = serve_small_city(&[]);
    let tilejson =
        http_get(&server.url("/layers/demo/tilejson.json?format=contours&interval_m=2.5")).json();
    assert_eq!(tilejson["vector_layers"][0]["id"], "contours", "{tilejson}");
    let template = tilejson["tiles"][0].as_str().unwrap();
    assert!(
        template.ends_with("{y}.contours.mvt?interval_m=2.5"),
        "{template}"
    );
    let z = tilejson["maxzoom"].as_u64().unwrap() as u32;
    // A 2 × 2 block of tiles around the layer's centre, all inside the layer.
    let (lon, lat) = server.layer_centre("demo");
    let (cx, cy) = dsmtiles_tests::gdal::tile_of(lon, lat, z);
    let dir = tempfile::tempdir().unwrap();
    let mut ours = Vec::new();
    for (x, y) in [(cx, cy), (cx + 1, cy), (cx, cy + 1), (cx + 1, cy + 1)] {
        let url = template
            .replace("{z}", &z.to_string())
            .replace("{x}", &x.to_string())
            .replace("{y}", &y.to_string())
            .replace("localhost", "127.0.0.1");
        let r = http_get(&url);
        assert_eq!(r.status, 200, "{url}: {}", r.text());
        assert_eq!(
            r.header("content-type"),
            Some("application/vnd.mapbox-vector-tile")
        );
        // GDAL georeferences a tile from its z/x/y path.
        let path = dir.path().join(format!("{z}/{x}/{y}.pbf"));
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        std::fs::write(&path, &r.body).unwrap();
        ours.extend(mvt_vertices(&path));
    }
    for &(level, index, _) in &ours {
        let k = level / 2.5;
        assert!((k - k.round()).abs() < 1e-9, "level {level}");
        assert_eq!(
            index,
            (k.round() as i64).rem_euclid(5) == 0,
            "level {level}"
        );
    }

    // In the block's pixels (of zoom z), against GET /contours over the same block.
    let world_px = 256.0 * 2f64.powi(z as i32);
    let m_per_px = 2.0 * dsmtiles_tests::gdal::ORIGIN_SHIFT_M / world_px;
    let to_px = |x_m: f64, y_m: f64| {
        [
            (x_m + dsmtiles_tests::gdal::ORIGIN_SHIFT_M) / m_per_px - 256.0 * cx as f64,
            (dsmtiles_tests::gdal::ORIGIN_SHIFT_M - y_m) / m_per_px - 256.0 * cy as f64,
        ]
    };
    let tile_px: Vec<(f64, [f64; 2])> = ours
        .iter()
        .map(|&(l, _, p)| (l, to_px(p[0], p[1])))
        .collect();
    let lonlat = |px: f64, py: f64| {
        let x_m = (px + 256.0 * cx as f64) * m_per_px - dsmtiles_tests::gdal::ORIGIN_SHIFT_M;
        let y_m = dsmtiles_tests::gdal::ORIGIN_SHIFT_M - (py + 256.0 * cy as f64) * m_per_px;
        let lat =
            (2.0 * (y_m / 6_378_137.0).exp().atan() - std::f64::consts::FRAC_PI_2).to_degrees();
        ((x_m / 6_378_137.0).to_degrees(), lat)
    };
    let ((w, n), (e, s)) = (lonlat(0.0, 0.0), lonlat(512.0, 512.0));
    let area = contours(
        &server,
        &format!("bbox={w},{s},{e},{n}&interval_m=2.5&zoom={z}"),
    )
    .json();
    let area_px: Vec<(f64, [f64; 2])> = vertices(&area)
        .into_iter()
        .map(|(l, p)| {
            let (x, y) = lonlat_to_mercator(p[0], p[1]);
            (l, to_px(x, y))
        })
        .collect();
    let on_a_tile_edge = |p: &[f64; 2]| {
        p.iter()
            .any(|v| (v / 256.0 - (v / 256.0).round()).abs() * 256.0 < 0.01)
    };
    let inside = |p: &[f64; 2]| p.iter().all(|&v| v > 1.5 && v < 510.5);
    let tiles_in: Vec<_> = tile_px
        .iter()
        .filter(|v| inside(&v.1) && !on_a_tile_edge(&v.1))
        .copied()
        .collect();
    let area_in: Vec<_> = area_px.iter().filter(|v| inside(&v.1)).copied().collect();
    assert!(tiles_in.len() > 1000, "{} vertices", tiles_in.len());
    // Tile units are 1/16 px; the GeoJSON's 7 decimals ≈ 0.04 px.
    let tolerance_px = 0.1;
    assert_vertices_match(
        ["the tiles'", "the area's"],
        (&tiles_in, &tile_px),
        (&area_in, &area_px),
        tolerance_px,
    );

    // Where a line crosses from one tile of the block into the next, both tiles end it at
    // the same point of their shared edge.
    let shared_edge = |p: &[f64; 2]| {
        ((p[0] - 256.0).abs() < 0.01 && p[1] > 1.0 && p[1] < 511.0)
            || ((p[1] - 256.0).abs() < 0.01 && p[0] > 1.0 && p[0] < 511.0)
    };
    let ends: Vec<(f64, [f64; 2])> = tile_px
        .iter()
        .filter(|v| shared_edge(&v.1))
        .copied()
        .collect();
    assert!(
        ends.len() > 20,
        "{} line ends on the shared edges",
        ends.len()
    );
    let mut by_place: HashMap<(i64, i64, i64), usize> = HashMap::new();
    for &(l, p) in &ends {
        *by_place
            .entry((
                (l * 1000.0).round() as i64,
                (p[0] * 16.0).round() as i64,
                (p[1] * 16.0).round() as i64,
            ))
            .or_default() += 1;
    }
    let unpaired = by_place.values().filter(|&&n| n % 2 == 1).count();
    eprintln!("{unpaired} of {} edge crossings unpaired", by_place.len());
    assert!(
        unpaired * 50 <= by_place.len(),
        "{unpaired} of {} edge crossings have no partner in the neighbouring tile",
        by_place.len()
    );
}

#[test]
fn qgis_draws_the_contour_tiles_as_a_vector_tile_layer() {
    let server = serve_small_city(&[]);
    let tilejson = http_get(&server.url("/layers/demo/tilejson.json?format=contours")).json();
    let template = tilejson["tiles"][0]
        .as_str()
        .unwrap()
        .replace("localhost", "127.0.0.1");
    // The URL is a value inside QGIS's source URI: percent-encoded.
    let encoded: String = template
        .chars()
        .map(|c| match c {
            '{' => "%7B".to_string(),
            '}' => "%7D".to_string(),
            '?' => "%3F".to_string(),
            '=' => "%3D".to_string(),
            '&' => "%26".to_string(),
            c => c.to_string(),
        })
        .collect();
    let source = format!(
        "type=xyz&url={encoded}&zmin={}&zmax={}",
        tilejson["minzoom"], tilejson["maxzoom"]
    );
    let dir = tempfile::tempdir().unwrap();
    let bounds = server.layer_bounds("demo");
    let result = qgis_render_tiles(&source, &bounds, &dir.path().join("contours.png"), true);
    // Lines over a transparent background: some of the view, not all of it.
    let (opaque, sampled) = (
        result["opaque_pixels"].as_u64().unwrap(),
        result["sampled"].as_u64().unwrap(),
    );
    assert!(opaque * 100 > sampled && opaque * 2 < sampled, "{result}");
    let log = server.log();
    assert!(
        !log.contains("ERROR"),
        "the server logged errors while QGIS read it:\n{log}"
    );
}
