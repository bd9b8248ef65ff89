//! The network's configuration: one serde struct.

use serde::{Deserialize, Serialize};

use super::NetError;

/// Which feature-extraction (FeX) module to build (the paper's three variants).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum FexVariant {
    /// ResNet basic blocks + square spatial pyramid pooling (the paper's choice).
    #[default]
    ResnetSpp,
    /// ResNeXt (grouped) residual blocks + square spatial pyramid pooling.
    ResnextSpp,
    /// ResNet basic blocks + Crosshair pooling (full-width and full-height bands).
    ResnetCrosshair,
}

/// Interpolation used to bring pooled context back to the feature resolution.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Upsampling {
    #[default]
    Bilinear,
    Bicubic,
}

/// Everything that decides the network's shape. Weights are only valid for the config they
/// were trained with, so this is stored next to them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct NetConfig {
    /// Disparities searched: `0 <= d < max_disparity`, a multiple of 16 (the cost volume has
    /// `max_disparity / 4` levels and the hourglasses halve it twice).
    pub max_disparity: i64,
    pub fex: FexVariant,
    /// Context pooling sizes at 1/4 resolution, in feature pixels (PSMNet: 64, 32, 16, 8;
    /// the paper's table lists 64, 32, 32, 32). Clamped to the feature map's size.
    pub pool_sizes: Vec<i64>,
    pub upsampling: Upsampling,
    /// Scales every channel count (1.0 = the paper's widths) for compact models.
    pub width_multiplier: f64,
    /// Residual blocks per FeX stack (32 ch, 64 ch stride 2, 128 ch, 128 ch dilation 2).
    /// The paper and PSMNet: 3, 16, 3, 3.
    pub blocks: [i64; 4],
    /// Groups of the ResNeXt variant's 3×3 convolutions.
    pub resnext_cardinality: i64,
}

impl Default for NetConfig {
    fn default() -> Self {
        Self {
            max_disparity: 352,
            fex: FexVariant::ResnetSpp,
            pool_sizes: vec![64, 32, 16, 8],
            upsampling: Upsampling::Bilinear,
            width_multiplier: 1.0,
            blocks: [3, 16, 3, 3],
            resnext_cardinality: 8,
        }
    }
}

impl NetConfig {
    /// A very small configuration for tests and CPU experiments.
    pub fn tiny() -> Self {
        Self {
            max_disparity: 32,
            pool_sizes: vec![8, 4, 2],
            width_multiplier: 0.25,
            blocks: [1, 1, 1, 1],
            resnext_cardinality: 2,
            ..Self::default()
        }
    }

    /// `base` channels scaled by the width multiplier, at least 1 (and a multiple of the
    /// ResNeXt cardinality for that variant).
    pub fn width(&self, base: i64) -> i64 {
        let scaled = ((base as f64) * self.width_multiplier).round().max(1.0) as i64;
        if self.fex == FexVariant::ResnextSpp {
            let g = self.resnext_cardinality.max(1);
            ((scaled + g - 1) / g) * g
        } else {
            scaled
        }
    }

    /// Cost-volume levels at 1/4 resolution.
    pub fn levels_quarter(&self) -> i64 {
        self.max_disparity / 4
    }

    pub fn validate(&self) -> Result<(), NetError> {
        let bad = |m: String| Err(NetError::InvalidConfig(m));
        if self.max_disparity < 16 || self.max_disparity % 16 != 0 {
            return bad(format!(
                "max_disparity = {} must be a positive multiple of 16",
                self.max_disparity
            ));
        }
        if self.pool_sizes.is_empty() || self.pool_sizes.iter().any(|&p| p < 1) {
            return bad(format!(
                "pool_sizes = {:?} must be a non-empty list of sizes >= 1",
                self.pool_sizes
            ));
        }
        if !(self.width_multiplier.is_finite() && self.width_multiplier > 0.0) {
            return bad(format!(
                "width_multiplier = {} must be a positive number",
                self.width_multiplier
            ));
        }
        if self.blocks.iter().any(|&b| b < 1) {
            return bad(format!(
                "blocks = {:?}: every stack needs at least one block",
                self.blocks
            ));
        }
        if self.fex == FexVariant::ResnextSpp && self.resnext_cardinality < 1 {
            return bad(format!(
                "resnext_cardinality = {} must be >= 1",
                self.resnext_cardinality
            ));
        }
        if self.fex == FexVariant::ResnetCrosshair && self.width(32) < 2 {
            return bad("resnet-crosshair needs width(32) >= 2 (two bands per scale)".into());
        }
        Ok(())
    }
}
