//! `dsmtiles train` and `dsmtiles eval` as a user runs them: a tiny synthetic training run,
//! its checkpoint evaluated, bad configs refused with the file named.

use dsmtiles_tests::{dsmtiles, stderr, stdout, tiny_train_toml, workspace_root};

#[test]
fn train_then_eval_a_tiny_network_on_synthetic_scenes() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("train.toml");
    std::fs::write(&config, tiny_train_toml(32, 6, 2, 4)).unwrap();
    let cfg = config.to_str().unwrap();
    let out = dsmtiles(&["train", "--config", cfg, "--device", "cpu"]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(stdout(&out).contains("trained 6 steps"), "{}", stdout(&out));
    let run = dir.path().join("run");
    let log = std::fs::read_to_string(run.join("log.csv")).unwrap();
    assert_eq!(log.lines().count(), 1 + 6, "{log}");
    assert!(log.starts_with("step,stage,epoch,learning_rate,loss1,loss2,loss3,weighted"));

    let weights = run.join("weights.safetensors");
    let w = weights.to_str().unwrap();
    let out = dsmtiles(&[
        "eval",
        "--weights",
        w,
        "--synthetic-seed",
        "1000",
        "--synthetic-size",
        "128x64",
        "--limit",
        "2",
        "--device",
        "cpu",
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let metrics: serde_json::Value = serde_json::from_str(&stdout(&out)).unwrap();
    assert_eq!(metrics["samples"], 2);
    assert!(metrics["pixels"].as_u64().unwrap() > 1000);
    assert!(metrics["epe"].as_f64().unwrap().is_finite());
    assert_eq!(metrics["smooth_l1"].as_array().unwrap().len(), 3);
}

#[test]
fn bad_training_configs_name_the_file_and_the_problem() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("bad.toml");
    std::fs::write(&config, "output = \"x\"\npreset = \"full\"\n").unwrap();
    let out = dsmtiles(&[
        "train",
        "--config",
        config.to_str().unwrap(),
        "--device",
        "cpu",
    ]);
    assert!(!out.status.success());
    let err = stderr(&out);
    assert!(
        err.contains("bad.toml") && err.contains("needs sources"),
        "{err}"
    );

    std::fs::write(&config, "output = \"x\"\n[net]\nmax_disparity = 50\n[[stages]]\nname = \"s\"\nepochs = 1\nlearning_rate = 0.001\n[[stages.sources]]\nkind = \"synthetic\"\n").unwrap();
    let out = dsmtiles(&[
        "train",
        "--config",
        config.to_str().unwrap(),
        "--device",
        "cpu",
    ]);
    assert!(!out.status.success());
    let err = stderr(&out);
    assert!(
        err.contains("bad.toml") && err.contains("max_disparity = 50"),
        "{err}"
    );

    let out = dsmtiles(&[
        "eval",
        "--weights",
        "/nonexistent/w.safetensors",
        "--synthetic-seed",
        "1",
    ]);
    assert!(!out.status.success());
    assert!(stderr(&out).contains("net.json"), "{}", stderr(&out));
}

/// The weights shipped in the repository, end to end on a scene none of the training seeds
/// (1 … 8) made, at the training scenes' size (1024², 0.5 m), with the exact disparity of
/// its pairs.
#[test]
fn shipped_model_matches_a_held_out_scene_beside_the_trivial_baseline_and_sgm() {
    let weights = workspace_root().join("models/compact-synthetic/weights.safetensors");
    assert!(
        weights.is_file(),
        "shipped weights missing: {}",
        weights.display()
    );
    let dir = tempfile::tempdir().unwrap();
    let scene = dir.path().join("held-out");
    let out = dsmtiles(&[
        "sim",
        "--out",
        scene.to_str().unwrap(),
        "--seed",
        "903",
        "--pair-truth",
        "best",
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let manifest = scene.join("pair_truth/manifest.json");
    let out = dsmtiles(&[
        "eval",
        "--weights",
        weights.to_str().unwrap(),
        "--satellite",
        manifest.to_str().unwrap(),
        "--compare-sgm",
        "--limit",
        "12",
        "--device",
        "cpu",
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let m: serde_json::Value = serde_json::from_str(&stdout(&out)).unwrap();
    let number = |v: &serde_json::Value| v.as_f64().unwrap_or(f64::NAN);
    let (epe, baseline) = (number(&m["epe"]), number(&m["baseline_epe"]));
    eprintln!(
        "shipped model on held-out seed 903 ({} windows, {} pixels): EPE {epe:.2} px vs trivial \
         baseline (each window's mean true disparity) {baseline:.2} px; bad-1 {:.3}, D1 {:.3}; \
         heights: median |error| {:.2} m, {:.1} % within 1 m. SGM on the same windows: EPE {:.2} px \
         over {:.1} % of the pixels, heights median {:.2} m, {:.1} % within 1 m",
        m["samples"],
        m["pixels"],
        number(&m["bad1"]),
        number(&m["d1"]),
        number(&m["heights"]["median_abs_error_m"]),
        100.0 * number(&m["heights"]["within_1m"]),
        number(&m["sgm"]["epe"]),
        100.0 * number(&m["sgm"]["completeness"]),
        number(&m["sgm"]["heights"]["median_abs_error_m"]),
        100.0 * number(&m["sgm"]["heights"]["within_1m"]),
    );
    assert!(m["pixels"].as_u64().unwrap_or(0) > 50_000, "{m}");
    // The baseline knows each window's true mean disparity, so a model that found no more
    // than one level per window cannot beat it by much; beating it by 15 % takes per-pixel
    // matching. The shipped weights gave 0.73× on this scene (ACCURACY.md, "Network").
    assert!(
        epe < 0.85 * baseline,
        "the shipped model (EPE {epe:.2} px) does not beat the trivial baseline \
         ({baseline:.2} px) by 15 %"
    );
    let heights = &m["heights"];
    assert!(
        heights["pixels"].as_u64().unwrap_or(0) > 10_000,
        "{heights}"
    );
    assert!(number(&heights["median_abs_error_m"]) < 5.0, "{heights}");
    assert!(number(&m["sgm"]["completeness"]) > 0.0, "{m}");
}
