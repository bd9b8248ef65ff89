//! The network as a pipeline [`Matcher`] (`net`): normalisation, the disparity-range mapping
//! into the network's `[0, D)`, windowed inference with stitching, devices and precision.
//!
//! Range mapping (the paper's shift, plus a flip): the network only searches `0 <= d < D`
//! with `reference(x) ≈ target(x − d)`. A pair whose range is mostly negative
//! (`min + max < 0`) is mirrored horizontally (both images), which negates every disparity
//! on the same reference grid; then the target is shifted by the range minimum `m`,
//! `target'(x) = target(x − m)`, which maps `d` to `d − m >= 0`. Results are mapped back.
//! (Mirroring *and* swapping the images would keep the sign and move the result onto the
//! target's grid, so only the mirror is used.)

use std::path::Path;
use std::sync::Mutex;

use serde::{Deserialize, Serialize};
use tch::nn;
use tch::{Device, Kind, Tensor};

use super::config::NetConfig;
use super::model::PsmNet;
use super::NetError;
use crate::image::{GrayImage, Image, Mask};
use crate::matching::{
    validate_input, DisparityMap, DisparityRange, MatchError, Matcher, RectifiedPair,
};

/// Numeric precision of inference.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Precision {
    #[default]
    F32,
    /// Weights and activations in bfloat16 (regression in f32); CPU and CUDA.
    Bf16,
    /// CUDA autocast (float16 where safe, f32 elsewhere); CUDA only.
    F16,
}

/// How the matcher cuts a pair into windows.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct WindowOptions {
    /// Largest window side in pixels (rounded down to a multiple of 16).
    pub window_px: usize,
    /// Context kept around each window's core on every side, in pixels; the left side also
    /// gets the disparity span (pixels there have their match left of the window).
    pub overlap_px: usize,
    /// Memory one window may use, bytes (see [`window_bytes`]); windows shrink to fit.
    pub memory_budget_bytes: u64,
    pub precision: Precision,
}

impl Default for WindowOptions {
    fn default() -> Self {
        Self {
            window_px: 512,
            overlap_px: 32,
            memory_budget_bytes: 4 << 30,
            precision: Precision::F32,
        }
    }
}

/// Estimated peak bytes of one inference window `w × h` at max disparity `d`.
///
/// The cost volume (`2·C` channels × `D/4 × H/4 × W/4`, `C = 32`) and the upsampled volume
/// (`D × H × W`) are each `D·H·W` floats; the 3-D aggregation keeps about two more such
/// volumes alive (32-channel 1/4 volumes are half of one each), and the regression the
/// probability volume and two temporaries: about 8 volumes in all, f32.
pub fn window_bytes(d: i64, w: usize, h: usize) -> u64 {
    const VOLUMES: u64 = 8;
    VOLUMES * 4 * d as u64 * w as u64 * h as u64
}

/// How the pair's range maps into the network's `[0, levels)`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RangeMapping {
    /// Both images mirrored horizontally (disparities negated).
    pub flip: bool,
    /// The target shift `m`: network disparity = pipeline disparity (after the flip) − m.
    pub shift_px: i32,
    /// Disparity levels the pair needs, `max − min + 1`.
    pub levels: usize,
}

impl RangeMapping {
    pub fn new(range: DisparityRange, max_disparity: i64) -> Result<Self, MatchError> {
        let levels = range.levels();
        if levels as i64 > max_disparity {
            return Err(MatchError::Matcher {
                matcher: "net".into(),
                message: format!(
                    "disparity range [{}, {}] spans {levels} levels but the network searches {max_disparity}: \
                     use a model with a larger max_disparity or narrow the range",
                    range.min_px, range.max_px
                ),
            });
        }
        let flip = range.min_px as i64 + (range.max_px as i64) < 0;
        let shift_px = if flip { -range.max_px } else { range.min_px };
        Ok(Self {
            flip,
            shift_px,
            levels,
        })
    }

    /// Pipeline disparity at reference column `x` from the network's disparity at the
    /// prepared (possibly mirrored) column `x_net`.
    pub fn to_pipeline(&self, d_net: f32) -> f32 {
        let d = d_net + self.shift_px as f32;
        if self.flip {
            -d
        } else {
            d
        }
    }

