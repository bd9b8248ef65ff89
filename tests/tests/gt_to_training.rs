//! The LiDAR ground-truth windows feed the network's trainer directly: `dsmtiles gt` on a
//! synthetic scene (its truth DSM standing in for LiDAR), then `dsmtiles train` on the
//! manifest it wrote.

use dsmtiles_tests::{dsmtiles, stderr};

#[test]
fn training_reads_the_ground_truth_manifest_and_learns_from_it() {
    let dir = tempfile::tempdir().unwrap();
    let scene = dir.path().join("scene");
    let gt = dir.path().join("gt");
    let run = |args: &[&str]| {
        let out = dsmtiles(args);
        assert!(
            out.status.success(),
            "dsmtiles {args:?} failed:\n{}",
            stderr(&out)
        );
    };
    let scene_s = scene.to_str().unwrap();
    run(&[
        "sim", "--out", scene_s, "--size", "512", "--views", "2", "--seed", "5",
    ]);
    let (v0, v1) = (scene.join("view_00.tif"), scene.join("view_01.tif"));
    let lidar = scene.join("truth_dsm.tif");
    run(&[
        "gt",
        "--lidar",
        lidar.to_str().unwrap(),
        v0.to_str().unwrap(),
        v1.to_str().unwrap(),
        "--out",
        gt.to_str().unwrap(),
    ]);

    let manifest = gt.join("manifest.json");
    let config = dir.path().join("train.toml");
    let output = dir.path().join("run");
    std::fs::write(
        &config,
        format!(
            "output = {:?}\ncrop_height = 64\ncrop_width = 128\ncheckpoint_every = 100\nseed = 1\n\n\
             [net]\nmax_disparity = 256\nwidth_multiplier = 0.25\nblocks = [1, 1, 1, 1]\npool_sizes = [8, 4, 2]\n\n\
             [[stages]]\nname = \"satellite\"\nepochs = 1\nlearning_rate = 0.001\n\n\
             [[stages.sources]]\nkind = \"satellite\"\nmanifest = {:?}\n",
            output.to_str().unwrap(),
            manifest.to_str().unwrap()
        ),
    )
    .unwrap();
    run(&[
        "train",
        "--config",
        config.to_str().unwrap(),
        "--device",
        "cpu",
        "--max-steps",
        "2",
    ]);

    let log = std::fs::read_to_string(output.join("log.csv")).expect("training log");
    let weighted: Vec<f64> = log
        .lines()
        .skip(1)
        .map(|line| {
            line.split(',')
                .nth(7)
                .and_then(|v| v.parse().ok())
                .expect("weighted loss column")
        })
        .collect();
    assert_eq!(weighted.len(), 2, "{log}");
    // A zero loss would mean no ground-truth pixel was usable (0 < d < max).
    assert!(
        weighted.iter().all(|l| l.is_finite() && *l > 0.0),
        "losses {weighted:?}"
    );
    assert!(output.join("weights.safetensors").is_file());
}
