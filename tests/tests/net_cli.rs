//! `dsmtiles train` and `dsmtiles eval` as a user runs them: a tiny synthetic training run,
//! its checkpoint evaluated, bad configs refused with the file named.

use dsmtiles_tests::{dsmtiles, stderr, stdout};

const TINY_TRAIN: &str = r#"
output = "run"
crop_height = 64
crop_width = 128
max_steps = 6
checkpoint_every = 3

[net]
max_disparity = 32
width_multiplier = 0.25
blocks = [1, 1, 1, 1]
pool_sizes = [8, 4, 2]

[[stages]]
name = "synthetic"
epochs = 2
learning_rate = 0.001

[[stages.sources]]
kind = "synthetic"
count = 4
seed = 1
width = 128
height = 64
max_disparity = 32.0
"#;

#[test]
fn train_then_eval_a_tiny_network_on_synthetic_scenes() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("train.toml");
    std::fs::write(&config, TINY_TRAIN).unwrap();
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
