//! User-facing SGM parameters: `--sgm KEY=VALUE,…` on the command line and the
//! `[layer.pipeline.sgm]` table of the server config, both with the same keys. Unset keys
//! keep the matcher's defaults; the result is validated as a whole before any work starts.

use engine::matching::census::CensusWindow;
use engine::matching::refine::Subpixel;
use engine::matching::sgm::{SgmConfig, SgmPaths};
use serde::{Deserialize, Serialize};

/// The keys `--sgm` takes, with what each means and its default, for `--help`.
pub const SGM_KEYS_HELP: &str = "\
SGM matcher settings as KEY=VALUE pairs, comma-separated (repeatable; later values win):
  census=WxH        census window, odd sides, at most 64 bits (default 5x5)
  paths=4|8|16      aggregation paths (default 8)
  mgm=true|false    MGM: each path also averages the neighbour across it (4 or 8 paths)
  p1=N, p2=N        penalties for a one-level / larger disparity change, in census bits
                    (the 5x5 window has 24); 0 < p1 < p2 <= 4000 (default 24, 100)
  p2_edge=E         P2 at intensity edges: P2/(1+|dI|/E); 0 keeps P2 constant (16)
  uniqueness=U      minimum relative cost margin to the next-best disparity, [0, 1) (0.02)
  lr_check=PX|off   left-right consistency tolerance in pixels (default 1)
  speckle=PX        regions of similar disparity smaller than this are removed; 0 off (60)
  speckle_step=PX   largest disparity step inside one such region (default 1)
  subpixel=off|parabola|equiangular|gradient   sub-pixel refinement (default gradient)
Example: --sgm census=7x7,p1=16,p2=96";

/// The left-right check: a tolerance in pixels, or `false` / `"off"` for none.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum LrCheck {
    TolerancePx(u32),
    Enabled(bool),
}

/// SGM parameters the user set; `None` keeps the default.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SgmSettings {
    pub census: Option<String>,
    pub paths: Option<u8>,
    pub mgm: Option<bool>,
    pub p1: Option<u16>,
    pub p2: Option<u16>,
    pub p2_edge: Option<f32>,
    pub uniqueness: Option<f32>,
    pub lr_check: Option<LrCheck>,
    pub speckle: Option<usize>,
    pub speckle_step: Option<f32>,
    pub subpixel: Option<Subpixel>,
}

const KEYS: &str =
    "census, paths, mgm, p1, p2, p2_edge, uniqueness, lr_check, speckle, speckle_step, subpixel";

impl SgmSettings {
    /// Whether any key is set.
    pub fn is_empty(&self) -> bool {
        *self == Self::default()
    }

    /// The keys set, in alphabetical order, as `census=7x7, lr_check=false` (empty when none is).
    pub fn summary(&self) -> String {
        let Ok(serde_json::Value::Object(fields)) = serde_json::to_value(self) else {
            return String::new();
        };
        let set: Vec<String> = fields
            .into_iter()
            .filter(|(_, v)| !v.is_null())
            .map(|(k, v)| match v {
                serde_json::Value::String(text) => format!("{k}={text}"),
                other => format!("{k}={other}"),
            })
            .collect();
        set.join(", ")
    }

    /// One `--sgm` value, `KEY=VALUE[,KEY=VALUE…]`, on top of `self`.
    pub fn parse_into(mut self, flag: &str) -> Result<Self, String> {
        for pair in flag.split(',').map(str::trim).filter(|p| !p.is_empty()) {
            let Some((key, value)) = pair.split_once('=') else {
                return Err(format!("--sgm '{pair}' is not KEY=VALUE (keys: {KEYS})"));
            };
            self.set(key.trim(), value.trim())?;
        }
        Ok(self)
    }

