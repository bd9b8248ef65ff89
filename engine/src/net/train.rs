//! Training and evaluation of the network.
//!
//! Loss (paper / PSMNet): `0.5·L1s(out1) + 0.7·L1s(out2) + 1.0·L1s(out3)`, smooth L1 over the
//! pixels with ground truth `0 < d < max_disparity`. Adam with β = (0.9, 0.999), random
//! crops (256×512 by default), stages of (sources, epochs, learning rate) — the paper's three
//! procedures are presets.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::{Deserialize, Serialize};
use tch::nn;
use tch::{Device, Kind, Tensor};

use super::adam::Adam;
use super::config::NetConfig;
use super::data::synthetic::SplitMix;
use super::data::{SourceSpec, StereoSample, StereoSource};
use super::matcher::normalise;
use super::model::{parameter_count, PsmNet};
use super::NetError;

/// Weights of the three regressions in the loss.
pub const LOSS_WEIGHTS: [f64; 3] = [0.5, 0.7, 1.0];

/// One training stage: sources mixed and shuffled, trained for `epochs`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Stage {
    pub name: String,
    pub sources: Vec<SourceSpec>,
    /// At most this many samples from each source (the `mixed` procedure's 10k); all if absent.
    #[serde(default)]
    pub samples_per_source: Option<usize>,
    pub epochs: usize,
    pub learning_rate: f64,
    /// `(epoch, learning rate)` changes within the stage, epochs counted from 0.
    #[serde(default)]
    pub lr_steps: Vec<(usize, f64)>,
}

impl Stage {
    pub fn learning_rate_at(&self, epoch: usize) -> f64 {
        self.lr_steps
            .iter()
            .filter(|(e, _)| *e <= epoch)
            .max_by_key(|(e, _)| *e)
            .map_or(self.learning_rate, |(_, lr)| *lr)
    }
}

/// The paper's procedures (§ Training Procedures).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Preset {
    /// SceneFlow 20 epochs → KITTI 100 → satellite 10, lr 1e-3.
    Traditional,
    /// SceneFlow 20 epochs → satellite 20.
    Full,
    /// 10k samples from each of SceneFlow and the satellite sets, shuffled, 20 epochs.
    Mixed,
}

impl Preset {
    /// The stages of the procedure, given the sources of each kind.
    pub fn stages(
        self,
        sceneflow: Vec<SourceSpec>,
        kitti: Vec<SourceSpec>,
        satellite: Vec<SourceSpec>,
    ) -> Vec<Stage> {
        let stage = |name: &str, sources: Vec<SourceSpec>, epochs, per| Stage {
            name: name.into(),
            sources,
            samples_per_source: per,
            epochs,
            learning_rate: 1e-3,
            lr_steps: vec![],
        };
        match self {
            Preset::Traditional => vec![
                stage("sceneflow", sceneflow, 20, None),
                stage("kitti", kitti, 100, None),
                stage("satellite", satellite, 10, None),
            ],
            Preset::Full => vec![
                stage("sceneflow", sceneflow, 20, None),
                stage("satellite", satellite, 20, None),
            ],
            Preset::Mixed => {
                let mut all = sceneflow;
                all.extend(satellite);
                vec![stage("mixed", all, 20, Some(10_000))]
            }
        }
    }
}

/// Everything a training run needs (serde: the body of `train.toml`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    #[serde(default)]
    pub net: NetConfig,
    pub stages: Vec<Stage>,
    #[serde(default = "default_crop")]
    pub crop_height: usize,
    #[serde(default = "default_crop_w")]
    pub crop_width: usize,
    #[serde(default = "one")]
    pub batch_size: usize,
    #[serde(default)]
    pub seed: u64,
    /// Output folder: `weights.safetensors`, `state.json`, `log.csv`, `net.json`.
    pub output: PathBuf,
    /// Save a checkpoint every this many steps (and at the end of every epoch).
    #[serde(default = "default_every")]
    pub checkpoint_every: usize,
    /// Stop after this many steps in all (for smoke runs); no limit when absent.
    #[serde(default)]
    pub max_steps: Option<usize>,
}

