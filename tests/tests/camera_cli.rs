//! `dsmtiles camera project|localize|info`, run as a real process, against GDAL's own RPC
//! transformer (`gdaltransform`) on the real Pléiades images.

use std::io::Write;
use std::path::PathBuf;
use std::process::{Command, Output, Stdio};

use dsmtiles_tests::{stderr, stdout};

/// The `dsmtiles` binary under test: `$DSMTILES_BIN` when set (a build of this checkout
/// when several checkouts share one target directory), else the workspace's own build.
fn dsmtiles_bin() -> PathBuf {
    std::env::var_os("DSMTILES_BIN")
        .map(PathBuf::from)
        .unwrap_or_else(dsmtiles_tests::dsmtiles_bin)
}

fn dsmtiles(args: &[&str]) -> Output {
    Command::new(dsmtiles_bin())
        .args(args)
        .output()
        .expect("spawn dsmtiles")
}

fn shared_data(test: &str) -> Option<PathBuf> {
    let path = std::env::var_os("DSMTILES_SHARED_DATA")
        .map(PathBuf::from)
        .or_else(dsmtiles_tests::shared_data);
    match path.filter(|p| p.is_dir()) {
        Some(p) => Some(p),
        None => {
            eprintln!(
                "SKIP {test}: ../shared/data/pleiades-s2p not found (set DSMTILES_SHARED_DATA)"
            );
            None
        }
    }
}

fn run_with_stdin(program: &str, args: &[&str], input: &str) -> Output {
    let mut child = Command::new(program)
        .args(args)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("spawn {program}: {e}"));
    child
        .stdin
        .take()
        .expect("stdin")
        .write_all(input.as_bytes())
        .expect("write stdin");
    child.wait_with_output().expect("wait")
}

fn numbers(text: &str) -> Vec<Vec<f64>> {
    text.lines()
        .map(|l| {
            l.split_whitespace()
                .map(|v| v.parse().unwrap_or(f64::NAN))
                .collect()
        })
        .collect()
}

const POINTS: &str = "55.6506 -21.2321 1200\n55.6480 -21.2330 2400\n55.6530 -21.2300 1800\n";

#[test]
fn project_agrees_with_gdaltransform() {
    let Some(data) = shared_data("project_agrees_with_gdaltransform") else {
        return;
    };
    let image = data.join("pair/img_01.tif");
    let image = image.to_str().expect("utf-8");
    let bin = dsmtiles_bin();
    let ours = run_with_stdin(
        bin.to_str().expect("utf-8"),
        &["camera", "project", image],
        POINTS,
    );
    assert!(ours.status.success(), "{}", stderr(&ours));
    let gdal = run_with_stdin(
        "gdaltransform",
        &["-i", "-rpc", "-output_xy", image],
        POINTS,
    );
    assert!(gdal.status.success());
    let (a, b) = (numbers(&stdout(&ours)), numbers(&stdout(&gdal)));
    assert_eq!(a.len(), 3);
    for (p, q) in a.iter().zip(&b) {
        assert!(
            (p[0] - q[0]).hypot(p[1] - q[1]) < 1e-3,
            "ours {p:?} vs GDAL {q:?}"
        );
    }
}

#[test]
fn localize_agrees_with_gdaltransform_and_inverts_project() {
    let Some(data) = shared_data("localize_agrees_with_gdaltransform_and_inverts_project") else {
        return;
    };
    let image = data.join("pair/img_02.tif");
    let image = image.to_str().expect("utf-8");
    let bin = dsmtiles_bin();
    let bin = bin.to_str().expect("utf-8");
    let input = "100.5 200.5 1500\n900 30 2500\n512 512 1295\n";
    let ours = run_with_stdin(bin, &["camera", "localize", image], input);
    assert!(ours.status.success(), "{}", stderr(&ours));
    let lonlat = numbers(&stdout(&ours));
    for (line, ll) in input.lines().zip(&lonlat) {
        let f: Vec<f64> = line
            .split_whitespace()
            .map(|v| v.parse().expect("number"))
            .collect();
        let height = format!("RPC_HEIGHT={}", f[2]);
        let gdal = run_with_stdin(
            "gdaltransform",
            &[
                "-rpc",
                "-to",
                &height,
                "-to",
                "RPC_PIXEL_ERROR_THRESHOLD=1e-8",
                "-output_xy",
                image,
            ],
            &format!("{} {}\n", f[0], f[1]),
        );
        let g = &numbers(&stdout(&gdal))[0];
        assert!(
            (ll[0] - g[0]).abs() < 1e-8 && (ll[1] - g[1]).abs() < 1e-8,
            "ours {ll:?} vs GDAL {g:?}"
        );
    }
    // project(localize(p)) = p
    let back_input: String = lonlat
        .iter()
        .zip(input.lines())
        .map(|(ll, line)| {
            format!(
                "{} {} {}\n",
                ll[0],
                ll[1],
                line.split_whitespace().nth(2).expect("h")
            )
        })
        .collect();
    let back = run_with_stdin(bin, &["camera", "project", image], &back_input);
    for (p, line) in numbers(&stdout(&back)).iter().zip(input.lines()) {
        let f: Vec<f64> = line
            .split_whitespace()
            .map(|v| v.parse().expect("number"))
            .collect();
        assert!((p[0] - f[0]).hypot(p[1] - f[1]) < 1e-6, "{p:?} vs {f:?}");
    }
}

