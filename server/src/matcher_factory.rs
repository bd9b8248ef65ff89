//! One place that turns matcher settings (`sgm`, or `net` with a weights file and devices)
//! into [`Matcher`]s, for `dsmtiles dsm` and for images layers of `dsmtiles serve`.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use engine::matching::sgm::{SgmConfig, SgmMatcher};
use engine::matching::{DisparityMap, DisparityRange, MatchError, Matcher, RectifiedPair};
use engine::net::{NetMatcher, WindowOptions};

use crate::raster_source::fnv1a64;

/// A matcher and the CUDA ordinal its model replica lives on (`None`: CPU).
pub type DeviceMatcher = (Option<usize>, Box<dyn Matcher>);

/// The dense matchers by name.
pub const MATCHERS: [&str; 2] = ["sgm", "net"];

/// A dense matcher and what it needs.
#[derive(Debug, Clone, PartialEq)]
pub enum MatcherSpec {
    /// Semi-global matching (CPU).
    Sgm,
    /// The paper's network: safetensors weights with `net.json` beside them, one model
    /// replica per device.
    Net {
        weights: PathBuf,
        devices: Vec<tch::Device>,
    },
}

impl MatcherSpec {
    /// From the settings as the command line and the layer config give them: the matcher
    /// name, the weights file (`net` only) and the device list (`cpu`, `cuda`, `cuda:0,1`;
    /// default `cpu`).
    pub fn new(matcher: &str, weights: Option<&Path>, device: Option<&str>) -> Result<Self> {
        match matcher {
            "sgm" => {
                if weights.is_some() {
                    bail!("weights are for the net matcher; matcher 'sgm' takes none");
                }
                Ok(Self::Sgm)
            }
            "net" => {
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
            Self::Sgm => Vec::new(),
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
            Self::Sgm => Ok(sgm()),
            Self::Net { weights, devices } => {
                Ok(Box::new(RangeSplitting::new(net(weights, devices)?)))
            }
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
                    let m: Box<dyn Matcher> =
                        Box::new(RangeSplitting::new(net(weights, &[tch::Device::Cuda(i)])?));
                    Ok((Some(i), m))
                })
                .collect(),
            _ => Ok(vec![(None, self.build()?)]),
        }
    }

    /// What results depend on, for cache keys: the matcher, and for the network the
    /// contents of its weights and config files (a retrained model never serves stale tiles).
    pub fn identity(&self) -> Result<String> {
        match self {
            Self::Sgm => Ok("sgm".into()),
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

/// The SGM matcher with the volume bounded for tiles.
pub fn sgm() -> Box<dyn Matcher> {
    Box::new(SgmMatcher::new(SgmConfig {
        max_volume_mib: 128,
        ..Default::default()
    }))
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

/// The network searches `max_disparity` levels. A pair whose range needs more (a compact
/// model on a tall scene, a fine zoom) is matched in consecutive sub-ranges of that many
/// levels, the last one ending at the range's maximum, and each pixel keeps the result of
/// the sub-range where the network was most confident (peak probability).
struct RangeSplitting {
    net: NetMatcher,
    levels: usize,
}

impl RangeSplitting {
    fn new(net: NetMatcher) -> Self {
        let levels = net.config().max_disparity.max(1) as usize;
        Self { net, levels }
    }
}

impl Matcher for RangeSplitting {
    fn name(&self) -> &str {
        "net"
    }

    fn match_pair(
        &self,
        pair: &RectifiedPair,
        range: DisparityRange,
    ) -> Result<DisparityMap, MatchError> {
        let mut best: Option<DisparityMap> = None;
        for sub in split_range(range, self.levels) {
            let map = self.net.match_pair(pair, sub)?;
            best = Some(match best {
                None => map,
                Some(mut kept) => {
                    keep_more_confident(&mut kept, &map);
                    kept
                }
            });
        }
        best.ok_or_else(|| MatchError::Matcher {
            matcher: "net".into(),
            message: format!("empty disparity range [{}, {}]", range.min_px, range.max_px),
        })
    }
}

/// `range` in consecutive pieces of at most `levels` levels; the last piece ends at the
/// maximum and spans `levels` (overlapping the one before) when the range is long enough.
fn split_range(range: DisparityRange, levels: usize) -> Vec<DisparityRange> {
    let levels = levels.max(1) as i32;
    if range.levels() as i32 <= levels {
        return vec![range];
    }
    let mut pieces = Vec::new();
    let mut min_px = range.min_px;
    while min_px + levels - 1 < range.max_px {
        pieces.push(DisparityRange {
            min_px,
            max_px: min_px + levels - 1,
        });
        min_px += levels;
    }
    pieces.push(DisparityRange {
        min_px: range.max_px - levels + 1,
        max_px: range.max_px,
    });
    pieces
}

/// Where `other` has a disparity with a higher confidence than `kept` (or `kept` none), take it.
fn keep_more_confident(kept: &mut DisparityMap, other: &DisparityMap) {
    let cells = kept
        .disparity_px
        .data
        .iter_mut()
        .zip(kept.confidence.data.iter_mut())
        .zip(other.disparity_px.data.iter().zip(&other.confidence.data));
    for ((d, c), (od, oc)) in cells {
        if od.is_finite() && (!d.is_finite() || oc > c) {
            *d = *od;
            *c = *oc;
        }
    }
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
    fn long_ranges_split_into_pieces_the_network_can_search() {
        let r = |min_px, max_px| DisparityRange { min_px, max_px };
        assert_eq!(split_range(r(-10, 20), 64), vec![r(-10, 20)]);
        assert_eq!(split_range(r(0, 63), 64), vec![r(0, 63)]);
        assert_eq!(split_range(r(0, 64), 64), vec![r(0, 63), r(1, 64)]);
        assert_eq!(
            split_range(r(-123, 123), 96),
            vec![r(-123, -28), r(-27, 68), r(28, 123)]
        );
        for p in split_range(r(-123, 123), 96) {
            assert_eq!(p.levels(), 96);
        }
    }

    #[test]
    fn merging_keeps_the_more_confident_disparity() {
        let map = |d: [f32; 3], c: [f32; 3]| DisparityMap {
            disparity_px: engine::image::Image {
                width: 3,
                height: 1,
                data: d.to_vec(),
            },
            confidence: engine::image::Image {
                width: 3,
                height: 1,
                data: c.to_vec(),
            },
        };
        let mut kept = map([1.0, f32::NAN, 3.0], [0.9, 0.0, 0.2]);
        keep_more_confident(&mut kept, &map([5.0, 6.0, 7.0], [0.5, 0.1, 0.8]));
        assert_eq!(kept.disparity_px.data, vec![1.0, 6.0, 7.0]);
        assert_eq!(kept.confidence.data, vec![0.9, 0.1, 0.8]);
    }

    #[test]
    fn the_identity_follows_the_weights_and_config_contents() {
        let dir = tempfile::tempdir().unwrap();
        let weights = dir.path().join("w.safetensors");
        let config = dir.path().join("net.json");
        std::fs::write(&weights, b"weights v1").unwrap();
        std::fs::write(&config, b"{\"max_disparity\": 64}").unwrap();
        let spec = MatcherSpec::new("net", Some(&weights), Some("cpu")).unwrap();
        let first = spec.identity().unwrap();
        assert_eq!(spec.identity().unwrap(), first);
        std::fs::write(&weights, b"weights v2").unwrap();
        let second = spec.identity().unwrap();
        assert_ne!(second, first, "retrained weights");
        std::fs::write(&config, b"{\"max_disparity\": 96}").unwrap();
        assert_ne!(spec.identity().unwrap(), second, "another config");
        assert_eq!(MatcherSpec::Sgm.identity().unwrap(), "sgm");
    }

    #[test]
    fn specs_need_what_their_matcher_needs() {
        assert_eq!(
            MatcherSpec::new("sgm", None, None).unwrap(),
            MatcherSpec::Sgm
        );
        let e = format!("{:#}", MatcherSpec::new("net", None, None).unwrap_err());
        assert!(e.contains("weights"), "{e}");
        let e = format!("{:#}", MatcherSpec::new("census", None, None).unwrap_err());
        assert!(e.contains("sgm, net"), "{e}");
        let spec =
            MatcherSpec::new("net", Some(Path::new("/nonexistent/w.safetensors")), None).unwrap();
        let e = format!("{:#}", spec.build().err().expect("missing weights refused"));
        assert!(e.contains("/nonexistent/w.safetensors"), "{e}");
    }
}
