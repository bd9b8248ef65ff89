//! Feature extraction (FeX), shared between the two images: initial convolutions, residual
//! block stacks down to 1/4 resolution, a context stage (SPP or Crosshair pooling), and the
//! fusion convolutions giving `width(32)` channels per pixel.

use tch::nn::{self, ModuleT};
use tch::Tensor;

use super::config::{FexVariant, NetConfig, Upsampling};
use super::layers::{conv2d, ConvBn2d, ConvSpec};

/// ResNet basic block as in PSMNet: conv-BN-ReLU-conv-BN plus the shortcut (no ReLU after the
/// sum, like the reference code).
#[derive(Debug)]
struct BasicBlock {
    conv1: ConvBn2d,
    conv2: ConvBn2d,
    shortcut: Option<ConvBn2d>,
}

impl BasicBlock {
    fn new(p: nn::Path, cin: i64, cout: i64, stride: i64, dilation: i64) -> Self {
        let spec = ConvSpec::k(3).dilation(dilation);
        Self {
            conv1: ConvBn2d::new(&p / "conv1", cin, cout, spec.stride(stride)),
            conv2: ConvBn2d::new(&p / "conv2", cout, cout, spec),
            shortcut: (stride != 1 || cin != cout)
                .then(|| ConvBn2d::new(&p / "shortcut", cin, cout, ConvSpec::k(1).stride(stride))),
        }
    }
}

impl ModuleT for BasicBlock {
    fn forward_t(&self, xs: &Tensor, train: bool) -> Tensor {
        let out = self.conv1.forward_t(xs, train).relu();
        let out = self.conv2.forward_t(&out, train);
        match &self.shortcut {
            Some(s) => out + s.forward_t(xs, train),
            None => out + xs,
        }
    }
}

/// ResNeXt block: 1×1 reduce, grouped 3×3 (cardinality groups), 1×1 expand, plus shortcut.
/// The bottleneck keeps the block's width (ResNeXt's "C groups of width w" with C·w = width).
#[derive(Debug)]
struct ResnextBlock {
    reduce: ConvBn2d,
    grouped: ConvBn2d,
    expand: ConvBn2d,
    shortcut: Option<ConvBn2d>,
}

impl ResnextBlock {
    fn new(p: nn::Path, cin: i64, cout: i64, stride: i64, dilation: i64, groups: i64) -> Self {
        let grouped = ConvSpec::k(3)
            .stride(stride)
            .dilation(dilation)
            .groups(groups);
        Self {
            reduce: ConvBn2d::new(&p / "reduce", cin, cout, ConvSpec::k(1)),
            grouped: ConvBn2d::new(&p / "grouped", cout, cout, grouped),
            expand: ConvBn2d::new(&p / "expand", cout, cout, ConvSpec::k(1)),
            shortcut: (stride != 1 || cin != cout)
                .then(|| ConvBn2d::new(&p / "shortcut", cin, cout, ConvSpec::k(1).stride(stride))),
        }
    }
}

impl ModuleT for ResnextBlock {
    fn forward_t(&self, xs: &Tensor, train: bool) -> Tensor {
        let out = self.reduce.forward_t(xs, train).relu();
        let out = self.grouped.forward_t(&out, train).relu();
        let out = self.expand.forward_t(&out, train);
        match &self.shortcut {
            Some(s) => out + s.forward_t(xs, train),
            None => out + xs,
        }
    }
}

/// One stack of `count` residual blocks; the first one changes width/stride.
fn block_stack(
    p: nn::Path,
    config: &NetConfig,
    (cin, cout): (i64, i64),
    count: i64,
    stride: i64,
    dilation: i64,
) -> nn::SequentialT {
    let mut seq = nn::seq_t();
    for i in 0..count {
        let (ci, s) = if i == 0 { (cin, stride) } else { (cout, 1) };
        let q = &p / i;
        seq = match config.fex {
            FexVariant::ResnextSpp => seq.add(ResnextBlock::new(
                q,
                ci,
                cout,
                s,
                dilation,
                config.resnext_cardinality,
            )),
            _ => seq.add(BasicBlock::new(q, ci, cout, s, dilation)),
        };
    }
    seq
}

/// The shape of one pooling window, in feature pixels.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PoolShape {
    /// `s × s` squares (SPP).
    Square(i64),
    /// Full-width bands `s` rows high (Crosshair, horizontal bands).
    HorizontalBand(i64),
    /// Full-height bands `s` columns wide (Crosshair, vertical bands).
    VerticalBand(i64),
}

impl PoolShape {
    /// Kernel `(kh, kw)` for an `h × w` map, clamped to the map (a pool larger than the map
    /// becomes global pooling along that axis).
    pub fn kernel(self, h: i64, w: i64) -> (i64, i64) {
        match self {
            PoolShape::Square(s) => (s.min(h), s.min(w)),
            PoolShape::HorizontalBand(s) => (s.min(h), w),
            PoolShape::VerticalBand(s) => (h, s.min(w)),
        }
    }
}

