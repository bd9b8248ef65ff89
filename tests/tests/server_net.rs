//! The paper's network as the dense matcher, wired end to end: a tiny network trained for
//! two steps by `dsmtiles train` (nobody expects it to be accurate; these tests check the
//! wiring), used by `dsmtiles dsm --matcher net` and by an images layer with
//! `matcher = "net"` of a real `dsmtiles serve`; bad weights and absent CUDA devices are
//! refused with the problem named. The network searches 64 levels, fewer than the scene's
//! full-resolution pairs need (about 250): those are matched in sub-ranges.

use std::path::{Path, PathBuf};

use dsmtiles_tests::gdal::{gdal_xyz, gdalinfo_json, tile_of};
use dsmtiles_tests::{dsmtiles, http_get, stderr, tiny_train_toml, ServerProcess};

/// A synthetic scene and tiny network weights (with net.json beside them) in `dir`.
fn scene_and_weights(dir: &Path) -> (PathBuf, PathBuf) {
    let scene = dir.join("scene");
    let out = dsmtiles(&["sim", "--out", scene.to_str().unwrap(), "--size", "512"]);
    assert!(out.status.success(), "dsmtiles sim: {}", stderr(&out));
    let config = dir.join("train.toml");
    std::fs::write(&config, tiny_train_toml(64, 2, 1, 2)).unwrap();
    let out = dsmtiles(&[
        "train",
        "--config",
        config.to_str().unwrap(),
        "--device",
        "cpu",
    ]);
    assert!(out.status.success(), "dsmtiles train: {}", stderr(&out));
    let weights = dir.join("run/weights.safetensors");
    assert!(weights.is_file() && dir.join("run/net.json").is_file());
    (scene, weights)
}

fn views(scene: &Path) -> Vec<String> {
    (0..3)
        .map(|k| scene.join(format!("view_{k:02}.tif")).display().to_string())
        .collect()
}

#[test]
fn dsm_with_the_net_matcher_writes_a_dsm_and_bad_weights_are_named() {
    let dir = tempfile::tempdir().unwrap();
    let (scene, weights) = scene_and_weights(dir.path());
    let views = views(&scene);
    let output = dir.path().join("dsm_net.tif");
    let mut args: Vec<&str> = vec!["dsm"];
    args.extend(views.iter().map(String::as_str));
    let common = [
        "--roi",
        "192,192,128,128",
        "--resolution",
        "1.0",
        "--pairs",
        "1",
        "--matcher",
        "net",
    ];
    args.extend(common);
    let with_weights = |w: &str, device: &str, out: &Path| {
        let mut a = args.clone();
        a.extend(["--weights", w, "--device", device, "-o"]);
        a.push(out.to_str().unwrap());
        dsmtiles(&a)
    };

    let out = with_weights(weights.to_str().unwrap(), "cpu", &output);
    assert!(
        out.status.success(),
        "dsmtiles dsm --matcher net: {}",
        stderr(&out)
    );
    let info = gdalinfo_json(&output);
    let size = info["size"].as_array().unwrap();
    assert!(size[0].as_u64().unwrap() > 50, "{size:?}");
    let values = gdal_xyz(&output);
    let finite = values.iter().filter(|(_, _, v)| v.is_finite()).count();
    eprintln!(
        "dsm --matcher net: {finite} of {} cells with a height",
        values.len()
    );
    assert!(finite > 0, "no heights at all");

    // A missing weights file, a file that is not safetensors, weights without net.json,
    // an absent CUDA device: each named, nothing written.
    let missing = dir.path().join("run/nothing.safetensors");
    let garbage = dir.path().join("run/garbage.safetensors");
    std::fs::write(&garbage, b"not a safetensors file").unwrap();
    let lonely_dir = dir.path().join("lonely");
    std::fs::create_dir(&lonely_dir).unwrap();
    let lonely = lonely_dir.join("weights.safetensors");
    std::fs::copy(&weights, &lonely).unwrap();
    let refused = dir.path().join("refused.tif");
    for (w, device, expected) in [
        (missing.as_path(), "cpu", "nothing.safetensors"),
        (garbage.as_path(), "cpu", "garbage.safetensors"),
        (lonely.as_path(), "cpu", "net.json"),
        (weights.as_path(), "cuda:7", "CUDA device 7 requested"),
    ] {
        let out = with_weights(w.to_str().unwrap(), device, &refused);
        let err = stderr(&out);
        assert!(!out.status.success(), "{w:?} on {device} was accepted");
        assert!(err.contains(expected), "expected '{expected}' in: {err}");
        assert!(!err.contains("panicked"), "{err}");
        assert!(!refused.exists());
    }
    let mut no_weights = args.clone();
    no_weights.extend(["-o", refused.to_str().unwrap()]);
    let out = dsmtiles(&no_weights);
    assert!(!out.status.success());
    assert!(
        stderr(&out).contains("needs a weights file"),
        "{}",
        stderr(&out)
    );
}