#[test]
fn bad_lines_get_per_line_errors_and_keep_alignment() {
    let Some(data) = shared_data("bad_lines_get_per_line_errors_and_keep_alignment") else {
        return;
    };
    let image = data.join("pair/img_01.tif");
    let image = image.to_str().expect("utf-8");
    let bin = dsmtiles_bin();
    let input = "55.6506 -21.2321 1200\nhello world\n80.0 10.0 0\n55.6506 -21.2321 1200\n";
    let out = run_with_stdin(
        bin.to_str().expect("utf-8"),
        &["camera", "project", image],
        input,
    );
    assert!(!out.status.success(), "failures must fail the command");
    let lines: Vec<String> = stdout(&out).lines().map(str::to_string).collect();
    assert_eq!(lines.len(), 4, "{lines:?}");
    assert_eq!(lines[1], "nan nan");
    assert_eq!(lines[2], "nan nan");
    assert_eq!(lines[0], lines[3]);
    let err = stderr(&out);
    assert!(
        err.contains("line 2: expected three numbers `lon lat h`"),
        "{err}"
    );
    assert!(
        err.contains("line 3:") && err.contains("far outside the RPC validity box"),
        "{err}"
    );
    assert!(err.contains("2 of 4 input lines"), "{err}");
}

#[test]
fn info_json_reports_validity_footprint_and_view() {
    let Some(data) = shared_data("info_json_reports_validity_footprint_and_view") else {
        return;
    };
    let image = data.join("pair/img_01.tif");
    let out = dsmtiles(&["camera", "info", image.to_str().expect("utf-8"), "--json"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let v: serde_json::Value = serde_json::from_str(&stdout(&out)).expect("JSON");
    assert_eq!(v["width_px"], 1024);
    let lon_min = v["validity"]["lon_min_deg"].as_f64().expect("validity");
    let lon_max = v["validity"]["lon_max_deg"].as_f64().expect("validity");
    assert!(lon_min < 55.65 && lon_max > 55.65);
    let ring = v["footprint"]["lon_lat_deg"].as_array().expect("footprint");
    assert!(ring.len() >= 4);
    let incidence = v["centre"]["view"]["incidence_deg"]
        .as_f64()
        .expect("incidence");
    assert!(incidence > 0.0 && incidence < 45.0, "{incidence}");
    // the centre pixel localised by us agrees with GDAL
    let (lon, lat) = (
        v["centre"]["lon_deg"].as_f64().expect("lon"),
        v["centre"]["lat_deg"].as_f64().expect("lat"),
    );
    let h = v["centre"]["h_m"].as_f64().expect("h");
    let height = format!("RPC_HEIGHT={h}");
    let gdal = run_with_stdin(
        "gdaltransform",
        &[
            "-rpc",
            "-to",
            &height,
            "-to",
            "RPC_PIXEL_ERROR_THRESHOLD=1e-8",
            "-output_xy",
            image.to_str().expect("utf-8"),
        ],
        "512 512\n",
    );
    let g = &numbers(&stdout(&gdal))[0];
    assert!(
        (lon - g[0]).abs() < 1e-8 && (lat - g[1]).abs() < 1e-8,
        "{lon} {lat} vs {g:?}"
    );

    let text = dsmtiles(&["camera", "info", image.to_str().expect("utf-8")]);
    assert!(text.status.success());
    assert!(stdout(&text).contains("RPC validity") && stdout(&text).contains("incidence"));
}

#[test]
fn image_without_rpc_is_a_clear_error() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("no_rpc.tif");
    let status = Command::new("gdal_create")
        .args(["-of", "GTiff", "-outsize", "8", "8", "-bands", "1"])
        .arg(&path)
        .status();
    if !matches!(status, Ok(s) if s.success()) {
        // gdal_create is in GDAL >= 3.2; build the file by translating a tiny VRT otherwise
        std::fs::write(
            dir.path().join("t.vrt"),
            "<VRTDataset rasterXSize=\"8\" rasterYSize=\"8\"><VRTRasterBand dataType=\"Byte\" band=\"1\"/></VRTDataset>",
        )
        .expect("vrt");
        let ok = Command::new("gdal_translate")
            .arg(dir.path().join("t.vrt"))
            .arg(&path)
            .status()
            .expect("gdal_translate");
        assert!(ok.success());
    }
    let out = dsmtiles(&["camera", "info", path.to_str().expect("utf-8")]);
    assert!(!out.status.success());
    let err = stderr(&out);
    assert!(
        err.contains("no_rpc.tif") && err.contains("no RPC"),
        "{err}"
    );
    assert!(!err.contains("panicked"), "{err}");
}
