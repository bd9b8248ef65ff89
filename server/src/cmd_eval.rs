//! `dsmtiles eval`: the paper's Table 2 metrics and EPE / D1 / bad-1 / bad-2 of network
//! weights on a dataset source.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use clap::Args;
use engine::image::Image;
use engine::matching::sgm::{SgmConfig, SgmMatcher};
use engine::matching::{DisparityRange, Matcher, RectifiedPair};
use engine::net::data::kitti::KittiYear;
use engine::net::data::satellite::SatelliteManifest;
use engine::net::data::synthetic::SyntheticSpec;
use engine::net::data::SourceSpec;
use engine::net::data::StereoSample;
use engine::net::eval_heights::{self, HeightAccumulator};
use engine::net::train::{evaluate_each, CoverageAccumulator, MetricAccumulator};
use engine::net::{NetConfig, PsmNet};

/// Evaluate weights on one source; prints the metrics as JSON.
///
/// Metrics: the paper's Table 2 (smooth L1 of each regression, weighted sum), EPE, D1
/// (> 3 px and > 5 %), bad-1, bad-2, and `baseline_epe`, the EPE of a trivial predictor that
/// knows each sample's mean true disparity. With a satellite manifest written by
/// `dsmtiles sim --pair-truth` (pairs.json and windows.csv beside it), also `heights`: every
/// disparity triangulated through the views' RPCs against the true disparity's height.
/// `--compare-sgm` runs the SGM matcher on the same windows and reports it beside the network.
#[derive(Debug, Args)]
#[command(
    after_help = "Example:\n  dsmtiles sim --out held-out --seed 901 --pair-truth best\n  dsmtiles eval --weights models/compact-synthetic/weights.safetensors \\\n      --satellite held-out/pair_truth/manifest.json --compare-sgm --device cpu"
)]
pub struct EvalArgs {
    /// Weights (safetensors) written by `dsmtiles train`.
    #[arg(long)]
    pub weights: PathBuf,
    /// Network config (JSON); default: `net.json` beside the weights.
    #[arg(long)]
    pub net: Option<PathBuf>,
    /// Satellite ground-truth manifest (JSON).
    #[arg(long, group = "source")]
    pub satellite: Option<PathBuf>,
    /// KITTI training folder (with --kitti-year).
    #[arg(long, group = "source")]
    pub kitti: Option<PathBuf>,
    #[arg(long, default_value = "2015", value_parser = ["2012", "2015"])]
    pub kitti_year: String,
    /// SceneFlow folder holding `left/`, `right/` and `disparity/`.
    #[arg(long, group = "source")]
    pub sceneflow: Option<PathBuf>,
    /// Synthetic scenes from this seed (held-out seeds: not those used in training).
    #[arg(long, group = "source")]
    pub synthetic_seed: Option<u64>,
    /// Synthetic scene size, `WxH`.
    #[arg(long, default_value = "512x256")]
    pub synthetic_size: String,
    /// Evaluate at most this many samples.
    #[arg(long, default_value_t = 100)]
    pub limit: usize,
    /// Device: `cpu`, `cuda`, `cuda:N`, `auto`.
    #[arg(long, default_value = "auto")]
    pub device: String,
    /// Also match every sample with SGM (census, 8 paths) and report its metrics beside.
    #[arg(long)]
    pub compare_sgm: bool,
    /// SGM parameters for --compare-sgm, KEY=VALUE,… (keys as `dsmtiles dsm --sgm`).
    #[arg(long, value_name = "KEY=VALUE,…", requires = "compare_sgm",
          value_parser = crate::sgm_settings::check_sgm_flag)]
    pub sgm: Vec<String>,
}

fn source(args: &EvalArgs, config: &NetConfig) -> Result<SourceSpec> {
    Ok(if let Some(manifest) = &args.satellite {
        SourceSpec::Satellite {
            manifest: manifest.clone(),
        }
    } else if let Some(root) = &args.kitti {
        let year = if args.kitti_year == "2012" {
            KittiYear::Y2012
        } else {
            KittiYear::Y2015
        };
        SourceSpec::Kitti {
            root: root.clone(),
            year,
        }
    } else if let Some(dir) = &args.sceneflow {
        SourceSpec::Sceneflow {
            left: dir.join("left"),
            right: dir.join("right"),
            disparity: dir.join("disparity"),
        }
    } else if let Some(seed) = args.synthetic_seed {
        let (w, h) = args
            .synthetic_size
            .split_once('x')
            .and_then(|(w, h)| Some((w.parse().ok()?, h.parse().ok()?)))
            .with_context(|| format!("--synthetic-size {:?}: use WxH", args.synthetic_size))?;
        SourceSpec::Synthetic(SyntheticSpec {
            count: args.limit,
            seed,
            width: w,
            height: h,
            max_disparity: config.max_disparity as f32,
            ..SyntheticSpec::default()
        })
    } else {
        bail!("give a source: --satellite, --kitti, --sceneflow or --synthetic-seed");
    })
}