#[test]
fn an_images_layer_with_the_net_matcher_serves_finite_tiles() {
    let dir = tempfile::tempdir().unwrap();
    scene_and_weights(dir.path());
    let config = dir.path().join("dsmtiles.toml");
    let toml = |weights: &str, device: &str| {
        format!(
            "[[layer]]\nname = \"city\"\npath = \"scene/view_*.tif\"\nkind = \"images\"\n\
             [layer.pipeline]\nmatcher = \"net\"\nweights = \"{weights}\"\ndevice = \"{device}\"\npairs_per_tile = 1\n"
        )
    };
    // Relative to the config file, as layer paths are.
    std::fs::write(&config, toml("run/weights.safetensors", "cpu")).unwrap();
    let server = ServerProcess::start(&[
        "--config",
        config.to_str().unwrap(),
        "--workers",
        "2",
        "--log",
        "warn",
    ]);
    let layers = http_get(&server.url("/layers")).json();
    let layer = &layers[0];
    assert!(
        layer["description"].as_str().unwrap().contains("net"),
        "{layer}"
    );
    let b: Vec<f64> = layer["bounds"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    let z = layer["min_compute_zoom"].as_u64().unwrap() as u32;
    let (x, y) = tile_of(0.5 * (b[0] + b[2]), 0.5 * (b[1] + b[3]), z);
    let r = http_get(&server.url(&format!("/layers/city/tiles/{z}/{x}/{y}.tif")));
    assert_eq!(r.status, 200, "{}\n{}", r.text(), server.log());
    let tile = dir.path().join("tile.tif");
    std::fs::write(&tile, &r.body).unwrap();
    let values = gdal_xyz(&tile);
    let finite: Vec<f64> = values
        .iter()
        .map(|v| v.2)
        .filter(|v| v.is_finite())
        .collect();
    eprintln!(
        "net tile {z}/{x}/{y}: {} of {} cells with a height",
        finite.len(),
        values.len()
    );
    assert!(!finite.is_empty(), "no heights in the covered tile");
    // Heights stay inside what the scene's range lets triangulation give (with slack).
    let (lo, hi) = (
        layer["height_min_m"].as_f64().unwrap(),
        layer["height_max_m"].as_f64().unwrap(),
    );
    assert!(
        finite.iter().all(|h| *h > lo - 100.0 && *h < hi + 100.0),
        "heights outside [{lo}, {hi}] ± 100 m"
    );
    drop(server);

    // Bad weights or an absent device: the server refuses to start and names the problem.
    for (weights, device, expected) in [
        ("run/absent.safetensors", "cpu", "absent.safetensors"),
        (
            "run/weights.safetensors",
            "cuda:3",
            "CUDA device 3 requested",
        ),
    ] {
        std::fs::write(&config, toml(weights, device)).unwrap();
        let out = dsmtiles(&["serve", "--config", config.to_str().unwrap()]);
        assert!(!out.status.success());
        let err = stderr(&out);
        assert!(err.contains(expected) && err.contains("city"), "{err}");
        assert!(!err.contains("panicked"), "{err}");
    }
    // The same settings as flags for --layer layers.
    let layer = format!("city={}", dir.path().join("scene").display());
    let absent = dir.path().join("run/absent.safetensors");
    let out = dsmtiles(&[
        "serve",
        "--layer",
        &layer,
        "--matcher",
        "net",
        "--weights",
        absent.to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    let err = stderr(&out);
    assert!(err.contains("absent.safetensors"), "{err}");
}