    /// The prepared column that holds reference column `x` of a `width`-wide image.
    pub fn prepared_column(&self, x: usize, width: usize) -> usize {
        if self.flip {
            width - 1 - x
        } else {
            x
        }
    }
}

/// A pair ready for the network: normalised, invalid pixels zero, mirrored and shifted.
#[derive(Debug, Clone)]
pub struct PreparedPair {
    pub width: usize,
    pub height: usize,
    pub reference: Vec<f32>,
    pub target: Vec<f32>,
    pub reference_valid: Vec<bool>,
    pub target_valid: Vec<bool>,
}

fn valid(img: &GrayImage, mask: &Mask, i: usize) -> bool {
    mask.data.get(i).copied().unwrap_or(false) && img.data[i].is_finite()
}

/// Applies the mapping to a pair (mirror, shift) and normalises each image to zero mean and
/// unit variance over its valid pixels.
pub fn prepare_pair(pair: &RectifiedPair, mapping: &RangeMapping) -> PreparedPair {
    let mut p = map_pair(pair, mapping);
    normalise(&mut p.reference, &p.reference_valid);
    normalise(&mut p.target, &p.target_valid);
    p
}

/// The mirror and shift of [`RangeMapping`] alone (radiometry untouched, invalid pixels 0).
pub fn map_pair(pair: &RectifiedPair, mapping: &RangeMapping) -> PreparedPair {
    let (w, h) = (pair.reference.width, pair.reference.height);
    let mut reference = vec![0.0f32; w * h];
    let mut target = vec![0.0f32; w * h];
    let mut reference_valid = vec![false; w * h];
    let mut target_valid = vec![false; w * h];
    for y in 0..h {
        for xp in 0..w {
            let i = y * w + xp;
            let xr = mapping.prepared_column(xp, w);
            let ri = y * w + xr;
            if valid(&pair.reference, &pair.reference_mask, ri) {
                reference[i] = pair.reference.data[ri];
                reference_valid[i] = true;
            }
            // target'(x) = target(x − m) in the mirrored frame.
            let src = xp as i64 - mapping.shift_px as i64;
            if (0..w as i64).contains(&src) {
                let ti = y * w + mapping.prepared_column(src as usize, w);
                if valid(&pair.target, &pair.target_mask, ti) {
                    target[i] = pair.target.data[ti];
                    target_valid[i] = true;
                }
            }
        }
    }
    PreparedPair {
        width: w,
        height: h,
        reference,
        target,
        reference_valid,
        target_valid,
    }
}

/// Zero mean, unit variance over valid pixels; invalid pixels become 0 (the mean).
pub fn normalise(values: &mut [f32], valid: &[bool]) {
    let (mut n, mut sum, mut sum2) = (0usize, 0f64, 0f64);
    for (&v, _) in values.iter().zip(valid).filter(|(_, &ok)| ok) {
        n += 1;
        sum += v as f64;
        sum2 += (v as f64) * (v as f64);
    }
    let mean = if n > 0 { sum / n as f64 } else { 0.0 };
    let var = if n > 0 {
        sum2 / n as f64 - mean * mean
    } else {
        0.0
    };
    let std = if var > 1e-12 { var.sqrt() } else { 1.0 };
    for (v, &ok) in values.iter_mut().zip(valid) {
        *v = if ok {
            ((*v as f64 - mean) / std) as f32
        } else {
            0.0
        };
    }
}

/// One axis of a window: the core `[core_start, core_end)` it is trusted for, inside the
/// processed span `[start, start + len)` (len a multiple of 16; past the image is padding).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Span {
    pub start: usize,
    pub len: usize,
    pub core_start: usize,
    pub core_end: usize,
}

/// Cuts `0..size` into windows of `window` pixels (a multiple of 16) whose cores tile the
/// axis, keeping `margin_lo` / `margin_hi` pixels of context where the image has them.
pub fn plan_axis(size: usize, window: usize, margin_lo: usize, margin_hi: usize) -> Vec<Span> {
    let padded = size.div_ceil(16) * 16;
    if padded <= window {
        return vec![Span {
            start: 0,
            len: padded,
            core_start: 0,
            core_end: size,
        }];
    }
    // Window starts fall on multiples of 16 so that every stride of the network sees the
    // same pixel phase in each window (the layers are then shift-equivariant between
    // windows); the 16 px of slack in the core keep the core inside its window.
    let slack = 16;
    let core = window.saturating_sub(margin_lo + margin_hi + slack).max(16);
    // Keeps the core inside the window when the margins do not fit (the right one shrinks).
    let margin_lo = margin_lo.min(window.saturating_sub(core + slack));
    let mut spans = vec![];
    let mut c0 = 0;
    while c0 < size {
        let c1 = (c0 + core).min(size);
        let start = (c0.saturating_sub(margin_lo) / 16 * 16).min(padded - window);
        spans.push(Span {
            start,
            len: window,
            core_start: c0,
            core_end: c1,
        });
        c0 = c1;
    }
    spans
}