    fn set(&mut self, key: &str, value: &str) -> Result<(), String> {
        match key {
            "census" => {
                parse_census(value)?;
                self.census = Some(value.to_string());
            }
            "paths" => self.paths = Some(number(key, value)?),
            "mgm" => self.mgm = Some(boolean(key, value)?),
            "p1" => self.p1 = Some(number(key, value)?),
            "p2" => self.p2 = Some(number(key, value)?),
            "p2_edge" => self.p2_edge = Some(number(key, value)?),
            "uniqueness" => self.uniqueness = Some(number(key, value)?),
            "lr_check" => {
                self.lr_check = Some(match value {
                    "off" | "false" => LrCheck::Enabled(false),
                    "on" | "true" => LrCheck::Enabled(true),
                    px => LrCheck::TolerancePx(number(key, px)?),
                })
            }
            "speckle" => self.speckle = Some(number(key, value)?),
            "speckle_step" => self.speckle_step = Some(number(key, value)?),
            "subpixel" => {
                self.subpixel = Some(match value {
                    "off" => Subpixel::Off,
                    "parabola" => Subpixel::Parabola,
                    "equiangular" => Subpixel::Equiangular,
                    "gradient" => Subpixel::Gradient,
                    other => {
                        return Err(format!(
                            "--sgm subpixel={other}: use off, parabola, equiangular or gradient"
                        ))
                    }
                })
            }
            other => return Err(format!("unknown --sgm key '{other}' (keys: {KEYS})")),
        }
        Ok(())
    }

    /// `base` with these settings applied, checked as a whole.
    pub fn apply(&self, base: SgmConfig) -> Result<SgmConfig, String> {
        let mut c = base;
        if let Some(census) = &self.census {
            c.census_window = parse_census(census)?;
        }
        if let Some(paths) = self.paths {
            c.paths = match paths {
                4 => SgmPaths::Four,
                8 => SgmPaths::Eight,
                16 => SgmPaths::Sixteen,
                n => return Err(format!("SGM paths = {n}: use 4, 8 or 16")),
            };
        }
        c.mgm = self.mgm.unwrap_or(c.mgm);
        c.p1 = self.p1.unwrap_or(c.p1);
        c.p2 = self.p2.unwrap_or(c.p2);
        c.p2_edge_epsilon = self.p2_edge.unwrap_or(c.p2_edge_epsilon);
        c.uniqueness = self.uniqueness.unwrap_or(c.uniqueness);
        match self.lr_check {
            Some(LrCheck::TolerancePx(px)) => c.lr_max_diff_px = Some(px),
            Some(LrCheck::Enabled(false)) => c.lr_max_diff_px = None,
            Some(LrCheck::Enabled(true)) => {
                c.lr_max_diff_px = c.lr_max_diff_px.or(SgmConfig::default().lr_max_diff_px)
            }
            None => {}
        }
        c.speckle_min_region_px = self.speckle.unwrap_or(c.speckle_min_region_px);
        c.speckle_max_step_px = self.speckle_step.unwrap_or(c.speckle_max_step_px);
        c.subpixel = self.subpixel.unwrap_or(c.subpixel);
        c.validate().map_err(|e| format!("SGM settings: {e}"))?;
        Ok(c)
    }
}

/// Clap's check of one `--sgm` value's keys and value types, so a typo is reported before
/// any work; the values are checked together (e.g. p1 < p2) once all flags are read.
pub fn check_sgm_flag(flag: &str) -> Result<String, String> {
    SgmSettings::default().parse_into(flag)?;
    Ok(flag.to_string())
}

/// `base` with the `--sgm` values applied in order.
pub fn with_flags(base: SgmSettings, flags: &[String]) -> Result<SgmSettings, String> {
    flags.iter().try_fold(base, |s, f| s.parse_into(f))
}

/// `WxH` (also `W×H`), e.g. `7x7`.
fn parse_census(text: &str) -> Result<CensusWindow, String> {
    let bad = || format!("census window '{text}': use WIDTHxHEIGHT, e.g. 5x5 or 9x7");
    let (w, h) = text.split_once(['x', 'X', '×']).ok_or_else(bad)?;
    let window = CensusWindow {
        width: w.trim().parse().map_err(|_| bad())?,
        height: h.trim().parse().map_err(|_| bad())?,
    };
    window.validate()?;
    Ok(window)
}

fn number<T: std::str::FromStr>(key: &str, value: &str) -> Result<T, String> {
    value
        .parse()
        .map_err(|_| format!("--sgm {key}={value}: '{value}' is not a valid number here"))
}

