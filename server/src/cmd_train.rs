//! `dsmtiles train --config train.toml`: train the stereo network.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use clap::Args;
use engine::net::data::SourceSpec;
use engine::net::train::{train, Preset, Stage, StepLog, TrainConfig, TrainObserver};
use engine::net::NetConfig;
use indicatif::{ProgressBar, ProgressStyle};
use serde::Deserialize;

/// Train the network from a TOML config of stages of dataset sources.
#[derive(Debug, Args)]
#[command(
    after_help = "The TOML config names the output folder, the network shape (`[net]`) and either
explicit `[[stages]]` (each with `[[stages.sources]]`) or one of the paper's training
procedures, `preset = \"traditional\" | \"full\" | \"mixed\"`, with `sceneflow`, `kitti`
and `satellite` source lists. Re-running the same command resumes from the output folder's
checkpoint.

Example: dsmtiles train --config configs/net-compact-synthetic.toml --device cpu

A config (configs/ holds the shipped ones):

  output = \"runs/compact\"
  crop_height = 256
  crop_width = 512
  [net]
  max_disparity = 64
  width_multiplier = 0.25
  [[stages]]
  name = \"synthetic\"
  epochs = 10
  learning_rate = 0.001
  [[stages.sources]]
  kind = \"synthetic\"
  count = 2000
  max_disparity = 64.0"
)]
pub struct TrainArgs {
    /// Training configuration (TOML).
    #[arg(long)]
    pub config: PathBuf,
    /// Device: `cpu`, `cuda` (first GPU), `cuda:N`, or `auto` (a GPU when there is one).
    #[arg(long, default_value = "auto")]
    pub device: String,
    /// Stop after this many steps in all (overrides `max_steps` in the config).
    #[arg(long)]
    pub max_steps: Option<usize>,
}

/// The TOML file: a [`TrainConfig`] whose stages may come from a preset.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct TrainFile {
    #[serde(default)]
    net: NetConfig,
    #[serde(default)]
    stages: Vec<Stage>,
    preset: Option<Preset>,
    #[serde(default)]
    sceneflow: Vec<SourceSpec>,
    #[serde(default)]
    kitti: Vec<SourceSpec>,
    #[serde(default)]
    satellite: Vec<SourceSpec>,
    crop_height: Option<usize>,
    crop_width: Option<usize>,
    batch_size: Option<usize>,
    #[serde(default)]
    seed: u64,
    output: PathBuf,
    checkpoint_every: Option<usize>,
    max_steps: Option<usize>,
}

/// Reads a training config; relative paths in it are relative to the file's folder.
pub fn read_train_config(path: &Path) -> Result<TrainConfig> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("reading training config {}", path.display()))?;
    let file: TrainFile = toml::from_str(&text)
        .with_context(|| format!("parsing training config {}", path.display()))?;
    let stages = match (file.preset, file.stages.is_empty()) {
        (Some(_), false) => bail!(
            "{}: give either `preset` or `[[stages]]`, not both",
            path.display()
        ),
        (Some(preset), true) => {
            let stages = preset.stages(file.sceneflow, file.kitti, file.satellite);
            if let Some(s) = stages.iter().find(|s| s.sources.is_empty()) {
                bail!(
                    "{}: preset {preset:?} needs sources for its `{}` stage",
                    path.display(),
                    s.name
                );
            }
            stages
        }
        (None, _) => file.stages,
    };
    let base = path.parent().unwrap_or(Path::new("."));
    let mut config = TrainConfig {
        net: file.net,
        stages,
        crop_height: file.crop_height.unwrap_or(256),
        crop_width: file.crop_width.unwrap_or(512),
        batch_size: file.batch_size.unwrap_or(1),
        seed: file.seed,
        output: base.join(file.output),
        checkpoint_every: file.checkpoint_every.unwrap_or(500),
        max_steps: file.max_steps,
    };
    for stage in &mut config.stages {
        for source in &mut stage.sources {
            resolve_paths(source, base);
        }
    }
    config
        .validate()
        .with_context(|| format!("checking training config {}", path.display()))?;
    Ok(config)
}

fn resolve_paths(source: &mut SourceSpec, base: &Path) {
    match source {
        SourceSpec::Sceneflow {
            left,
            right,
            disparity,
        } => {
            for p in [left, right, disparity] {
                *p = base.join(&*p);
            }
        }
        SourceSpec::Kitti { root, .. } => *root = base.join(&*root),
        SourceSpec::Satellite { manifest } => *manifest = base.join(&*manifest),
        SourceSpec::Synthetic(_) => {}
    }
}

/// `cpu`, `cuda`, `cuda:N` or `auto`.
pub fn parse_device(text: &str) -> Result<tch::Device> {
    engine::net::device::load_cuda_backend();
    let device = match text {
        "cpu" => tch::Device::Cpu,
        "auto" => engine::net::device::default_device(),
        "cuda" => tch::Device::Cuda(0),
        t => match t
            .strip_prefix("cuda:")
            .and_then(|n| n.parse::<usize>().ok())
        {
            Some(n) => tch::Device::Cuda(n),
            None => bail!("device {t:?}: use cpu, cuda, cuda:N or auto"),
        },
    };
    if let tch::Device::Cuda(n) = device {
        let count = tch::Cuda::device_count();
        if n as i64 >= count {
            bail!("device cuda:{n} requested but {count} CUDA device(s) are available");
        }
    }
    Ok(device)
}

struct Progress(ProgressBar);

impl TrainObserver for Progress {
    fn on_start(&mut self, total_steps: usize, done: usize) {
        self.0.set_length(total_steps as u64);
        self.0.set_position(done as u64);
    }
    fn on_step(&mut self, log: &StepLog) {
        self.0.set_position(log.step as u64);
        self.0.set_message(format!(
            "stage {} epoch {} loss {:.3} ({:.3}/{:.3}/{:.3})",
            log.stage, log.epoch, log.total, log.losses[0], log.losses[1], log.losses[2]
        ));
    }
}

pub fn run(args: TrainArgs) -> Result<()> {
    let mut config = read_train_config(&args.config)?;
    if args.max_steps.is_some() {
        config.max_steps = args.max_steps;
    }
    let device = parse_device(&args.device)?;
    let bar = ProgressBar::new(0).with_style(
        ProgressStyle::with_template("{elapsed_precise} [{bar:30}] {pos}/{len} steps {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let mut progress = Progress(bar);
    let state = train(&config, device, &mut progress)
        .with_context(|| format!("training per {}", args.config.display()))?;
    progress.0.finish();
    println!(
        "trained {} steps; weights {}, log {}",
        state.total_steps,
        config.output.join("weights.safetensors").display(),
        config.output.join("log.csv").display()
    );
    Ok(())
}