#[derive(Clone, Copy)]
enum Init<'a> {
    Load(&'a Path),
    Seed(i64),
}

/// The network config saved beside a weights file (`net.json` in its folder).
pub fn config_beside(weights: &Path) -> Result<NetConfig, NetError> {
    let path = weights.with_file_name("net.json");
    let text = std::fs::read_to_string(&path).map_err(|source| NetError::Io {
        path: path.display().to_string(),
        source,
    })?;
    let config: NetConfig = serde_json::from_str(&text)
        .map_err(|e| NetError::data(path.display(), format!("not a network config: {e}")))?;
    config.validate()?;
    Ok(config)
}

/// One window's output: its index, disparity and peak probability on the window grid.
type WindowResult = (usize, Vec<f32>, Vec<f32>);

/// A model replica on one device.
struct Replica {
    device: Device,
    net: PsmNet,
    /// One store, or two for the model-parallel split (features, aggregation).
    stores: Vec<nn::VarStore>,
}

/// The network as a [`Matcher`].
pub struct NetMatcher {
    config: NetConfig,
    options: WindowOptions,
    replicas: Vec<Mutex<Replica>>,
}

impl std::fmt::Debug for NetMatcher {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("NetMatcher")
            .field("config", &self.config)
            .field("options", &self.options)
            .field("replicas", &self.replicas.len())
            .finish()
    }
}

fn check_devices(devices: &[Device], precision: Precision) -> Result<(), NetError> {
    if devices.is_empty() {
        return Err(NetError::InvalidConfig(
            "no device given to the net matcher".into(),
        ));
    }
    for d in devices {
        if let Device::Cuda(i) = d {
            let n = tch::Cuda::device_count();
            if *i as i64 >= n {
                return Err(NetError::InvalidConfig(format!(
                    "CUDA device {i} requested but {n} CUDA device(s) are available"
                )));
            }
        }
        if precision == Precision::F16 && !d.is_cuda() {
            return Err(NetError::InvalidConfig(
                "precision f16 is CUDA autocast and needs a CUDA device; use bf16 or f32 on CPU"
                    .into(),
            ));
        }
    }
    Ok(())
}

impl NetMatcher {
    /// Loads safetensors weights trained for `config` onto every device (one replica each;
    /// windows are spread round-robin across them).
    pub fn from_weights(
        path: &Path,
        config: NetConfig,
        devices: &[Device],
        options: WindowOptions,
    ) -> Result<Self, NetError> {
        if !path.is_file() {
            return Err(NetError::data(path.display(), "weights file not found"));
        }
        Self::build(config, devices, options, Init::Load(path))
    }

    /// Loads weights with the network config stored beside them (`net.json` in the same
    /// folder, as `dsmtiles train` writes it): what `--weights FILE` needs.
    pub fn from_weights_dir(
        weights: &Path,
        devices: &[Device],
        options: WindowOptions,
    ) -> Result<Self, NetError> {
        let config = config_beside(weights)?;
        Self::from_weights(weights, config, devices, options)
    }

    /// Randomly initialised weights (seeded, identical on every device): for tests and
    /// benchmarks, not for matching.
    pub fn with_random_weights(
        config: NetConfig,
        devices: &[Device],
        options: WindowOptions,
        seed: i64,
    ) -> Result<Self, NetError> {
        Self::build(config, devices, options, Init::Seed(seed))
    }