fn default_crop() -> usize {
    256
}
fn default_crop_w() -> usize {
    512
}
fn one() -> usize {
    1
}
fn default_every() -> usize {
    500
}

impl TrainConfig {
    pub fn validate(&self) -> Result<(), NetError> {
        self.net.validate()?;
        let bad = |m: String| Err(NetError::InvalidConfig(m));
        if !self.crop_height.is_multiple_of(16)
            || !self.crop_width.is_multiple_of(16)
            || self.crop_height == 0
            || self.crop_width == 0
        {
            return bad(format!(
                "crop {}×{} (h×w) must be positive multiples of 16",
                self.crop_height, self.crop_width
            ));
        }
        if self.batch_size == 0 {
            return bad("batch_size must be >= 1".into());
        }
        if self.stages.is_empty() || self.stages.iter().any(|s| s.sources.is_empty()) {
            return bad(
                "every training needs at least one stage, each with at least one source".into(),
            );
        }
        Ok(())
    }
}

/// Where a run stands; saved with every checkpoint so a run resumes where it stopped.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct TrainState {
    pub stage: usize,
    pub epoch: usize,
    /// Steps done within the current epoch.
    pub step_in_epoch: usize,
    pub total_steps: usize,
}

/// Smooth L1 of each regression over valid pixels and the weighted sum, as tensors.
pub fn loss_terms(outputs: &[Tensor; 3], gt: &Tensor, max_disparity: f64) -> ([Tensor; 3], Tensor) {
    let mask = gt
        .isfinite()
        .logical_and(&gt.gt(0.0))
        .logical_and(&gt.lt(max_disparity));
    let gt_valid = gt.masked_select(&mask);
    let terms = outputs.each_ref().map(|o| {
        if gt_valid.numel() == 0 {
            o.sum(Kind::Float) * 0.0
        } else {
            o.masked_select(&mask)
                .smooth_l1_loss(&gt_valid, tch::Reduction::Mean, 1.0)
        }
    });
    let total = terms
        .iter()
        .zip(LOSS_WEIGHTS)
        .map(|(t, w)| t * w)
        .fold(Tensor::zeros([], (Kind::Float, gt.device())), |a, b| a + b);
    (terms, total)
}

/// A random `h × w` crop of a sample (images normalised); `None` when it is smaller.
pub fn random_crop(
    sample: &StereoSample,
    h: usize,
    w: usize,
    rng: &mut SplitMix,
) -> Option<(Vec<f32>, Vec<f32>, Vec<f32>)> {
    let (sw, sh) = (sample.left.width, sample.left.height);
    if sw < w || sh < h {
        return None;
    }
    let x0 = rng.below(sw - w + 1);
    let y0 = rng.below(sh - h + 1);
    let cut = |data: &[f32]| -> Vec<f32> {
        (y0..y0 + h)
            .flat_map(|y| data[y * sw + x0..y * sw + x0 + w].iter().copied())
            .collect()
    };
    let mut left = cut(&sample.left.data);
    let mut right = cut(&sample.right.data);
    let (lv, rv): (Vec<bool>, Vec<bool>) = (
        left.iter().map(|v| v.is_finite()).collect(),
        right.iter().map(|v| v.is_finite()).collect(),
    );
    normalise(&mut left, &lv);
    normalise(&mut right, &rv);
    Some((left, right, cut(&sample.disparity.data)))
}

struct Batch {
    left: Tensor,
    right: Tensor,
    disparity: Tensor,
}

fn to_batch(
    crops: Vec<(Vec<f32>, Vec<f32>, Vec<f32>)>,
    h: usize,
    w: usize,
    device: Device,
) -> Batch {
    let n = crops.len() as i64;
    let (mut l, mut r, mut d) = (vec![], vec![], vec![]);
    for (a, b, c) in crops {
        l.extend(a);
        r.extend(b);
        d.extend(c);
    }
    let (h, w) = (h as i64, w as i64);
    Batch {
        left: Tensor::from_slice(&l).view([n, 1, h, w]).to_device(device),
        right: Tensor::from_slice(&r).view([n, 1, h, w]).to_device(device),
        disparity: Tensor::from_slice(&d).view([n, h, w]).to_device(device),
    }
}

