//! One place that turns matcher settings (`sgm` with its parameters, or `net` with a weights
//! file and devices) into [`Matcher`]s, for `dsmtiles dsm` and for images layers of
//! `dsmtiles serve`.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use engine::matching::sgm::{SgmConfig, SgmMatcher};
use engine::matching::Matcher;
use engine::net::{NetMatcher, WindowOptions};

use crate::raster_source::fnv1a64;
use crate::sgm_settings::SgmSettings;

/// A matcher and the CUDA ordinal its model replica lives on (`None`: CPU).
pub type DeviceMatcher = (Option<usize>, Box<dyn Matcher>);

/// The dense matchers by name.
pub const MATCHERS: [&str; 2] = ["sgm", "net"];

/// A dense matcher and what it needs.
#[derive(Debug, Clone, PartialEq)]
pub enum MatcherSpec {
    /// Semi-global matching (CPU) with these parameters.
    Sgm(SgmConfig),
    /// The paper's network: safetensors weights with `net.json` beside them, one model
    /// replica per device.
    Net {
        weights: PathBuf,
        devices: Vec<tch::Device>,
    },
}

impl MatcherSpec {
    /// From the settings as the command line and the layer config give them: the matcher
    /// name, the weights file (`net` only), the device list (`cpu`, `cuda`, `cuda:0,1`;
    /// default `cpu`) and the SGM parameters (`sgm` only).
    pub fn new(
        matcher: &str,
        weights: Option<&Path>,
        device: Option<&str>,
        sgm: &SgmSettings,
    ) -> Result<Self> {
        match matcher {
            "sgm" => {
                if weights.is_some() {
                    bail!("weights are for the net matcher; matcher 'sgm' takes none");
                }
                Ok(Self::Sgm(
                    sgm.apply(tile_sgm_config()).map_err(anyhow::Error::msg)?,
                ))
            }
            "net" => {
                if !sgm.is_empty() {
                    bail!("SGM settings are for the sgm matcher; matcher 'net' takes none");
                }
                let Some(weights) = weights else {
                    bail!(
                        "matcher 'net' needs a weights file (safetensors, with net.json beside it)"
                    );
                };
                Ok(Self::Net {
                    weights: weights.to_path_buf(),
                    devices: parse_devices(device.unwrap_or("cpu"))?,
                })
            }
            other => bail!(
                "unknown matcher '{other}' (available: {})",
                MATCHERS.join(", ")
            ),
        }
    }

    /// CUDA device ordinals this matcher runs on (none for CPU matchers).
    pub fn cuda_ordinals(&self) -> Vec<usize> {
        match self {
            Self::Sgm(_) => Vec::new(),
            Self::Net { devices, .. } => devices
                .iter()
                .filter_map(|d| match d {
                    tch::Device::Cuda(i) => Some(*i),
                    _ => None,
                })
                .collect(),
        }
    }

    /// One matcher using every device (windows spread across the replicas): `dsmtiles dsm`.
    pub fn build(&self) -> Result<Box<dyn Matcher>> {
        match self {
            Self::Sgm(config) => Ok(Box::new(SgmMatcher::new(config.clone()))),
            Self::Net { weights, devices } => Ok(Box::new(net(weights, devices)?)),
        }
    }

    /// One matcher per device, each holding a replica on its device only, for the compute
    /// pool's one worker per GPU; a single matcher (no ordinal) on CPU.
    pub fn build_per_device(&self) -> Result<Vec<DeviceMatcher>> {
        let ordinals = self.cuda_ordinals();
        match self {
            Self::Net { weights, .. } if !ordinals.is_empty() => ordinals
                .into_iter()
                .map(|i| {
                    let m: Box<dyn Matcher> = Box::new(net(weights, &[tch::Device::Cuda(i)])?);
                    Ok((Some(i), m))
                })
                .collect(),
            _ => Ok(vec![(None, self.build()?)]),
        }
    }

    /// What results depend on, for cache keys: the matcher and its parameters (the default
    /// SGM is plain `sgm`), and for the network the contents of its weights and config
    /// files (a retrained model never serves stale tiles).
    pub fn identity(&self) -> Result<String> {
        match self {
            Self::Sgm(config) if *config == tile_sgm_config() => Ok("sgm".into()),
            Self::Sgm(config) => Ok(format!("sgm|{}", serde_json::to_string(config)?)),
            Self::Net { weights, .. } => {
                let config = weights.with_file_name("net.json");
                Ok(format!(
                    "net|weights {:016x}|config {:016x}",
                    file_hash(weights)?,
                    file_hash(&config)?
                ))
            }
        }
    }
}

fn file_hash(path: &Path) -> Result<u64> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    Ok(fnv1a64(&bytes))
}

/// The default SGM parameters, with the volume bounded for tiles.
pub fn tile_sgm_config() -> SgmConfig {
    SgmConfig {
        max_volume_mib: 128,
        ..Default::default()
    }
}

/// The network from `weights` (and `net.json` beside it) on `devices`.
pub fn net(weights: &Path, devices: &[tch::Device]) -> Result<NetMatcher> {
    if !weights.is_file() {
        bail!(
            "the net matcher's weights {} do not exist",
            weights.display()
        );
    }
    let config = weights.with_file_name("net.json");
    if !config.is_file() {
        bail!(
            "no network config {} beside the weights {} (dsmtiles train writes both)",
            config.display(),
            weights.display()
        );
    }
    // The engine's message names the file and the cause; its source chain would repeat it.
    NetMatcher::from_weights_dir(weights, devices, WindowOptions::default())
        .map_err(|e| anyhow::anyhow!("loading the net matcher from {}: {e}", weights.display()))
}