    fn build(
        config: NetConfig,
        devices: &[Device],
        options: WindowOptions,
        init: Init,
    ) -> Result<Self, NetError> {
        config.validate()?;
        check_devices(devices, options.precision)?;
        let mut replicas: Vec<Mutex<Replica>> = vec![];
        for &device in devices {
            let mut vs = nn::VarStore::new(device);
            let seed = match (init, replicas.first()) {
                (Init::Seed(seed), None) => Some(seed),
                _ => None,
            };
            let net = super::with_torch_rng(seed, || PsmNet::new(&vs.root(), &config))?;
            match (replicas.first(), init) {
                // Every replica copies the first one: identical weights on every device.
                (Some(first), _) => {
                    let first = first.lock().map_err(|_| {
                        NetError::InvalidInput("a model replica was poisoned".into())
                    })?;
                    vs.copy(&first.stores[0])
                        .map_err(NetError::torch("copying weights to another device"))?;
                }
                (None, Init::Load(path)) => {
                    vs.load(path).map_err(NetError::torch(format!(
                        "loading weights {} (trained for another configuration?)",
                        path.display()
                    )))?;
                }
                (None, Init::Seed(_)) => {}
            }
            if options.precision == Precision::Bf16 {
                vs.bfloat16();
            }
            replicas.push(Mutex::new(Replica {
                device,
                net,
                stores: vec![vs],
            }));
        }
        Ok(Self {
            config,
            options,
            replicas,
        })
    }

    pub fn config(&self) -> &NetConfig {
        &self.config
    }

    /// Saves the weights as safetensors (all stores of the first replica in one file).
    pub fn save_weights(&self, path: &Path) -> Result<(), NetError> {
        let first = self.replicas[0]
            .lock()
            .map_err(|_| NetError::InvalidInput("a model replica was poisoned".into()))?;
        let mut named: Vec<(String, Tensor)> = first
            .stores
            .iter()
            .flat_map(|vs| vs.variables().into_iter())
            .collect();
        named.sort_by(|a, b| a.0.cmp(&b.0));
        Tensor::write_safetensors(&named, path).map_err(NetError::torch(format!(
            "saving weights to {}",
            path.display()
        )))
    }

    /// The paper's model-parallel split on two devices: feature extraction on
    /// `features_device`, cost volume and 3-D aggregation on `aggregation_device` (one
    /// replica; windows run one after the other).
    pub fn from_weights_split(
        path: &Path,
        config: NetConfig,
        features_device: Device,
        aggregation_device: Device,
        options: WindowOptions,
    ) -> Result<Self, NetError> {
        if !path.is_file() {
            return Err(NetError::data(path.display(), "weights file not found"));
        }
        config.validate()?;
        check_devices(&[features_device, aggregation_device], options.precision)?;
        let mut stores = vec![
            nn::VarStore::new(features_device),
            nn::VarStore::new(aggregation_device),
        ];
        let net = super::with_torch_rng(None, || {
            PsmNet::new_split(&stores[0].root(), &stores[1].root(), &config)
        })?;
        for vs in &mut stores {
            vs.load(path).map_err(NetError::torch(format!(
                "loading weights {} (trained for another configuration?)",
                path.display()
            )))?;
            if options.precision == Precision::Bf16 {
                vs.bfloat16();
            }
        }
        Ok(Self {
            config,
            options,
            replicas: vec![Mutex::new(Replica {
                device: features_device,
                net,
                stores,
            })],
        })
    }

    pub fn options(&self) -> &WindowOptions {
        &self.options
    }

    /// The window side used for this matcher: `window_px` shrunk (by 16 px steps) until
    /// [`window_bytes`] fits the memory budget.
    pub fn window_size(&self, width: usize, height: usize) -> Result<(usize, usize), NetError> {
        let d = self.config.max_disparity;
        let mut w = (self.options.window_px / 16 * 16)
            .max(16)
            .min(width.div_ceil(16) * 16);
        let mut h = (self.options.window_px / 16 * 16)
            .max(16)
            .min(height.div_ceil(16) * 16);
        while window_bytes(d, w, h) > self.options.memory_budget_bytes {
            if w <= 16 && h <= 16 {
                return Err(NetError::InvalidConfig(format!(
                    "memory budget {} bytes is too small for even a 16×16 window at max disparity {d} \
                     ({} bytes needed)",
                    self.options.memory_budget_bytes,
                    window_bytes(d, 16, 16)
                )));
            }
            if w >= h {
                w = (w / 2 / 16 * 16).max(16);
            } else {
                h = (h / 2 / 16 * 16).max(16);
            }
        }
        Ok((w, h))
    }