/// The sample list of a stage: `(source, index)` for every sample used, in epoch order.
fn stage_samples(
    sources: &[Box<dyn StereoSource>],
    per_source: Option<usize>,
) -> Vec<(usize, usize)> {
    sources
        .iter()
        .enumerate()
        .flat_map(|(s, src)| {
            (0..per_source.map_or(src.len(), |n| n.min(src.len()))).map(move |i| (s, i))
        })
        .collect()
}

fn shuffle<T>(items: &mut [T], rng: &mut SplitMix) {
    for i in (1..items.len()).rev() {
        items.swap(i, rng.below(i + 1));
    }
}

/// One line of the CSV log.
#[derive(Debug, Clone, PartialEq)]
pub struct StepLog {
    pub step: usize,
    pub stage: usize,
    pub epoch: usize,
    pub learning_rate: f64,
    pub losses: [f64; 3],
    pub total: f64,
    pub seconds: f64,
}

pub const LOG_HEADER: &str = "step,stage,epoch,learning_rate,loss1,loss2,loss3,weighted,seconds";

/// Progress reported after every step (for a progress bar).
pub trait TrainObserver {
    fn on_start(&mut self, _total_steps: usize, _done: usize) {}
    fn on_step(&mut self, _log: &StepLog) {}
}

impl TrainObserver for () {}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> NetError + '_ {
    move |source| NetError::Io {
        path: path.display().to_string(),
        source,
    }
}