fn boolean(key: &str, value: &str) -> Result<bool, String> {
    match value {
        "true" | "on" | "1" => Ok(true),
        "false" | "off" | "0" => Ok(false),
        _ => Err(format!("--sgm {key}={value}: use true or false")),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parsed(flag: &str) -> Result<SgmConfig, String> {
        SgmSettings::default()
            .parse_into(flag)?
            .apply(SgmConfig::default())
    }

    #[test]
    fn every_key_reaches_the_matcher_config() {
        let c = parsed(
            "census=7x5, paths=4,mgm=true,p1=10,p2=90,p2_edge=0,uniqueness=0.1,\
             lr_check=2,speckle=0,speckle_step=2.5,subpixel=parabola",
        )
        .unwrap();
        assert_eq!((c.census_window.width, c.census_window.height), (7, 5));
        assert_eq!(c.paths, SgmPaths::Four);
        assert!(c.mgm);
        assert_eq!((c.p1, c.p2), (10, 90));
        assert_eq!(c.p2_edge_epsilon, 0.0);
        assert_eq!(c.uniqueness, 0.1);
        assert_eq!(c.lr_max_diff_px, Some(2));
        assert_eq!(c.speckle_min_region_px, 0);
        assert_eq!(c.speckle_max_step_px, 2.5);
        assert_eq!(c.subpixel, Subpixel::Parabola);
    }

    #[test]
    fn the_summary_lists_what_was_set() {
        let s = SgmSettings::default()
            .parse_into("census=7x7,lr_check=off,p1=16")
            .unwrap();
        assert_eq!(s.summary(), "census=7x7, lr_check=false, p1=16");
        assert_eq!(SgmSettings::default().summary(), "");
    }

    #[test]
    fn nothing_set_keeps_the_defaults_and_later_values_win() {
        assert_eq!(parsed("").unwrap(), SgmConfig::default());
        let s = SgmSettings::default()
            .parse_into("p1=10,lr_check=off")
            .and_then(|s| s.parse_into("p1=12"))
            .unwrap();
        let c = s.apply(SgmConfig::default()).unwrap();
        assert_eq!(c.p1, 12);
        assert_eq!(c.lr_max_diff_px, None);
    }

    #[test]
    fn errors_name_the_key_and_the_problem() {
        let cases = [
            ("foo=1", "unknown --sgm key 'foo'"),
            ("p1", "not KEY=VALUE"),
            ("p1=abc", "p1=abc"),
            ("census=6x5", "must be odd"),
            ("census=9x9", "at most 64"),
            ("census=big", "WIDTHxHEIGHT"),
            ("paths=5", "use 4, 8 or 16"),
            ("p1=120", "need 0 < p1 < p2"),
            ("uniqueness=1.5", "uniqueness"),
            ("paths=16,mgm=true", "mgm works with 4 or 8 paths"),
            ("subpixel=cubic", "subpixel=cubic"),
            ("mgm=maybe", "use true or false"),
        ];
        for (flag, expected) in cases {
            let err = parsed(flag).unwrap_err();
            assert!(err.contains(expected), "{flag}: {err}");
        }
    }

    #[test]
    fn flags_are_checked_alone_for_syntax_and_together_for_values() {
        assert!(
            check_sgm_flag("p2=20").is_ok(),
            "p1 may come in a later flag"
        );
        assert!(check_sgm_flag("p2=x").unwrap_err().contains("p2=x"));
        let flags = ["p2=20".to_string(), "p1=10".to_string()];
        let s = with_flags(SgmSettings::default(), &flags).unwrap();
        assert_eq!(s.apply(SgmConfig::default()).unwrap().p2, 20);
        let s = with_flags(SgmSettings::default(), &flags[..1]).unwrap();
        assert!(s
            .apply(SgmConfig::default())
            .unwrap_err()
            .contains("p1 = 24, p2 = 20"));
    }

    #[test]
    fn the_config_table_takes_the_same_keys() {
        let s: SgmSettings =
            toml::from_str("census = \"9x7\"\npaths = 16\nlr_check = false\nsubpixel = \"off\"\n")
                .unwrap();
        let c = s.apply(SgmConfig::default()).unwrap();
        assert_eq!(c.census_window.width, 9);
        assert_eq!(c.paths, SgmPaths::Sixteen);
        assert_eq!(c.lr_max_diff_px, None);
        assert_eq!(c.subpixel, Subpixel::Off);
        let err = toml::from_str::<SgmSettings>("p3 = 1\n").unwrap_err();
        assert!(err.to_string().contains("unknown field `p3`"), "{err}");
    }
}
