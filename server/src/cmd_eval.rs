//! `dsmtiles eval`: the paper's Table 2 metrics and EPE / D1 / bad-1 / bad-2 of network
//! weights on a dataset source.

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use clap::Args;
use engine::net::data::kitti::KittiYear;
use engine::net::data::synthetic::SyntheticSpec;
use engine::net::data::SourceSpec;
use engine::net::train::evaluate;
use engine::net::{NetConfig, PsmNet};

/// Evaluate weights on one source; prints the metrics as JSON.
#[derive(Debug, Args)]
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
    let net = PsmNet::new(&vs.root(), &config).context("building the network")?;
    vs.load(&args.weights).with_context(|| {
        format!(
            "loading weights {} for the config in {}",
            args.weights.display(),
            net_path.display()
        )
    })?;
    let spec = source(&args, &config)?;
    let src = spec.open().context("opening the evaluation source")?;
    let metrics = evaluate(&net, src.as_ref(), Some(args.limit), device)
        .with_context(|| format!("evaluating on {}", src.name()))?;
    println!("{}", serde_json::to_string_pretty(&metrics)?);
    Ok(())
}
