//! The paper's network (PSMNet-derived satellite stereo matcher) through tch.
//!
//! Stages, one module each, following the paper's Table 1 and the reference PSMNet code:
//! [`features`] (shared-weight FeX with SPP / ResNeXt / Crosshair context), [`cost_volume`]
//! (concatenation volume at 1/4 resolution), [`hourglass`] (3-D aggregation), [`regression`]
//! (trilinear upsampling and soft-argmin), assembled in [`model::PsmNet`].

pub mod adam;
pub mod config;
pub mod cost_volume;
pub mod data;
pub mod device;
#[cfg(feature = "gis")]
pub mod eval_heights;
pub mod features;
pub mod hourglass;
pub mod layers;
pub mod matcher;
pub mod model;
pub mod regression;
pub mod train;

pub use config::{FexVariant, NetConfig, Upsampling};
pub use matcher::{NetMatcher, Precision, WindowOptions};
pub use model::{parameter_count, PsmNet};
pub use regression::Regression;

/// Runs `f` alone among the process's draws from libtorch's one global random generator,
/// after seeding it when `seed` is given. A seeded initialisation is reproducible only if
/// no other thread draws between the seed and the last weight; every weight initialisation
/// in this crate goes through here.
pub fn with_torch_rng<T>(seed: Option<i64>, f: impl FnOnce() -> T) -> T {
    static TORCH_RNG: std::sync::Mutex<()> = std::sync::Mutex::new(());
    let _alone = TORCH_RNG
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    if let Some(seed) = seed {
        tch::manual_seed(seed);
    }
    f()
}

use thiserror::Error;

#[derive(Debug, Error)]
pub enum NetError {
    #[error("invalid network configuration: {0}")]
    InvalidConfig(String),
    #[error("invalid network input: {0}")]
    InvalidInput(String),
    #[error("{context}: {source}")]
    Torch {
        context: String,
        #[source]
        source: tch::TchError,
    },
    #[error("{path}: {message}")]
    Data { path: String, message: String },
    #[error("{path}: {source}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
}

impl NetError {
    pub(crate) fn torch(context: impl Into<String>) -> impl FnOnce(tch::TchError) -> NetError {
        let context = context.into();
        move |source| NetError::Torch { context, source }
    }

    pub(crate) fn data(path: impl std::fmt::Display, message: impl Into<String>) -> NetError {
        NetError::Data {
            path: path.to_string(),
            message: message.into(),
        }
    }
}

#[cfg(test)]
mod tests;

#[cfg(test)]
mod matcher_tests;

#[cfg(test)]
mod data_tests;

#[cfg(test)]
mod train_tests;