/// Trains per `config` on `device`, resuming from `config.output` when a checkpoint is
/// there (weights, Adam moments, schedule position). Returns the final state.
pub fn train(
    config: &TrainConfig,
    device: Device,
    observer: &mut dyn TrainObserver,
) -> Result<TrainState, NetError> {
    config.validate()?;
    let out = &config.output;
    std::fs::create_dir_all(out).map_err(io_err(out))?;
    let weights = out.join("weights.safetensors");
    let state_path = out.join("state.json");
    let log_path = out.join("log.csv");
    let mut vs = nn::VarStore::new(device);
    let net = super::with_torch_rng(Some(config.seed as i64), || {
        PsmNet::new(&vs.root(), &config.net)
    })?;
    let mut state = TrainState::default();
    if state_path.is_file() && weights.is_file() {
        let text = std::fs::read_to_string(&state_path).map_err(io_err(&state_path))?;
        state = serde_json::from_str(&text).map_err(|e| {
            NetError::data(state_path.display(), format!("corrupt training state: {e}"))
        })?;
        vs.load(&weights).map_err(NetError::torch(format!(
            "resuming from {} (trained with another net config?)",
            weights.display()
        )))?;
        tracing::info!(?state, "resuming training");
    }
    let net_json = serde_json::to_string_pretty(&config.net).unwrap_or_default();
    std::fs::write(out.join("net.json"), net_json).map_err(io_err(out))?;
    tracing::info!(parameters = parameter_count(&vs), "training the network");
    let new_log = !log_path.is_file();
    let mut log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&log_path)
        .map_err(io_err(&log_path))?;
    if new_log {
        writeln!(log, "{LOG_HEADER}").map_err(io_err(&log_path))?;
    }
    let mut opt = Adam::new(&vs, config.stages[0].learning_rate);
    let optimizer_path = out.join("optimizer.safetensors");
    if state.total_steps > 0 {
        if optimizer_path.is_file() {
            opt.load(&optimizer_path)?;
        } else {
            tracing::warn!(
                path = %optimizer_path.display(),
                "no optimiser state beside the checkpoint: the Adam moments restart from zero"
            );
        }
    }

    let opened: Vec<Vec<Box<dyn StereoSource>>> = config
        .stages
        .iter()
        .map(|s| {
            s.sources
                .iter()
                .map(SourceSpec::open)
                .collect::<Result<Vec<_>, _>>()
        })
        .collect::<Result<_, _>>()?;
    let steps_per_epoch: Vec<usize> = config
        .stages
        .iter()
        .zip(&opened)
        .map(|(s, src)| {
            stage_samples(src, s.samples_per_source)
                .len()
                .div_ceil(config.batch_size)
        })
        .collect();
    let planned: usize = config
        .stages
        .iter()
        .zip(&steps_per_epoch)
        .map(|(s, n)| s.epochs * n)
        .sum();
    let total = config.max_steps.map_or(planned, |m| m.min(planned));
    observer.on_start(total, state.total_steps);
    let started = Instant::now();
    let save = |state: &TrainState, opt: &Adam| -> Result<(), NetError> {
        vs.save(&weights)
            .map_err(NetError::torch(format!("saving {}", weights.display())))?;
        opt.save(&optimizer_path)?;
        let json = serde_json::to_string_pretty(state).unwrap_or_default();
        std::fs::write(&state_path, json).map_err(io_err(&state_path))
    };
    let max_d = config.net.max_disparity as f64;
    while state.stage < config.stages.len() {
        let stage = &config.stages[state.stage];
        let sources = &opened[state.stage];
        while state.epoch < stage.epochs {
            opt.set_lr(stage.learning_rate_at(state.epoch));
            // The epoch's order depends only on (seed, stage, epoch): resumable.
            let mut rng = SplitMix(
                config.seed
                    ^ ((state.stage as u64) << 48)
                    ^ (state.epoch as u64).wrapping_mul(0x9E37),
            );
            let mut samples = stage_samples(sources, stage.samples_per_source);
            shuffle(&mut samples, &mut rng);
            let batches: Vec<&[(usize, usize)]> = samples.chunks(config.batch_size).collect();
            for batch in batches.iter().skip(state.step_in_epoch) {
                if config.max_steps.is_some_and(|m| state.total_steps >= m) {
                    save(&state, &opt)?;
                    return Ok(state);
                }
                let mut crops = vec![];
                for &(s, i) in batch.iter() {
                    let sample = sources[s].load(i)?;
                    let crop =
                        random_crop(&sample, config.crop_height, config.crop_width, &mut rng)
                            .ok_or_else(|| {
                                NetError::data(
                                    sources[s].name(),
                                    format!(
                                        "sample {i} is {}×{}, smaller than the {}×{} crop",
                                        sample.left.width,
                                        sample.left.height,
                                        config.crop_width,
                                        config.crop_height
                                    ),
                                )
                            })?;
                    crops.push(crop);
                }
                let b = to_batch(crops, config.crop_height, config.crop_width, device);
                let outputs = net.forward_train(&b.left, &b.right)?;
                let (terms, total_loss) = loss_terms(&outputs, &b.disparity, max_d);
                opt.backward_step(&total_loss);
                state.step_in_epoch += 1;
                state.total_steps += 1;
                let entry = StepLog {
                    step: state.total_steps,
                    stage: state.stage,
                    epoch: state.epoch,
                    learning_rate: stage.learning_rate_at(state.epoch),
                    losses: terms.each_ref().map(|t| t.double_value(&[])),
                    total: total_loss.double_value(&[]),
                    seconds: started.elapsed().as_secs_f64(),
                };
                writeln!(
                    log,
                    "{},{},{},{},{},{},{},{},{:.3}",
                    entry.step,
                    entry.stage,
                    entry.epoch,
                    entry.learning_rate,
                    entry.losses[0],
                    entry.losses[1],
                    entry.losses[2],
                    entry.total,
                    entry.seconds
                )
                .map_err(io_err(&log_path))?;
                observer.on_step(&entry);
                if state.total_steps % config.checkpoint_every.max(1) == 0 {
                    save(&state, &opt)?;
                }
            }
            state.epoch += 1;
            state.step_in_epoch = 0;
            save(&state, &opt)?;
        }
        state.stage += 1;
        state.epoch = 0;
        save(&state, &opt)?;
    }
    Ok(state)
}

