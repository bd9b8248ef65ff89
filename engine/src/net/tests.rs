//! Shape, parameter-count, regression and persistence tests of the network.

use tch::nn::{self, OptimizerConfig};
use tch::{Device, Kind, Tensor};

use super::config::{FexVariant, NetConfig, Upsampling};
use super::cost_volume::concat_volume;
use super::features::FeatureExtraction;
use super::model::{parameter_count, PsmNet};
use super::regression::{regress, soft_argmin};
use tch::nn::ModuleT;

fn build(config: &NetConfig) -> (nn::VarStore, PsmNet) {
    build_seeded(config, None)
}

fn build_seeded(config: &NetConfig, seed: Option<i64>) -> (nn::VarStore, PsmNet) {
    let vs = nn::VarStore::new(Device::Cpu);
    let net =
        super::with_torch_rng(seed, || PsmNet::new(&vs.root(), config)).expect("valid config");
    (vs, net)
}

fn random_pair(h: i64, w: i64, seed: i64) -> (Tensor, Tensor) {
    super::with_torch_rng(Some(seed), || {
        let left = Tensor::randn([1, 1, h, w], (Kind::Float, Device::Cpu));
        let right = Tensor::randn([1, 1, h, w], (Kind::Float, Device::Cpu));
        (left, right)
    })
}

// Expected counts from scripts/psmnet-params.py (a layer-by-layer transcription of the
// reference PSMNet code; its 3-channel count, 5 224 768, is PSMNet's published 5.22 M).
#[test]
fn full_default_model_has_psmnet_parameter_count_with_one_input_channel() {
    let (vs, _) = build(&NetConfig::default());
    let n = parameter_count(&vs);
    eprintln!("resnet-spp default (D=352): {n} parameters");
    assert_eq!(n, 5_224_192);
}

#[test]
fn variant_parameter_counts() {
    let crosshair = NetConfig {
        fex: FexVariant::ResnetCrosshair,
        ..NetConfig::default()
    };
    let (vs, _) = build(&crosshair);
    let n = parameter_count(&vs);
    eprintln!("resnet-crosshair: {n} parameters");
    // 4 scales × 2 bands × (1×1 conv 128→16 + BN) = 4 × (1×1 conv 128→32 + BN): same as SPP.
    assert_eq!(n, 5_224_192);

    let resnext = NetConfig {
        fex: FexVariant::ResnextSpp,
        ..NetConfig::default()
    };
    let (vs, _) = build(&resnext);
    let n = parameter_count(&vs);
    eprintln!("resnext-spp (cardinality 8): {n} parameters");
    assert_eq!(n, 2_827_072);

    let (vs, _) = build(&NetConfig::tiny());
    let tiny = parameter_count(&vs);
    eprintln!("tiny: {tiny} parameters");
    assert!(tiny > 0 && tiny < 200_000, "tiny has {tiny} parameters");
    // The max disparity does not change the weights.
    let (vs, _) = build(&NetConfig {
        max_disparity: 192,
        ..NetConfig::default()
    });
    assert_eq!(parameter_count(&vs), 5_224_192);
}

#[test]
fn features_are_quarter_resolution_with_width_32_channels() {
    for fex in [
        FexVariant::ResnetSpp,
        FexVariant::ResnextSpp,
        FexVariant::ResnetCrosshair,
    ] {
        for upsampling in [Upsampling::Bilinear, Upsampling::Bicubic] {
            let config = NetConfig {
                fex,
                upsampling,
                ..NetConfig::tiny()
            };
            let vs = nn::VarStore::new(Device::Cpu);
            let fex_module = FeatureExtraction::new(vs.root(), &config);
            let (x, _) = random_pair(64, 96, 1);
            let f = fex_module.forward_t(&x, false);
            assert_eq!(f.size(), vec![1, config.width(32), 16, 24], "{fex:?}");
        }
    }
}