pub fn run(args: EvalArgs) -> Result<()> {
    let net_path = match &args.net {
        Some(p) => p.clone(),
        None => args.weights.with_file_name("net.json"),
    };
    let text = std::fs::read_to_string(&net_path)
        .with_context(|| format!("reading network config {}", net_path.display()))?;
    let config: NetConfig = serde_json::from_str(&text)
        .with_context(|| format!("parsing network config {}", net_path.display()))?;
    let device = crate::cmd_train::parse_device(&args.device)?;
    let mut vs = tch::nn::VarStore::new(device);
    let net = engine::net::with_torch_rng(None, || PsmNet::new(&vs.root(), &config))
        .context("building the network")?;
    vs.load(&args.weights).with_context(|| {
        format!(
            "loading weights {} for the config in {}",
            args.weights.display(),
            net_path.display()
        )
    })?;
    let spec = source(&args, &config)?;
    let src = spec.open().context("opening the evaluation source")?;
    let geometry = match &args.satellite {
        Some(manifest) => match eval_heights::window_geometry(manifest)? {
            Some(g) => Some((window_ids(manifest)?, g)),
            None => None,
        },
        None => None,
    };
    let max_d = config.max_disparity as f32;
    let sgm_config = crate::sgm_settings::with_flags(Default::default(), &args.sgm)
        .and_then(|s| s.apply(SgmConfig::default()))
        .map_err(anyhow::Error::msg)?;
    let sgm = args.compare_sgm.then(|| SgmMatcher::new(sgm_config));
    let mut net_metrics = MetricAccumulator::default();
    let (mut net_heights, mut sgm_heights) =
        (HeightAccumulator::default(), HeightAccumulator::default());
    let mut sgm_metrics = CoverageAccumulator::default();
    let mut failure = None;
    evaluate_each(
        &net,
        src.as_ref(),
        Some(args.limit),
        device,
        &mut |i, sample, preds| {
            net_metrics.add(preds, &sample.disparity.data, max_d);
            let window = geometry
                .as_ref()
                .and_then(|(ids, g)| ids.get(i).and_then(|id| g.get(id)));
            let width = sample.disparity.width;
            if let Some(g) = window {
                net_heights.add(g, preds[2], &sample.disparity.data, width, max_d);
            }
            if let Some(sgm) = &sgm {
                match sgm_disparity(sgm, sample, max_d) {
                    Ok(d) => {
                        sgm_metrics.add(&d, &sample.disparity.data, max_d);
                        if let Some(g) = window {
                            sgm_heights.add(g, &d, &sample.disparity.data, width, max_d);
                        }
                    }
                    Err(e) => failure = Some(e),
                }
            }
        },
    )
    .with_context(|| format!("evaluating on {}", src.name()))?;
    if let Some(e) = failure {
        return Err(e).context("SGM on an evaluation sample");
    }
    let mut report = serde_json::to_value(net_metrics.finish())?;
    if geometry.is_some() {
        report["heights"] = serde_json::to_value(net_heights.finish())?;
    }
    if sgm.is_some() {
        report["sgm"] = serde_json::to_value(sgm_metrics.finish())?;
        if geometry.is_some() {
            report["sgm"]["heights"] = serde_json::to_value(sgm_heights.finish())?;
        }
    }
    println!("{}", serde_json::to_string_pretty(&report)?);
    Ok(())
}

/// The window ids of a satellite manifest, in the source's order.
fn window_ids(manifest: &Path) -> Result<Vec<String>> {
    let text = std::fs::read_to_string(manifest)
        .with_context(|| format!("reading {}", manifest.display()))?;
    let parsed: SatelliteManifest = serde_json::from_str(&text)
        .with_context(|| format!("{} is not a satellite manifest", manifest.display()))?;
    Ok(parsed.windows.into_iter().map(|w| w.id).collect())
}

/// SGM's disparity of a sample over the network's range `[0, max_d)`; NaN where it found none.
fn sgm_disparity(sgm: &SgmMatcher, sample: &StereoSample, max_d: f32) -> Result<Vec<f32>> {
    let mask = |img: &engine::image::GrayImage| Image {
        width: img.width,
        height: img.height,
        data: img.data.iter().map(|v| v.is_finite()).collect(),
    };
    let pair = RectifiedPair {
        reference: sample.left.clone(),
        target: sample.right.clone(),
        reference_mask: mask(&sample.left),
        target_mask: mask(&sample.right),
    };
    let range = DisparityRange {
        min_px: 0,
        max_px: max_d as i32 - 1,
    };
    Ok(sgm.match_pair(&pair, range)?.disparity_px.data)
}
