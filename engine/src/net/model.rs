//! The whole network: FeX on both images, cost volume, aggregation, regression.

use tch::nn::{self, ModuleT};
use tch::{Device, Tensor};

use super::config::NetConfig;
use super::cost_volume::concat_volume;
use super::features::FeatureExtraction;
use super::hourglass::{CostHead, Hourglass, PreHourglass};
use super::regression::{regress, soft_argmin, upsample_cost, Regression};
use super::NetError;

/// The paper's PSMNet-derived stereo network.
#[derive(Debug)]
pub struct PsmNet {
    config: NetConfig,
    features: FeatureExtraction,
    pre: PreHourglass,
    hourglasses: [Hourglass; 3],
    heads: [CostHead; 3],
    /// Where the cost volume and the 3-D stages run (the features' device unless split).
    aggregation_device: Device,
}

impl PsmNet {
    /// Builds the network's variables under `p` (use `vs.root()`).
    pub fn new(p: &nn::Path, config: &NetConfig) -> Result<Self, NetError> {
        Self::new_split(p, p, config)
    }

    /// The paper's model-parallel split: feature extraction with its variables under
    /// `features` (e.g. `vs_gpu0.root()`), cost volume and 3-D aggregation under
    /// `aggregation` (e.g. `vs_gpu1.root()`); the features cross devices once per image.
    /// Variable names are those of [`PsmNet::new`], so one weights file loads into both
    /// stores (`VarStore::load` reads the variables each store holds).
    pub fn new_split(
        features: &nn::Path,
        aggregation: &nn::Path,
        config: &NetConfig,
    ) -> Result<Self, NetError> {
        config.validate()?;
        let c = config.width(32);
        let p = aggregation;
        let hg = |i: usize| Hourglass::new(p / "hourglass" / i, c);
        let head = |i: usize| CostHead::new(p / "head" / i, c);
        Ok(Self {
            config: config.clone(),
            features: FeatureExtraction::new(features / "features", config),
            pre: PreHourglass::new(p / "pre_hourglass", 2 * c, c),
            hourglasses: [hg(0), hg(1), hg(2)],
            heads: [head(0), head(1), head(2)],
            aggregation_device: aggregation.device(),
        })
    }

    pub fn config(&self) -> &NetConfig {
        &self.config
    }

    /// Checks `(B, 1, H, W)` inputs of one size with `H`, `W` multiples of 16.
    pub fn check_input(&self, left: &Tensor, right: &Tensor) -> Result<(), NetError> {
        let (ls, rs) = (left.size(), right.size());
        if ls != rs {
            return Err(NetError::InvalidInput(format!(
                "left is {ls:?} but right is {rs:?}"
            )));
        }
        if ls.len() != 4 || ls[1] != 1 {
            return Err(NetError::InvalidInput(format!(
                "input is {ls:?}, expected (batch, 1, height, width)"
            )));
        }
        if ls[2] < 16 || ls[3] < 16 || ls[2] % 16 != 0 || ls[3] % 16 != 0 {
            return Err(NetError::InvalidInput(format!(
                "input is {}×{} (w×h); width and height must be multiples of 16",
                ls[3], ls[2]
            )));
        }
        Ok(())
    }

    /// The three low-resolution cost volumes `(B, 1, D/4, H/4, W/4)`, each refining the last.
    fn costs(&self, left: &Tensor, right: &Tensor, train: bool) -> [Tensor; 3] {
        let to_agg = |t: Tensor| t.to_device(self.aggregation_device);
        let fl = to_agg(self.features.forward_t(left, train));
        let fr = to_agg(self.features.forward_t(right, train));
        let volume = concat_volume(&fl, &fr, self.config.levels_quarter());
        let cost0 = self.pre.forward_t(&volume, train);
        let [h1, h2, h3] = &self.hourglasses;
        let o1 = h1.forward(&cost0, None, None, train);
        let out1 = &o1.out + &cost0;
        let o2 = h2.forward(&out1, Some(&o1.pre), Some(&o1.post), train);
        let out2 = &o2.out + &cost0;
        let o3 = h3.forward(&out2, Some(&o1.pre), Some(&o2.post), train);
        let out3 = &o3.out + &cost0;
        let [k1, k2, k3] = &self.heads;
        let cost1 = k1.forward_t(&out1, train);
        let cost2 = k2.forward_t(&out2, train) + &cost1;
        let cost3 = k3.forward_t(&out3, train) + &cost2;
        [cost1, cost2, cost3]
    }

    fn full_size(&self, left: &Tensor) -> (i64, i64, i64) {
        let s = left.size();
        (self.config.max_disparity, s[2], s[3])
    }

    /// Training pass (batch norm in training mode): the three disparities `(B, H, W)` for
    /// intermediate supervision.
    pub fn forward_train(&self, left: &Tensor, right: &Tensor) -> Result<[Tensor; 3], NetError> {
        self.check_input(left, right)?;
        let (d, h, w) = self.full_size(left);
        let costs = self.costs(left, right, true);
        Ok(costs.map(|c| soft_argmin(&upsample_cost(&c, d, h, w))))
    }

    /// Inference pass (batch norm in eval mode, no gradients kept by the caller's choice):
    /// only the final regression, with confidences and optionally the probability volume.
    pub fn forward_infer(
        &self,
        left: &Tensor,
        right: &Tensor,
        keep_volume: bool,
    ) -> Result<Regression, NetError> {
        self.check_input(left, right)?;
        let (d, h, w) = self.full_size(left);
        let [_, _, cost3] = self.costs(left, right, false);
        Ok(regress(&upsample_cost(&cost3, d, h, w), keep_volume))
    }

    /// All three regressions in eval mode (for evaluation of every supervised output).
    pub fn forward_eval(&self, left: &Tensor, right: &Tensor) -> Result<[Tensor; 3], NetError> {
        self.check_input(left, right)?;
        let (d, h, w) = self.full_size(left);
        let costs = self.costs(left, right, false);
        Ok(costs.map(|c| soft_argmin(&upsample_cost(&c, d, h, w))))
    }
}

/// Number of trainable parameters (batch-norm running statistics excluded, as PyTorch's
/// `sum(p.numel() for p in model.parameters())`).
pub fn parameter_count(vs: &nn::VarStore) -> i64 {
    vs.trainable_variables()
        .iter()
        .map(|t| t.numel() as i64)
        .sum()
}