/// Evaluation metrics over pixels with ground truth `0 < d < max_disparity`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct EvalMetrics {
    pub samples: usize,
    pub pixels: usize,
    /// Mean smooth L1 of each regression (the paper's Table 2) and the weighted sum.
    pub smooth_l1: [f64; 3],
    pub weighted: f64,
    /// End-point error of the final regression, pixels.
    pub epe: f64,
    /// Share of pixels with error > 3 px and > 5 % of the true disparity (KITTI D1).
    pub d1: f64,
    /// Shares with error > 1 px and > 2 px.
    pub bad1: f64,
    pub bad2: f64,
    /// EPE of a trivial baseline that knows each sample's mean true disparity and predicts it
    /// everywhere (a network worth using must beat it clearly).
    pub baseline_epe: f64,
}

/// End-point error sums and the D1 / bad-1 / bad-2 counts of a set of pixels.
#[derive(Debug, Default)]
struct ErrorCounts {
    sum_epe: f64,
    d1: usize,
    bad1: usize,
    bad2: usize,
}

impl ErrorCounts {
    fn add(&mut self, predicted: f32, truth: f32) {
        let e = (predicted - truth).abs();
        self.sum_epe += e as f64;
        self.d1 += usize::from(e > 3.0 && e > 0.05 * truth);
        self.bad1 += usize::from(e > 1.0);
        self.bad2 += usize::from(e > 2.0);
    }

    /// (EPE, D1, bad-1, bad-2) over `pixels`.
    fn rates(&self, pixels: usize) -> (f64, f64, f64, f64) {
        let p = pixels.max(1) as f64;
        (
            self.sum_epe / p,
            self.d1 as f64 / p,
            self.bad1 as f64 / p,
            self.bad2 as f64 / p,
        )
    }
}

/// Accumulates per-pixel errors of the three regressions.
#[derive(Debug, Default)]
pub struct MetricAccumulator {
    samples: usize,
    pixels: usize,
    sum_l1s: [f64; 3],
    sum_weighted: f64,
    errors: ErrorCounts,
    sum_baseline: f64,
}

fn smooth_l1(e: f64) -> f64 {
    if e < 1.0 {
        0.5 * e * e
    } else {
        e - 0.5
    }
}

impl MetricAccumulator {
    /// Adds one sample: predictions of the three regressions and the ground truth, same size.
    pub fn add(&mut self, predictions: [&[f32]; 3], truth: &[f32], max_disparity: f32) {
        self.samples += 1;
        let valid = |gt: f32| gt.is_finite() && gt > 0.0 && gt < max_disparity;
        let (count, sum) = truth
            .iter()
            .filter(|&&g| valid(g))
            .fold((0usize, 0f64), |(c, s), &g| (c + 1, s + g as f64));
        let mean_truth = sum / count.max(1) as f64;
        let mut sample_l1s = [0f64; 3];
        let mut n = 0usize;
        for (i, &gt) in truth.iter().enumerate() {
            if !valid(gt) {
                continue;
            }
            self.sum_baseline += (mean_truth - gt as f64).abs();
            n += 1;
            for k in 0..3 {
                sample_l1s[k] += smooth_l1((predictions[k][i] - gt).abs() as f64);
            }
            self.errors.add(predictions[2][i], gt);
        }
        if n > 0 {
            // Per-sample means, averaged over samples (as the training loss is per batch).
            let means = sample_l1s.map(|s| s / n as f64);
            for (sum, m) in self.sum_l1s.iter_mut().zip(means) {
                *sum += m;
            }
            self.sum_weighted += means
                .iter()
                .zip(LOSS_WEIGHTS)
                .map(|(m, w)| m * w)
                .sum::<f64>();
        }
        self.pixels += n;
    }

    pub fn finish(&self) -> EvalMetrics {
        let s = self.samples.max(1) as f64;
        let (epe, d1, bad1, bad2) = self.errors.rates(self.pixels);
        EvalMetrics {
            samples: self.samples,
            pixels: self.pixels,
            smooth_l1: self.sum_l1s.map(|v| v / s),
            weighted: self.sum_weighted / s,
            epe,
            d1,
            bad1,
            bad2,
            baseline_epe: self.sum_baseline / self.pixels.max(1) as f64,
        }
    }
}