/// `cpu`, `cuda` (every CUDA device), `cuda:N` or `cuda:N,M,…`; CUDA devices must exist.
pub fn parse_devices(text: &str) -> Result<Vec<tch::Device>> {
    let devices: Vec<tch::Device> = match text.trim() {
        "cpu" => return Ok(vec![tch::Device::Cpu]),
        "cuda" => {
            let count = cuda_device_count();
            if count == 0 {
                bail!("device 'cuda': no CUDA device is available on this machine (use cpu)");
            }
            (0..count).map(tch::Device::Cuda).collect()
        }
        t => {
            let Some(list) = t.strip_prefix("cuda:") else {
                bail!("device '{t}': use cpu, cuda, cuda:N or cuda:N,M,…");
            };
            let ordinals: Vec<usize> = list
                .split(',')
                .map(|n| n.trim().parse::<usize>())
                .collect::<Result<_, _>>()
                .map_err(|_| {
                    anyhow::anyhow!("device '{t}': CUDA ordinals must be integers, e.g. cuda:0,1")
                })?;
            let mut unique = ordinals.clone();
            unique.sort_unstable();
            unique.dedup();
            if unique.len() != ordinals.len() {
                bail!("device '{t}' names a CUDA device twice");
            }
            ordinals.into_iter().map(tch::Device::Cuda).collect()
        }
    };
    let count = cuda_device_count();
    for d in &devices {
        if let tch::Device::Cuda(i) = d {
            if *i >= count {
                bail!("CUDA device {i} requested but {count} CUDA device(s) are available");
            }
        }
    }
    Ok(devices)
}

fn cuda_device_count() -> usize {
    engine::net::device::load_cuda_backend();
    tch::Cuda::device_count().max(0) as usize
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn devices_parse_and_absent_cuda_is_named() {
        assert_eq!(parse_devices("cpu").unwrap(), vec![tch::Device::Cpu]);
        for bad in ["gpu", "cuda:x", "cuda:0,0"] {
            assert!(parse_devices(bad).is_err(), "{bad}");
        }
        let n = cuda_device_count();
        let e = format!("{:#}", parse_devices(&format!("cuda:{n}")).unwrap_err());
        assert!(e.contains(&format!("CUDA device {n} requested")), "{e}");
        if n == 0 {
            let e = format!("{:#}", parse_devices("cuda").unwrap_err());
            assert!(e.contains("no CUDA device"), "{e}");
        }
    }

    #[test]
    fn the_identity_follows_the_weights_and_config_contents() {
        let dir = tempfile::tempdir().unwrap();
        let weights = dir.path().join("w.safetensors");
        let config = dir.path().join("net.json");
        std::fs::write(&weights, b"weights v1").unwrap();
        std::fs::write(&config, b"{\"max_disparity\": 64}").unwrap();
        let spec = MatcherSpec::new("net", Some(&weights), Some("cpu"), &none()).unwrap();
        let first = spec.identity().unwrap();
        assert_eq!(spec.identity().unwrap(), first);
        std::fs::write(&weights, b"weights v2").unwrap();
        let second = spec.identity().unwrap();
        assert_ne!(second, first, "retrained weights");
        std::fs::write(&config, b"{\"max_disparity\": 96}").unwrap();
        assert_ne!(spec.identity().unwrap(), second, "another config");
    }

    fn none() -> SgmSettings {
        SgmSettings::default()
    }

    #[test]
    fn the_sgm_identity_is_plain_for_the_defaults_and_names_other_parameters() {
        let default = MatcherSpec::new("sgm", None, None, &none()).unwrap();
        assert_eq!(default.identity().unwrap(), "sgm");
        let census = none().parse_into("census=7x7").unwrap();
        let spec = MatcherSpec::new("sgm", None, None, &census).unwrap();
        let MatcherSpec::Sgm(config) = &spec else {
            panic!("{spec:?}")
        };
        assert_eq!(config.census_window.width, 7);
        assert_eq!(config.max_volume_mib, tile_sgm_config().max_volume_mib);
        let identity = spec.identity().unwrap();
        assert!(
            identity.starts_with("sgm|") && identity.contains("\"width\":7"),
            "{identity}"
        );
        let other = MatcherSpec::new("sgm", None, None, &none().parse_into("p1=12").unwrap());
        assert_ne!(other.unwrap().identity().unwrap(), identity);
    }

    #[test]
    fn specs_need_what_their_matcher_needs() {
        assert_eq!(
            MatcherSpec::new("sgm", None, None, &none()).unwrap(),
            MatcherSpec::Sgm(tile_sgm_config())
        );
        let e = format!(
            "{:#}",
            MatcherSpec::new("net", None, None, &none()).unwrap_err()
        );
        assert!(e.contains("weights"), "{e}");
        let e = format!(
            "{:#}",
            MatcherSpec::new("census", None, None, &none()).unwrap_err()
        );
        assert!(e.contains("sgm, net"), "{e}");
        let w = Path::new("/nonexistent/w.safetensors");
        let p1 = none().parse_into("p1=12").unwrap();
        let e = format!(
            "{:#}",
            MatcherSpec::new("net", Some(w), None, &p1).unwrap_err()
        );
        assert!(e.contains("SGM settings are for the sgm matcher"), "{e}");
        let p1 = none().parse_into("p1=200").unwrap();
        let e = format!(
            "{:#}",
            MatcherSpec::new("sgm", None, None, &p1).unwrap_err()
        );
        assert!(e.contains("SGM settings: penalties p1 = 200"), "{e}");
        let spec = MatcherSpec::new("net", Some(w), None, &none()).unwrap();
        let e = format!("{:#}", spec.build().err().expect("missing weights refused"));
        assert!(e.contains("/nonexistent/w.safetensors"), "{e}");
    }
}