#[test]
fn every_variant_gives_three_disparities_of_input_size() {
    for fex in [
        FexVariant::ResnetSpp,
        FexVariant::ResnextSpp,
        FexVariant::ResnetCrosshair,
    ] {
        let config = NetConfig {
            fex,
            ..NetConfig::tiny()
        };
        let (_vs, net) = build(&config);
        let (l, r) = random_pair(64, 64, 2);
        let outs = net.forward_train(&l, &r).unwrap();
        for o in &outs {
            assert_eq!(o.size(), vec![1, 64, 64]);
            let (lo, hi) = (o.min().double_value(&[]), o.max().double_value(&[]));
            assert!(
                lo >= 0.0 && hi <= 31.0,
                "{fex:?}: disparity in [{lo}, {hi}]"
            );
        }
        let inf = tch::no_grad(|| net.forward_infer(&l, &r, true)).unwrap();
        assert_eq!(inf.disparity.size(), vec![1, 64, 64]);
        assert_eq!(inf.entropy.size(), vec![1, 64, 64]);
        assert_eq!(inf.probability.unwrap().size(), vec![1, 32, 64, 64]);
    }
}

#[test]
fn input_sizes_not_multiple_of_16_are_rejected() {
    let (_vs, net) = build(&NetConfig::tiny());
    let (l, r) = random_pair(40, 64, 3);
    let err = net.forward_infer(&l, &r, false).unwrap_err().to_string();
    assert!(err.contains("multiples of 16"), "{err}");
}