/// Pads a row-major `w × h` grid to `pw × ph` with zeros (bottom/right).
fn pad(data: &[f32], w: usize, h: usize, pw: usize, ph: usize) -> Vec<f32> {
    let mut out = vec![0f32; pw * ph];
    for y in 0..h {
        out[y * pw..y * pw + w].copy_from_slice(&data[y * w..(y + 1) * w]);
    }
    out
}

/// Runs the network (eval mode) on whole samples of a source and measures the metrics.
pub fn evaluate(
    net: &PsmNet,
    source: &dyn StereoSource,
    limit: Option<usize>,
    device: Device,
) -> Result<EvalMetrics, NetError> {
    let mut acc = MetricAccumulator::default();
    let max_d = net.config().max_disparity as f32;
    evaluate_each(net, source, limit, device, &mut |_, sample, preds| {
        acc.add(preds, &sample.disparity.data, max_d);
    })?;
    Ok(acc.finish())
}

/// Receives `(sample index, sample, the three regressions)` from [`evaluate_each`].
pub type PredictionSink<'a> = dyn FnMut(usize, &StereoSample, [&[f32]; 3]) + 'a;

/// Runs the network on each sample and hands `(index, sample, the three regressions)` to
/// `on_sample`.
pub fn evaluate_each(
    net: &PsmNet,
    source: &dyn StereoSource,
    limit: Option<usize>,
    device: Device,
    on_sample: &mut PredictionSink,
) -> Result<(), NetError> {
    let n = limit.map_or(source.len(), |l| l.min(source.len()));
    for i in 0..n {
        let s = source.load(i)?;
        let (w, h) = (s.left.width, s.left.height);
        let (pw, ph) = (w.div_ceil(16) * 16, h.div_ceil(16) * 16);
        let prep = |img: &[f32]| {
            let mut v = img.to_vec();
            let valid: Vec<bool> = v.iter().map(|x| x.is_finite()).collect();
            normalise(&mut v, &valid);
            Tensor::from_slice(&pad(&v, w, h, pw, ph))
                .view([1, 1, ph as i64, pw as i64])
                .to_device(device)
        };
        let (l, r) = (prep(&s.left.data), prep(&s.right.data));
        let outs = tch::no_grad(|| net.forward_eval(&l, &r))?;
        let preds: Vec<Vec<f32>> = outs
            .iter()
            .map(|o| {
                let o = o
                    .narrow(1, 0, h as i64)
                    .narrow(2, 0, w as i64)
                    .to_device(Device::Cpu);
                Vec::<f32>::try_from(o.contiguous().flatten(0, -1))
                    .map_err(NetError::torch("reading predictions"))
            })
            .collect::<Result<_, _>>()?;
        on_sample(i, &s, [&preds[0], &preds[1], &preds[2]]);
    }
    Ok(())
}

/// Errors of a matcher that may leave holes (SGM): EPE and bad-k over the pixels it
/// matched, and the share of the truth's pixels it matched at all.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct CoverageMetrics {
    pub pixels: usize,
    pub completeness: f64,
    pub epe: f64,
    pub d1: f64,
    pub bad1: f64,
    pub bad2: f64,
}

#[derive(Debug, Default)]
pub struct CoverageAccumulator {
    truth_pixels: usize,
    matched: usize,
    errors: ErrorCounts,
}

impl CoverageAccumulator {
    pub fn add(&mut self, predicted: &[f32], truth: &[f32], max_disparity: f32) {
        for (&p, &gt) in predicted.iter().zip(truth) {
            if !(gt.is_finite() && gt > 0.0 && gt < max_disparity) {
                continue;
            }
            self.truth_pixels += 1;
            if !p.is_finite() {
                continue;
            }
            self.matched += 1;
            self.errors.add(p, gt);
        }
    }

    pub fn finish(&self) -> CoverageMetrics {
        let (epe, d1, bad1, bad2) = self.errors.rates(self.matched);
        CoverageMetrics {
            pixels: self.matched,
            completeness: self.matched as f64 / self.truth_pixels.max(1) as f64,
            epe,
            d1,
            bad1,
            bad2,
        }
    }
}
