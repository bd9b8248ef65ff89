//! Convolution + batch-norm building blocks shared by the 2-D and 3-D stages.

use tch::nn::{self, ModuleT};
use tch::Tensor;

/// PSMNet's initialisation: normal with std sqrt(2 / (k·k·out)) for convolutions.
fn conv_init(kernel_elems: i64, out: i64) -> nn::Init {
    nn::Init::Randn {
        mean: 0.0,
        stdev: (2.0 / (kernel_elems * out) as f64).sqrt(),
    }
}

fn bn_config() -> nn::BatchNormConfig {
    nn::BatchNormConfig {
        ws_init: nn::Init::Const(1.0),
        bs_init: nn::Init::Const(0.0),
        ..Default::default()
    }
}

/// Options of one convolution (padding keeps the size at stride 1: `dilation·(k−1)/2`).
#[derive(Debug, Clone, Copy)]
pub struct ConvSpec {
    pub kernel: i64,
    pub stride: i64,
    pub dilation: i64,
    pub groups: i64,
}

impl ConvSpec {
    pub fn k(kernel: i64) -> Self {
        Self {
            kernel,
            stride: 1,
            dilation: 1,
            groups: 1,
        }
    }
    pub fn stride(self, stride: i64) -> Self {
        Self { stride, ..self }
    }
    pub fn dilation(self, dilation: i64) -> Self {
        Self { dilation, ..self }
    }
    pub fn groups(self, groups: i64) -> Self {
        Self { groups, ..self }
    }
    fn config(&self) -> nn::ConvConfig {
        nn::ConvConfig {
            stride: self.stride,
            padding: self.dilation * (self.kernel - 1) / 2,
            dilation: self.dilation,
            groups: self.groups,
            bias: false,
            ..Default::default()
        }
    }
}

/// A bias-free 2-D convolution (used alone as PSMNet's last FeX layer).
pub fn conv2d(p: nn::Path, cin: i64, cout: i64, spec: ConvSpec) -> nn::Conv2D {
    let mut c = spec.config();
    c.ws_init = conv_init(spec.kernel * spec.kernel, cout);
    nn::conv2d(p, cin, cout, spec.kernel, c)
}

/// A bias-free 3-D convolution (the heads' last layer).
pub fn conv3d(p: nn::Path, cin: i64, cout: i64, spec: ConvSpec) -> nn::Conv3D {
    let mut c = spec.config();
    c.ws_init = conv_init(spec.kernel.pow(3), cout);
    nn::conv3d(p, cin, cout, spec.kernel, c)
}

/// Convolution (no bias) followed by batch normalisation, 2-D.
#[derive(Debug)]
pub struct ConvBn2d {
    conv: nn::Conv2D,
    bn: nn::BatchNorm,
}

impl ConvBn2d {
    pub fn new(p: nn::Path, cin: i64, cout: i64, spec: ConvSpec) -> Self {
        Self {
            conv: conv2d(&p / "conv", cin, cout, spec),
            bn: nn::batch_norm2d(&p / "bn", cout, bn_config()),
        }
    }
}

impl ModuleT for ConvBn2d {
    fn forward_t(&self, xs: &Tensor, train: bool) -> Tensor {
        self.bn.forward_t(&xs.apply(&self.conv), train)
    }
}

/// Convolution (no bias) followed by batch normalisation, 3-D.
#[derive(Debug)]
pub struct ConvBn3d {
    conv: nn::Conv3D,
    bn: nn::BatchNorm,
}

impl ConvBn3d {
    pub fn new(p: nn::Path, cin: i64, cout: i64, spec: ConvSpec) -> Self {
        Self {
            conv: conv3d(&p / "conv", cin, cout, spec),
            bn: nn::batch_norm3d(&p / "bn", cout, bn_config()),
        }
    }
}

impl ModuleT for ConvBn3d {
    fn forward_t(&self, xs: &Tensor, train: bool) -> Tensor {
        self.bn.forward_t(&xs.apply(&self.conv), train)
    }
}

/// Transposed 3-D convolution (stride 2, doubling each dimension) + batch norm.
#[derive(Debug)]
pub struct DeconvBn3d {
    deconv: nn::ConvTranspose3D,
    bn: nn::BatchNorm,
}

impl DeconvBn3d {
    pub fn new(p: nn::Path, cin: i64, cout: i64) -> Self {
        let c = nn::ConvTransposeConfig {
            stride: 2,
            padding: 1,
            output_padding: 1,
            bias: false,
            ws_init: conv_init(27, cout),
            ..Default::default()
        };
        Self {
            deconv: nn::conv_transpose3d(&p / "deconv", cin, cout, 3, c),
            bn: nn::batch_norm3d(&p / "bn", cout, bn_config()),
        }
    }
}

impl ModuleT for DeconvBn3d {
    fn forward_t(&self, xs: &Tensor, train: bool) -> Tensor {
        self.bn.forward_t(&xs.apply(&self.deconv), train)
    }
}
