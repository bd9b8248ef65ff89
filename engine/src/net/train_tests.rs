//! Training and evaluation tests: loss and metric arithmetic, presets, a tiny real run.

use tch::{Device, Kind, Tensor};

use super::config::NetConfig;
use super::data::synthetic::SyntheticSpec;
use super::data::SourceSpec;
use super::data_tests::write_tiff_f32;
use super::train::{
    evaluate, loss_terms, train, MetricAccumulator, Preset, Stage, TrainConfig, LOG_HEADER,
};

#[test]
fn loss_uses_only_pixels_with_0_lt_d_lt_max() {
    // Truth: 2, NaN, 0 (invalid), 50 (>= max 32: invalid), 10.
    let gt = Tensor::from_slice(&[2.0f32, f32::NAN, 0.0, 50.0, 10.0]).view([1, 1, 5]);
    let out = |v: [f32; 5]| Tensor::from_slice(&v).view([1, 1, 5]);
    // Errors on valid pixels: out1 0.5 and 3 → (0.125 + 2.5)/2 = 1.3125;
    // out2 0 and 0 → 0; out3 2 and 1 → (1.5 + 0.5)/2 = 1.0.
    let outputs = [
        out([2.5, 9.0, 9.0, 9.0, 13.0]),
        out([2.0, 0.0, 0.0, 0.0, 10.0]),
        out([4.0, 0.0, 5.0, 5.0, 9.0]),
    ];
    let (terms, total) = loss_terms(&outputs, &gt, 32.0);
    let t: Vec<f64> = terms.iter().map(|t| t.double_value(&[])).collect();
    assert!(
        (t[0] - 1.3125).abs() < 1e-6 && t[1].abs() < 1e-6 && (t[2] - 1.0).abs() < 1e-6,
        "{t:?}"
    );
    assert!((total.double_value(&[]) - (0.5 * 1.3125 + 1.0)).abs() < 1e-6);
    // No valid pixel: zero loss, still differentiable.
    let none = Tensor::full([1, 1, 5], f32::NAN as f64, (Kind::Float, Device::Cpu));
    let (_, total) = loss_terms(&outputs, &none, 32.0);
    assert_eq!(total.double_value(&[]), 0.0);
}

#[test]
fn metrics_of_a_hand_made_prediction() {
    let truth = [10.0f32, 100.0, 4.0, f32::NAN];
    // Final errors: 0.5, 4 (> 3 px but 4 % of 100: not D1), 4 (> 3 px and 100 % of 4: D1).
    let final_pred = [10.5f32, 104.0, 8.0, 1.0];
    let mut acc = MetricAccumulator::default();
    acc.add([&final_pred, &final_pred, &final_pred], &truth, 192.0);
    let m = acc.finish();
    assert_eq!(m.pixels, 3);
    assert!((m.epe - 8.5 / 3.0).abs() < 1e-9);
    assert!((m.d1 - 1.0 / 3.0).abs() < 1e-9);
    assert!((m.bad1 - 2.0 / 3.0).abs() < 1e-9 && (m.bad2 - 2.0 / 3.0).abs() < 1e-9);
    // Baseline: mean truth (10 + 100 + 4) / 3 = 38 → errors 28, 62, 34.
    assert!((m.baseline_epe - 124.0 / 3.0).abs() < 1e-9);
    let l1s = (0.125 + 3.5 + 3.5) / 3.0;
    assert!((m.smooth_l1[2] - l1s).abs() < 1e-9);
    assert!((m.weighted - 2.2 * l1s).abs() < 1e-9);
}

#[test]
fn presets_follow_the_papers_procedures() {
    let sf = vec![SourceSpec::Synthetic(SyntheticSpec::default())];
    let kitti = sf.clone();
    let sat = sf.clone();
    let t = Preset::Traditional.stages(sf.clone(), kitti.clone(), sat.clone());
    assert_eq!(
        t.iter().map(|s| s.epochs).collect::<Vec<_>>(),
        vec![20, 100, 10]
    );
    let f = Preset::Full.stages(sf.clone(), kitti.clone(), sat.clone());
    assert_eq!(f.iter().map(|s| s.epochs).collect::<Vec<_>>(), vec![20, 20]);
    let m = Preset::Mixed.stages(sf, kitti, sat);
    assert_eq!(
        (
            m.len(),
            m[0].epochs,
            m[0].samples_per_source,
            m[0].sources.len()
        ),
        (1, 20, Some(10_000), 2)
    );
    assert!(t
        .iter()
        .chain(&f)
        .chain(&m)
        .all(|s| s.learning_rate == 1e-3));
    let stage = Stage {
        lr_steps: vec![(5, 1e-4), (8, 1e-5)],
        ..m[0].clone()
    };
    assert_eq!(
        (
            stage.learning_rate_at(0),
            stage.learning_rate_at(6),
            stage.learning_rate_at(9)
        ),
        (1e-3, 1e-4, 1e-5)
    );
}