    /// Runs the network on one window of the prepared pair: disparity and peak probability
    /// on the window's grid (`len_x × len_y`).
    fn infer_window(
        &self,
        replica: &Replica,
        pair: &PreparedPair,
        sx: &Span,
        sy: &Span,
    ) -> Result<(Vec<f32>, Vec<f32>), NetError> {
        let cut = |src: &[f32]| {
            let mut out = vec![0.0f32; sx.len * sy.len];
            for wy in 0..sy.len {
                let y = sy.start + wy;
                if y >= pair.height {
                    break;
                }
                for wx in 0..sx.len {
                    let x = sx.start + wx;
                    if x >= pair.width {
                        break;
                    }
                    out[wy * sx.len + wx] = src[y * pair.width + x];
                }
            }
            out
        };
        let shape = [1, 1, sy.len as i64, sx.len as i64];
        let kind = match self.options.precision {
            Precision::Bf16 => Kind::BFloat16,
            _ => Kind::Float,
        };
        let to_input = |v: Vec<f32>| {
            Tensor::from_slice(&v)
                .view(shape)
                .to_device(replica.device)
                .to_kind(kind)
        };
        let (l, r) = (to_input(cut(&pair.reference)), to_input(cut(&pair.target)));
        let autocast = self.options.precision == Precision::F16 && replica.device.is_cuda();
        let reg =
            tch::no_grad(|| tch::autocast(autocast, || replica.net.forward_infer(&l, &r, false)))?;
        let to_vec = |t: &Tensor| -> Result<Vec<f32>, NetError> {
            Vec::<f32>::try_from(t.to_kind(Kind::Float).to_device(Device::Cpu).flatten(0, -1))
                .map_err(NetError::torch("reading the network's output"))
        };
        Ok((to_vec(&reg.disparity)?, to_vec(&reg.peak_probability)?))
    }

    /// Network disparity and peak probability of a whole prepared pair, windowed and
    /// stitched: each output pixel comes from the window whose core holds it.
    pub fn infer_prepared(
        &self,
        pair: &PreparedPair,
        levels: usize,
    ) -> Result<(Vec<f32>, Vec<f32>), NetError> {
        let (win_w, win_h) = self.window_size(pair.width, pair.height)?;
        let m = self.options.overlap_px;
        let xs = plan_axis(pair.width, win_w, m + levels, m);
        let ys = plan_axis(pair.height, win_h, m, m);
        let windows: Vec<(Span, Span)> = ys
            .iter()
            .flat_map(|sy| xs.iter().map(move |sx| (*sx, *sy)))
            .collect();
        tracing::debug!(
            windows = windows.len(),
            win_w,
            win_h,
            replicas = self.replicas.len(),
            "net matcher windows"
        );
        let n = self.replicas.len();
        let results: Vec<Result<Vec<WindowResult>, NetError>> = std::thread::scope(|scope| {
            let handles: Vec<_> = self
                .replicas
                .iter()
                .enumerate()
                .map(|(k, replica)| {
                    let windows = &windows;
                    scope.spawn(move || {
                        let replica = replica.lock().map_err(|_| {
                            NetError::InvalidInput(
                                "a model replica was poisoned by an earlier panic".into(),
                            )
                        })?;
                        let mut done = vec![];
                        for (i, (sx, sy)) in windows.iter().enumerate().skip(k).step_by(n) {
                            let (d, p) = self.infer_window(&replica, pair, sx, sy)?;
                            done.push((i, d, p));
                        }
                        Ok(done)
                    })
                })
                .collect();
            handles
                .into_iter()
                .map(|h| {
                    h.join().unwrap_or_else(|_| {
                        Err(NetError::InvalidInput(
                            "a net matcher worker panicked".into(),
                        ))
                    })
                })
                .collect()
        });
        let mut disparity = vec![f32::NAN; pair.width * pair.height];
        let mut peak = vec![0.0f32; pair.width * pair.height];
        for result in results {
            for (i, d, p) in result? {
                let (sx, sy) = windows[i];
                for y in sy.core_start..sy.core_end {
                    for x in sx.core_start..sx.core_end {
                        let wi = (y - sy.start) * sx.len + (x - sx.start);
                        disparity[y * pair.width + x] = d[wi];
                        peak[y * pair.width + x] = p[wi];
                    }
                }
            }
        }
        Ok((disparity, peak))
    }
}