#[test]
fn invalid_configs_are_rejected_with_the_field_named() {
    let bad = NetConfig {
        max_disparity: 100,
        ..NetConfig::default()
    };
    let vs = nn::VarStore::new(Device::Cpu);
    let err = super::with_torch_rng(None, || PsmNet::new(&vs.root(), &bad))
        .unwrap_err()
        .to_string();
    assert!(err.contains("max_disparity = 100"), "{err}");
    let toml_like: Result<NetConfig, _> =
        serde_json::from_str(r#"{"fex": "resnet-spp", "maxdisp": 4}"#);
    assert!(toml_like.is_err());
    let parsed: NetConfig =
        serde_json::from_str(r#"{"fex": "resnet-crosshair", "upsampling": "bicubic"}"#).unwrap();
    assert_eq!(parsed.fex, FexVariant::ResnetCrosshair);
    assert_eq!(parsed.max_disparity, 352);
}

#[test]
fn cost_volume_pairs_reference_x_with_target_x_minus_d() {
    // Features whose value is the column index (reference) or 100 + column (target).
    let cols = Tensor::arange(6, (Kind::Float, Device::Cpu)).view([1, 1, 1, 6]);
    let reference = cols.repeat([1, 1, 2, 1]);
    let target = &reference + 100.0;
    let v = concat_volume(&reference, &target, 3);
    assert_eq!(v.size(), vec![1, 2, 3, 2, 6]);
    for d in 0..3i64 {
        for x in 0..6i64 {
            let r = v.double_value(&[0, 0, d, 1, x]);
            let t = v.double_value(&[0, 1, d, 1, x]);
            if x >= d {
                assert_eq!(r, x as f64);
                assert_eq!(t, 100.0 + (x - d) as f64);
            } else {
                assert_eq!((r, t), (0.0, 0.0), "d={d} x={x}");
            }
        }
    }
}

#[test]
fn soft_argmin_of_a_hand_made_volume() {
    // Pixel 0: costs ln1, ln2, ln4, ln4 → softmax(−C) = [1/2, 1/4, 1/8, 1/8],
    //   disparity 0·½ + 1·¼ + 2·⅛ + 3·⅛ = 0.875, peak ½,
    //   entropy (½ln2 + ½ln2 + ¾ln2) / ln4 = 0.875.
    // Pixel 1: equal costs → uniform: disparity 1.5, peak ¼, entropy 1.
    let ln = |v: f64| v.ln() as f32;
    let costs = [ln(1.0), 7.0, ln(2.0), 7.0, ln(4.0), 7.0, ln(4.0), 7.0];
    let cost = Tensor::from_slice(&costs).view([1, 4, 1, 2]);
    let r = regress(&cost, true);
    let at = |t: &Tensor, x: i64| t.double_value(&[0, 0, x]);
    assert!((at(&r.disparity, 0) - 0.875).abs() < 1e-6);
    assert!((at(&r.peak_probability, 0) - 0.5).abs() < 1e-6);
    assert!((at(&r.entropy, 0) - 0.875).abs() < 1e-6);
    assert!((at(&r.disparity, 1) - 1.5).abs() < 1e-6);
    assert!((at(&r.peak_probability, 1) - 0.25).abs() < 1e-6);
    assert!((at(&r.entropy, 1) - 1.0).abs() < 1e-6);
    let p = r.probability.unwrap();
    assert!((p.double_value(&[0, 2, 0, 0]) - 0.125).abs() < 1e-6);
    // soft_argmin agrees with regress, and a strongly peaked cost gives its level.
    let sharp = Tensor::from_slice(&[50.0f32, 50.0, 0.0, 50.0]).view([1, 4, 1, 1]);
    assert!((soft_argmin(&sharp).double_value(&[0, 0, 0]) - 2.0).abs() < 1e-6);
}

#[test]
fn tiny_config_forward_backward_updates_every_parameter_group() {
    let config = NetConfig::tiny();
    let (vs, net) = build(&config);
    let (l, r) = random_pair(64, 64, 4);
    let target = Tensor::full([1, 64, 64], 5.0, (Kind::Float, Device::Cpu));
    let outs = net.forward_train(&l, &r).unwrap();
    let loss = outs
        .iter()
        .zip([0.5, 0.7, 1.0])
        .map(|(o, w)| o.smooth_l1_loss(&target, tch::Reduction::Mean, 1.0) * w)
        .fold(Tensor::from(0.0f32), |a, b| a + b);
    assert!(loss.double_value(&[]).is_finite());
    loss.backward();
    let vars = vs.variables();
    let mut without_grad = vec![];
    for (name, t) in vars.iter().filter(|(_, t)| t.requires_grad()) {
        let g = t.grad();
        if !g.defined() || g.abs().sum(Kind::Float).double_value(&[]) == 0.0 {
            without_grad.push(name.clone());
        }
    }
    assert!(
        without_grad.is_empty(),
        "no gradient reached {without_grad:?}"
    );
    let mut opt = nn::Adam::default().build(&vs, 1e-3).unwrap();
    opt.step();
    let after = net.forward_train(&l, &r).unwrap();
    let change = (&after[2] - &outs[2]).abs().max().double_value(&[]);
    assert!(change > 0.0, "an Adam step left the output unchanged");
}

#[test]
fn weights_save_load_round_trip_through_safetensors() {
    let config = NetConfig::tiny();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("tiny.safetensors");
    let (vs_a, net_a) = build_seeded(&config, Some(10));
    vs_a.save(&path).unwrap();
    let (mut vs_b, net_b) = build_seeded(&config, Some(11));
    let (l, r) = random_pair(64, 64, 5);
    let da = tch::no_grad(|| net_a.forward_infer(&l, &r, false))
        .unwrap()
        .disparity;
    let db = tch::no_grad(|| net_b.forward_infer(&l, &r, false))
        .unwrap()
        .disparity;
    assert!(da.allclose(&da, 0.0, 0.0, false));
    assert!(
        !da.allclose(&db, 1e-5, 1e-5, false),
        "differently seeded nets agree"
    );
    vs_b.load(&path).unwrap();
    let db = tch::no_grad(|| net_b.forward_infer(&l, &r, false))
        .unwrap()
        .disparity;
    let diff = (&da - &db).abs().max().double_value(&[]);
    assert_eq!(diff, 0.0);
    assert_eq!(vs_a.len(), vs_b.len());
}

#[test]
fn model_parallel_split_matches_the_single_store_model() {
    // Two stores (two devices on a GPU machine; both CPU here) loaded from one file.
    let config = NetConfig::tiny();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("w.safetensors");
    let (vs, net) = build(&config);
    vs.save(&path).unwrap();
    let mut vs_features = nn::VarStore::new(Device::Cpu);
    let mut vs_aggregation = nn::VarStore::new(Device::Cpu);
    let split = super::with_torch_rng(None, || {
        PsmNet::new_split(&vs_features.root(), &vs_aggregation.root(), &config)
    })
    .unwrap();
    vs_features.load(&path).unwrap();
    vs_aggregation.load(&path).unwrap();
    assert_eq!(
        parameter_count(&vs_features) + parameter_count(&vs_aggregation),
        parameter_count(&vs)
    );
    assert!(parameter_count(&vs_features) > 0 && parameter_count(&vs_aggregation) > 0);
    let (l, r) = random_pair(64, 64, 8);
    let a = tch::no_grad(|| net.forward_infer(&l, &r, false))
        .unwrap()
        .disparity;
    let b = tch::no_grad(|| split.forward_infer(&l, &r, false))
        .unwrap()
        .disparity;
    assert_eq!((&a - &b).abs().max().double_value(&[]), 0.0);
}