/// A random-dot stereogram with one known disparity, written as a satellite manifest.
fn write_random_dot_manifest(
    dir: &std::path::Path,
    w: usize,
    h: usize,
    d: usize,
) -> std::path::PathBuf {
    let mut rng = super::data::synthetic::SplitMix(42);
    let right: Vec<f32> = (0..w * h)
        .map(|_| if rng.unit() < 0.5 { 0.0 } else { 255.0 })
        .collect();
    let mut left = vec![0f32; w * h];
    let mut disp = vec![f32::NAN; w * h];
    for y in 0..h {
        for x in 0..w {
            if x >= d {
                left[y * w + x] = right[y * w + x - d];
                disp[y * w + x] = d as f32;
            }
        }
    }
    write_tiff_f32(&dir.join("l.tif"), w, h, &left);
    write_tiff_f32(&dir.join("r.tif"), w, h, &right);
    write_tiff_f32(&dir.join("d.tif"), w, h, &disp);
    let manifest = dir.join("gt.json");
    std::fs::write(
        &manifest,
        r#"{"version":1,"windows":[{"reference":"l.tif","target":"r.tif","disparity":"d.tif"}]}"#,
    )
    .unwrap();
    manifest
}

#[test]
fn tiny_training_run_lowers_the_loss_and_resumes() {
    let dir = tempfile::tempdir().unwrap();
    let manifest = write_random_dot_manifest(dir.path(), 160, 96, 7);
    let config = TrainConfig {
        net: NetConfig::tiny(),
        stages: vec![Stage {
            name: "rds".into(),
            sources: vec![SourceSpec::Satellite { manifest }],
            samples_per_source: None,
            epochs: 60,
            learning_rate: 1e-3,
            lr_steps: vec![],
        }],
        crop_height: 64,
        crop_width: 128,
        batch_size: 1,
        seed: 3,
        output: dir.path().join("run"),
        checkpoint_every: 10,
        max_steps: Some(40),
    };
    let state = train(&config, Device::Cpu, &mut ()).unwrap();
    assert_eq!(state.total_steps, 40);
    let log = std::fs::read_to_string(dir.path().join("run/log.csv")).unwrap();
    let mut lines = log.lines();
    assert_eq!(lines.next(), Some(LOG_HEADER));
    let totals: Vec<f64> = lines
        .map(|l| l.split(',').nth(7).unwrap().parse().unwrap())
        .collect();
    assert_eq!(totals.len(), 40);
    let first: f64 = totals[..5].iter().sum::<f64>() / 5.0;
    let last: f64 = totals[35..].iter().sum::<f64>() / 5.0;
    eprintln!("weighted loss: first 5 steps {first:.3}, last 5 steps {last:.3}");
    assert!(
        last < 0.7 * first,
        "loss did not decrease: {first} → {last}"
    );

    // Resume: the state and weights are picked up, the log is appended.
    let more = TrainConfig {
        max_steps: Some(45),
        ..config.clone()
    };
    let state = train(&more, Device::Cpu, &mut ()).unwrap();
    assert_eq!(state.total_steps, 45);
    let log = std::fs::read_to_string(dir.path().join("run/log.csv")).unwrap();
    assert_eq!(log.lines().count(), 1 + 45);
    assert!(log.lines().last().unwrap().starts_with("45,"));
    assert!(
        dir.path().join("run/optimizer.safetensors").is_file(),
        "the Adam moments are checkpointed"
    );

    // The trained weights evaluate on the same source.
    let mut vs = tch::nn::VarStore::new(Device::Cpu);
    let net = super::with_torch_rng(None, || super::PsmNet::new(&vs.root(), &config.net)).unwrap();
    vs.load(dir.path().join("run/weights.safetensors")).unwrap();
    let src = config.stages[0].sources[0].open().unwrap();
    let m = evaluate(&net, src.as_ref(), None, Device::Cpu).unwrap();
    eprintln!("eval after 45 steps: {m:?}");
    assert!(m.pixels > 0 && m.epe.is_finite());
}

