//! 3-D aggregation: the pre-hourglass block, PSMNet's stacked hourglasses and the heads that
//! turn each hourglass output into a one-channel cost volume.

use tch::nn::{self, ModuleT};
use tch::Tensor;

use super::layers::{conv3d, ConvBn3d, ConvSpec, DeconvBn3d};

/// Four 3×3×3 convolutions: two from the volume's channels to `c`, then two more whose
/// output is added back (PSMNet's `dres0` and `dres1`).
#[derive(Debug)]
pub struct PreHourglass {
    a: ConvBn3d,
    b: ConvBn3d,
    c: ConvBn3d,
    d: ConvBn3d,
}

impl PreHourglass {
    pub fn new(p: nn::Path, cin: i64, c: i64) -> Self {
        let k = ConvSpec::k(3);
        Self {
            a: ConvBn3d::new(&p / "a", cin, c, k),
            b: ConvBn3d::new(&p / "b", c, c, k),
            c: ConvBn3d::new(&p / "c", c, c, k),
            d: ConvBn3d::new(&p / "d", c, c, k),
        }
    }
}

impl ModuleT for PreHourglass {
    fn forward_t(&self, xs: &Tensor, train: bool) -> Tensor {
        let x = self.a.forward_t(xs, train).relu();
        let x0 = self.b.forward_t(&x, train).relu();
        let x = self.c.forward_t(&x0, train).relu();
        self.d.forward_t(&x, train) + x0
    }
}

/// One hourglass: two stride-2 encoders (1/4 → 1/8 → 1/16 of the input) and two transposed
/// convolutions back, with PSMNet's skips between successive hourglasses.
#[derive(Debug)]
pub struct Hourglass {
    conv_a: ConvBn3d,
    conv_b: ConvBn3d,
    conv_c: ConvBn3d,
    conv_d: ConvBn3d,
    deconv_e: DeconvBn3d,
    deconv_f: DeconvBn3d,
}

/// What an hourglass hands on: its output and its 1/8-resolution `pre` and `post` maps.
pub struct HourglassOut {
    pub out: Tensor,
    pub pre: Tensor,
    pub post: Tensor,
}

impl Hourglass {
    pub fn new(p: nn::Path, c: i64) -> Self {
        let k = ConvSpec::k(3);
        Self {
            conv_a: ConvBn3d::new(&p / "conv_a", c, 2 * c, k.stride(2)),
            conv_b: ConvBn3d::new(&p / "conv_b", 2 * c, 2 * c, k),
            conv_c: ConvBn3d::new(&p / "conv_c", 2 * c, 2 * c, k.stride(2)),
            conv_d: ConvBn3d::new(&p / "conv_d", 2 * c, 2 * c, k),
            deconv_e: DeconvBn3d::new(&p / "deconv_e", 2 * c, 2 * c),
            deconv_f: DeconvBn3d::new(&p / "deconv_f", 2 * c, c),
        }
    }

    /// `presqu` / `postsqu`: the earlier hourglasses' 1/8 maps (PSMNet wiring: the second and
    /// third hourglass get the first one's `pre` and the previous one's `post`).
    pub fn forward(
        &self,
        xs: &Tensor,
        presqu: Option<&Tensor>,
        postsqu: Option<&Tensor>,
        train: bool,
    ) -> HourglassOut {
        let out = self.conv_a.forward_t(xs, train).relu();
        let pre = self.conv_b.forward_t(&out, train);
        let pre = match postsqu {
            Some(p) => (pre + p).relu(),
            None => pre.relu(),
        };
        let out = self.conv_c.forward_t(&pre, train).relu();
        let out = self.conv_d.forward_t(&out, train).relu();
        let up = self.deconv_e.forward_t(&out, train);
        let post = match presqu {
            Some(p) => (up + p).relu(),
            None => (up + &pre).relu(),
        };
        let out = self.deconv_f.forward_t(&post, train);
        HourglassOut { out, pre, post }
    }
}

/// conv-BN-ReLU then a 3×3×3 convolution to one channel: a cost per disparity level.
#[derive(Debug)]
pub struct CostHead {
    conv: ConvBn3d,
    to_cost: nn::Conv3D,
}

impl CostHead {
    pub fn new(p: nn::Path, c: i64) -> Self {
        Self {
            conv: ConvBn3d::new(&p / "conv", c, c, ConvSpec::k(3)),
            to_cost: conv3d(&p / "to_cost", c, 1, ConvSpec::k(3)),
        }
    }
}

impl ModuleT for CostHead {
    fn forward_t(&self, xs: &Tensor, train: bool) -> Tensor {
        self.conv.forward_t(xs, train).relu().apply(&self.to_cost)
    }
}