/// Average pool, 1×1 conv-BN-ReLU, upsample back to the input size.
#[derive(Debug)]
struct PoolBranch {
    shape: PoolShape,
    conv: ConvBn2d,
    upsampling: Upsampling,
}

impl ModuleT for PoolBranch {
    fn forward_t(&self, xs: &Tensor, train: bool) -> Tensor {
        let (_, _, h, w) = xs.size4().unwrap_or((0, 0, 0, 0));
        let (kh, kw) = self.shape.kernel(h, w);
        let pooled = xs.avg_pool2d([kh, kw], [kh, kw], [0, 0], false, true, None);
        let out = self.conv.forward_t(&pooled, train).relu();
        upsample2d(&out, h, w, self.upsampling)
    }
}

/// Resizes a feature map `(B, C, h', w')` to `h × w`.
pub fn upsample2d(xs: &Tensor, h: i64, w: i64, mode: Upsampling) -> Tensor {
    match mode {
        Upsampling::Bilinear => xs.upsample_bilinear2d([h, w], false, None, None),
        Upsampling::Bicubic => xs.upsample_bicubic2d([h, w], false, None, None),
    }
}

/// The FeX module: `(B, 1, H, W)` → `(B, width(32), H/4, W/4)`.
#[derive(Debug)]
pub struct FeatureExtraction {
    first: nn::SequentialT,
    stack0: nn::SequentialT,
    stack1: nn::SequentialT,
    stack2: nn::SequentialT,
    stack3: nn::SequentialT,
    branches: Vec<PoolBranch>,
    fuse: ConvBn2d,
    out: nn::Conv2D,
}

impl FeatureExtraction {
    pub fn new(p: nn::Path, config: &NetConfig) -> Self {
        let (c32, c64, c128) = (config.width(32), config.width(64), config.width(128));
        let mut first = nn::seq_t();
        for (i, (cin, stride)) in [(1, 2), (c32, 1), (c32, 1)].into_iter().enumerate() {
            first = first
                .add(ConvBn2d::new(
                    &p / "initial" / i,
                    cin,
                    c32,
                    ConvSpec::k(3).stride(stride),
                ))
                .add_fn(|x| x.relu());
        }
        let [b0, b1, b2, b3] = config.blocks;
        let stack0 = block_stack(&p / "stack0", config, (c32, c32), b0, 1, 1);
        let stack1 = block_stack(&p / "stack1", config, (c32, c64), b1, 2, 1);
        let stack2 = block_stack(&p / "stack2", config, (c64, c128), b2, 1, 1);
        let stack3 = block_stack(&p / "stack3", config, (c128, c128), b3, 1, 2);
        let branches = pool_branches(&p / "context", config, c128);
        let context_channels: i64 = branches.len() as i64 * branch_width(config);
        let fuse = ConvBn2d::new(
            &p / "fuse",
            c64 + c128 + context_channels,
            c128,
            ConvSpec::k(3),
        );
        let out = conv2d(&p / "out", c128, c32, ConvSpec::k(1));
        Self {
            first,
            stack0,
            stack1,
            stack2,
            stack3,
            branches,
            fuse,
            out,
        }
    }
}

/// Channels of one context branch: 32 per SPP level; Crosshair splits the 32 between the
/// horizontal and the vertical band of each scale, so both variants feed the same fusion.
fn branch_width(config: &NetConfig) -> i64 {
    match config.fex {
        FexVariant::ResnetCrosshair => config.width(32) / 2,
        _ => config.width(32),
    }
}

fn pool_branches(p: nn::Path, config: &NetConfig, cin: i64) -> Vec<PoolBranch> {
    let shapes: Vec<PoolShape> = match config.fex {
        FexVariant::ResnetCrosshair => config
            .pool_sizes
            .iter()
            .flat_map(|&s| [PoolShape::HorizontalBand(s), PoolShape::VerticalBand(s)])
            .collect(),
        _ => config
            .pool_sizes
            .iter()
            .map(|&s| PoolShape::Square(s))
            .collect(),
    };
    let width = branch_width(config);
    shapes
        .into_iter()
        .enumerate()
        .map(|(i, shape)| PoolBranch {
            shape,
            conv: ConvBn2d::new(&p / i, cin, width, ConvSpec::k(1)),
            upsampling: config.upsampling,
        })
        .collect()
}

impl ModuleT for FeatureExtraction {
    fn forward_t(&self, xs: &Tensor, train: bool) -> Tensor {
        let x = self.first.forward_t(xs, train);
        let x = self.stack0.forward_t(&x, train);
        let raw = self.stack1.forward_t(&x, train);
        let x = self.stack2.forward_t(&raw, train);
        let skip = self.stack3.forward_t(&x, train);
        // PSMNet's order: the two skips, then the context levels from the smallest pool up.
        let mut parts = vec![raw, skip.shallow_clone()];
        parts.extend(
            self.branches
                .iter()
                .rev()
                .map(|b| b.forward_t(&skip, train)),
        );
        let fused = self.fuse.forward_t(&Tensor::cat(&parts, 1), train).relu();
        fused.apply(&self.out)
    }
}