#[test]
fn bad_train_configs_are_rejected() {
    let toml_like = serde_json::json!({
        "stages": [], "output": "/tmp/x"
    });
    let config: TrainConfig = serde_json::from_value(toml_like).unwrap();
    let err = train(&config, Device::Cpu, &mut ())
        .unwrap_err()
        .to_string();
    assert!(err.contains("at least one stage"), "{err}");
    let crop = TrainConfig {
        crop_height: 100,
        ..config
    };
    assert!(crop
        .validate()
        .unwrap_err()
        .to_string()
        .contains("multiples of 16"));
}

/// A small regression problem: y = x·w_true through one linear layer.
fn regression_problem(vs: &tch::nn::VarStore) -> (tch::nn::Linear, Tensor, Tensor) {
    super::with_torch_rng(Some(11), || {
        let layer = tch::nn::linear(vs.root() / "fc", 8, 3, Default::default());
        let x = Tensor::randn([32, 8], (Kind::Float, Device::Cpu));
        let w_true = Tensor::randn([8, 3], (Kind::Float, Device::Cpu));
        let y = x.matmul(&w_true);
        (layer, x, y)
    })
}

fn regression_loss(layer: &tch::nn::Linear, x: &Tensor, y: &Tensor) -> Tensor {
    use tch::nn::Module;
    (layer.forward(x) - y).square().mean(Kind::Float)
}

fn weights_of(vs: &tch::nn::VarStore) -> Vec<f32> {
    let mut named: Vec<_> = vs.variables().into_iter().collect();
    named.sort_by(|a, b| a.0.cmp(&b.0));
    named
        .iter()
        .flat_map(|(_, t)| Vec::<f32>::try_from(t.flatten(0, -1)).unwrap())
        .collect()
}

#[test]
fn adam_follows_torch_adam_and_its_moments_survive_a_checkpoint() {
    use tch::nn::OptimizerConfig;
    let vs_torch = tch::nn::VarStore::new(Device::Cpu);
    let (layer_torch, x, y) = regression_problem(&vs_torch);
    let vs_ours = tch::nn::VarStore::new(Device::Cpu);
    let (layer_ours, _, _) = regression_problem(&vs_ours);
    assert_eq!(weights_of(&vs_torch), weights_of(&vs_ours), "same start");
    let mut torch_adam = tch::nn::Adam::default().build(&vs_torch, 1e-2).unwrap();
    let mut ours = super::adam::Adam::new(&vs_ours, 1e-2);
    for _ in 0..25 {
        torch_adam.backward_step(&regression_loss(&layer_torch, &x, &y));
        ours.backward_step(&regression_loss(&layer_ours, &x, &y));
    }
    let gap = weights_of(&vs_torch)
        .iter()
        .zip(weights_of(&vs_ours))
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    assert!(
        gap < 1e-5,
        "largest weight difference to torch's Adam {gap}"
    );

    // Save the moments, restore them into a fresh optimiser over a copy of the weights:
    // the next steps are the same as the uninterrupted run's.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("optimizer.safetensors");
    ours.save(&path).unwrap();
    let mut vs_resumed = tch::nn::VarStore::new(Device::Cpu);
    let (layer_resumed, _, _) = regression_problem(&vs_resumed);
    vs_resumed.copy(&vs_ours).unwrap();
    let mut resumed = super::adam::Adam::new(&vs_resumed, 1e-2);
    resumed.load(&path).unwrap();
    assert_eq!(resumed.step_count(), 25);
    for _ in 0..5 {
        ours.backward_step(&regression_loss(&layer_ours, &x, &y));
        resumed.backward_step(&regression_loss(&layer_resumed, &x, &y));
    }
    assert_eq!(
        weights_of(&vs_ours),
        weights_of(&vs_resumed),
        "resumed = uninterrupted"
    );

    // A checkpoint of another model is refused with a message naming the file.
    let vs_other = tch::nn::VarStore::new(Device::Cpu);
    let _ = tch::nn::linear(vs_other.root() / "other", 4, 2, Default::default());
    let mut other = super::adam::Adam::new(&vs_other, 1e-2);
    let err = other.load(&path).unwrap_err().to_string();
    assert!(
        err.contains("optimizer.safetensors") && err.contains("moment"),
        "{err}"
    );
}