impl Matcher for NetMatcher {
    fn name(&self) -> &str {
        "net"
    }

    /// A range wider than the network's is searched in overlapping chunks of its width;
    /// each pixel keeps the chunk whose answer is the most confident away from the chunk's
    /// own edges (a soft-argmin pressed against an edge means the match lies beyond it).
    fn match_pair(
        &self,
        pair: &RectifiedPair,
        range: DisparityRange,
    ) -> Result<DisparityMap, MatchError> {
        validate_input(pair, range)?;
        let chunks = range_chunks(range, self.config.max_disparity as i32);
        let mut merged: Option<DisparityMap> = None;
        for chunk in &chunks {
            let part = self.match_range(pair, *chunk)?;
            let Some(best) = merged.as_mut() else {
                merged = Some(part);
                continue;
            };
            let edge = |d: f32, c: &DisparityRange, lo: bool| {
                if lo {
                    c.min_px > range.min_px && d < (c.min_px + CHUNK_EDGE_PX) as f32
                } else {
                    c.max_px < range.max_px && d > (c.max_px - CHUNK_EDGE_PX) as f32
                }
            };
            for i in 0..part.disparity_px.data.len() {
                let (d, conf) = (part.disparity_px.data[i], part.confidence.data[i]);
                if !d.is_finite() || edge(d, chunk, true) || edge(d, chunk, false) {
                    continue;
                }
                if conf > best.confidence.data[i] || !best.disparity_px.data[i].is_finite() {
                    best.disparity_px.data[i] = d;
                    best.confidence.data[i] = conf;
                }
            }
        }
        merged.ok_or(MatchError::Matcher {
            matcher: "net".into(),
            message: "empty disparity range".into(),
        })
    }
}

/// Chunks closer than this to a chunk's inner edge are not trusted (pixels).
const CHUNK_EDGE_PX: i32 = 2;

/// `range` cut into ranges of at most `levels` disparities overlapping by a quarter.
pub fn range_chunks(range: DisparityRange, levels: i32) -> Vec<DisparityRange> {
    if range.levels() as i32 <= levels {
        return vec![range];
    }
    let step = (levels * 3 / 4).max(1);
    let mut chunks = vec![];
    let mut min_px = range.min_px;
    loop {
        let max_px = (min_px + levels - 1).min(range.max_px);
        chunks.push(DisparityRange {
            min_px: (max_px - levels + 1).max(range.min_px),
            max_px,
        });
        if max_px == range.max_px {
            return chunks;
        }
        min_px += step;
    }
}

impl NetMatcher {
    /// One network pass over a range of at most the network's width.
    fn match_range(
        &self,
        pair: &RectifiedPair,
        range: DisparityRange,
    ) -> Result<DisparityMap, MatchError> {
        let as_match_error = |e: NetError| MatchError::Matcher {
            matcher: "net".into(),
            message: e.to_string(),
        };
        let mapping = RangeMapping::new(range, self.config.max_disparity)?;
        let prepared = prepare_pair(pair, &mapping);
        let (d_net, peak) = self
            .infer_prepared(&prepared, mapping.levels)
            .map_err(as_match_error)?;
        let (w, h) = (prepared.width, prepared.height);
        let mut disparity = Image::filled(w, h, f32::NAN);
        let mut confidence = Image::filled(w, h, 0.0f32);
        let max_net = (mapping.levels - 1) as f32;
        for y in 0..h {
            for x in 0..w {
                let xp = mapping.prepared_column(x, w);
                let i = y * w + xp;
                let dn = d_net[i];
                if !prepared.reference_valid[i] || !dn.is_finite() || dn > max_net + 0.5 {
                    continue;
                }
                // The matched target pixel must hold data.
                let xt = (xp as f32 - dn).round();
                if xt < 0.0 || !prepared.target_valid[y * w + xt as usize] {
                    continue;
                }
                *disparity.get_mut(x, y) = mapping.to_pipeline(dn.min(max_net));
                *confidence.get_mut(x, y) = peak[i].clamp(0.0, 1.0);
            }
        }
        Ok(DisparityMap {
            disparity_px: disparity,
            confidence,
        })
    }
}
