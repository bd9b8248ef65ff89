//! Stage 1: choosing the stereo pairs for an area of interest.
//!
//! Every pair of images that both see the area is scored from its viewing geometry:
//! convergence angle (rejected below 5° — too little height sensitivity — and above 45° —
//! too much occlusion and distortion; best between 10° and 30°), the off-nadir (incidence)
//! angles, the time between acquisitions and the difference in sun position when known
//! (vegetation, shadows and changes break matching), and the share of the area both cover.
//! The best K are kept; the report explains every pair.

use serde::{Deserialize, Serialize};

/// What pair selection needs to know about one image over the area of interest.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ImageView {
    pub name: String,
    /// Angle between the local vertical and the direction to the satellite (degrees).
    pub incidence_deg: f64,
    /// Satellite azimuth seen from the ground, degrees clockwise from north.
    pub azimuth_deg: f64,
    /// Unit vector ground → satellite in local East-North-Up at the area's centre.
    pub direction_enu: [f64; 3],
    /// Which of the area's sample points the image sees (same sampling for every image).
    pub covers: Vec<bool>,
    /// Acquisition time, seconds since 1970-01-01 UTC, when known.
    pub time_unix_s: Option<f64>,
    /// Sun azimuth and elevation (degrees) when known.
    pub sun_azimuth_deg: Option<f64>,
    pub sun_elevation_deg: Option<f64>,
}

impl ImageView {
    /// Share of the area's sample points the image sees.
    pub fn coverage(&self) -> f64 {
        if self.covers.is_empty() {
            return 0.0;
        }
        self.covers.iter().filter(|&&c| c).count() as f64 / self.covers.len() as f64
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PairSelectionConfig {
    /// How many pairs to keep.
    pub max_pairs: usize,
    pub min_convergence_deg: f64,
    pub max_convergence_deg: f64,
    /// The preferred convergence interval (full score inside).
    pub preferred_convergence_deg: (f64, f64),
    /// Pairs covering less of the area than this (both images) are rejected.
    pub min_overlap: f64,
    /// Images seen more obliquely than this are rejected.
    pub max_incidence_deg: f64,
}

impl Default for PairSelectionConfig {
    fn default() -> Self {
        Self {
            max_pairs: 3,
            min_convergence_deg: 5.0,
            max_convergence_deg: 45.0,
            preferred_convergence_deg: (10.0, 30.0),
            min_overlap: 0.5,
            max_incidence_deg: 50.0,
        }
    }
}

/// One pair, its geometry, score and the decision.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PairAssessment {
    /// Indices into the image list; `reference` is the first.
    pub reference: usize,
    pub target: usize,
    pub reference_name: String,
    pub target_name: String,
    pub convergence_deg: f64,
    pub incidence_reference_deg: f64,
    pub incidence_target_deg: f64,
    pub time_difference_days: Option<f64>,
    pub sun_difference_deg: Option<f64>,
    /// Share of the area both images see.
    pub overlap: f64,
    /// Product of the terms below, in [0, 1]; 0 for rejected pairs.
    pub score: f64,
    pub terms: ScoreTerms,
    pub chosen: bool,
    /// Why the pair was chosen or not.
    pub reason: String,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ScoreTerms {
    pub convergence: f64,
    pub incidence: f64,
    pub time: f64,
    pub sun: f64,
    pub overlap: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PairReport {
    /// Every pair, best score first.
    pub pairs: Vec<PairAssessment>,
}

impl PairReport {
    pub fn chosen(&self) -> impl Iterator<Item = &PairAssessment> {
        self.pairs.iter().filter(|p| p.chosen)
    }
}

fn angle_between_deg(a: [f64; 3], b: [f64; 3]) -> f64 {
    let dot: f64 = a.iter().zip(&b).map(|(x, y)| x * y).sum();
    let na = a.iter().map(|v| v * v).sum::<f64>().sqrt();
    let nb = b.iter().map(|v| v * v).sum::<f64>().sqrt();
    (dot / (na * nb)).clamp(-1.0, 1.0).acos().to_degrees()
}

fn direction_from_angles(azimuth_deg: f64, elevation_deg: f64) -> [f64; 3] {
    let (az, el) = (azimuth_deg.to_radians(), elevation_deg.to_radians());
    [az.sin() * el.cos(), az.cos() * el.cos(), el.sin()]
}

/// Full score inside the preferred interval, falling linearly to 0.5 at the hard limits.
fn convergence_term(deg: f64, cfg: &PairSelectionConfig) -> f64 {
    let (lo, hi) = cfg.preferred_convergence_deg;
    if deg < lo {
        0.5 + 0.5
            * ((deg - cfg.min_convergence_deg) / (lo - cfg.min_convergence_deg)).clamp(0.0, 1.0)
    } else if deg > hi {
        0.5 + 0.5
            * ((cfg.max_convergence_deg - deg) / (cfg.max_convergence_deg - hi)).clamp(0.0, 1.0)
    } else {
        1.0
    }
}

/// Scores every pair and keeps the best `cfg.max_pairs`.
pub fn select_pairs(views: &[ImageView], cfg: &PairSelectionConfig) -> PairReport {
    let mut pairs = Vec::new();
    for i in 0..views.len() {
        for j in (i + 1)..views.len() {
            pairs.push(assess(views, i, j, cfg));
        }
    }
    pairs.sort_by(|a, b| {
        b.score
            .total_cmp(&a.score)
            .then(a.reference.cmp(&b.reference))
    });
    let mut kept = 0;
    for p in &mut pairs {
        if p.score <= 0.0 {
            continue;
        }
        if kept < cfg.max_pairs {
            kept += 1;
            p.chosen = true;
            p.reason = format!("chosen: rank {kept} of the acceptable pairs");
        } else {
            p.reason = format!(
                "acceptable but ranked {} and only {} pair(s) are kept",
                kept + 1,
                cfg.max_pairs
            );
            kept += 1;
        }
    }
    PairReport { pairs }
}

fn assess(views: &[ImageView], i: usize, j: usize, cfg: &PairSelectionConfig) -> PairAssessment {
    let (a, b) = (&views[i], &views[j]);
    let convergence_deg = angle_between_deg(a.direction_enu, b.direction_enu);
    let time_difference_days = a
        .time_unix_s
        .zip(b.time_unix_s)
        .map(|(x, y)| (x - y).abs() / 86_400.0);
    let sun = |v: &ImageView| {
        v.sun_azimuth_deg
            .zip(v.sun_elevation_deg)
            .map(|(az, el)| direction_from_angles(az, el))
    };
    let sun_difference_deg = sun(a).zip(sun(b)).map(|(x, y)| angle_between_deg(x, y));
    let samples = a.covers.len().min(b.covers.len());
    let overlap = if samples == 0 {
        0.0
    } else {
        (0..samples).filter(|&k| a.covers[k] && b.covers[k]).count() as f64 / samples as f64
    };
    let terms = ScoreTerms {
        convergence: convergence_term(convergence_deg, cfg),
        incidence: a
            .incidence_deg
            .max(b.incidence_deg)
            .to_radians()
            .cos()
            .max(0.0),
        time: time_difference_days.map_or(1.0, |d| 0.5 + 0.5 * (-d / 30.0).exp()),
        sun: sun_difference_deg.map_or(1.0, |d| 0.5 + 0.5 * (-d / 15.0).exp()),
        overlap,
    };
    let rejection = if overlap < cfg.min_overlap {
        Some(format!(
            "rejected: both images see {:.0}% of the area, less than {:.0}%",
            overlap * 100.0,
            cfg.min_overlap * 100.0
        ))
    } else if convergence_deg < cfg.min_convergence_deg {
        Some(format!(
            "rejected: convergence {convergence_deg:.1}° < {}° (too little height sensitivity)",
            cfg.min_convergence_deg
        ))
    } else if convergence_deg > cfg.max_convergence_deg {
        Some(format!(
            "rejected: convergence {convergence_deg:.1}° > {}° (occlusions, distortion)",
            cfg.max_convergence_deg
        ))
    } else if a.incidence_deg.max(b.incidence_deg) > cfg.max_incidence_deg {
        Some(format!(
            "rejected: incidence {:.1}° > {}°",
            a.incidence_deg.max(b.incidence_deg),
            cfg.max_incidence_deg
        ))
    } else {
        None
    };
    let score = if rejection.is_some() {
        0.0
    } else {
        terms.convergence * terms.incidence * terms.time * terms.sun * terms.overlap
    };
    PairAssessment {
        reference: i,
        target: j,
        reference_name: a.name.clone(),
        target_name: b.name.clone(),
        convergence_deg,
        incidence_reference_deg: a.incidence_deg,
        incidence_target_deg: b.incidence_deg,
        time_difference_days,
        sun_difference_deg,
        overlap,
        score,
        terms,
        chosen: false,
        reason: rejection.unwrap_or_default(),
    }
}

/// Parses an ISO 8601 UTC date-time (`2013-06-29T06:43:21.5Z`, `2013-06-29 06:43:21`,
/// or a bare date), or TIFF's `2013:06:29 06:43:21`, into seconds since 1970-01-01 UTC;
/// `None` when it is not one.
pub fn parse_datetime_unix_s(text: &str) -> Option<f64> {
    let t = text.trim().trim_end_matches('Z');
    let (date, time) = match t.split_once(['T', ' ']) {
        Some((d, tm)) => (d, Some(tm)),
        None => (t, None),
    };
    // ISO dates use '-', TIFF's DateTime tag ':' (`YYYY:MM:DD HH:MM:SS`).
    let mut d = date.split(['-', ':']);
    let year: i64 = d.next()?.parse().ok()?;
    let month: i64 = d.next()?.parse().ok()?;
    let day: i64 = d.next()?.parse().ok()?;
    if !(1..=12).contains(&month) || !(1..=31).contains(&day) {
        return None;
    }
    let mut seconds = 0.0;
    if let Some(time) = time {
        // Drop a numeric UTC offset of "+00:00" form, which Z-less strings may carry.
        let time = time.split(['+']).next()?;
        let mut parts = time.split(':');
        let h: f64 = parts.next()?.parse().ok()?;
        let m: f64 = parts.next().unwrap_or("0").parse().ok()?;
        let s: f64 = parts.next().unwrap_or("0").parse().ok()?;
        seconds = h * 3600.0 + m * 60.0 + s;
    }
    // Days from civil (Howard Hinnant's algorithm).
    let y = if month <= 2 { year - 1 } else { year };
    let era = y.div_euclid(400);
    let yoe = y - era * 400;
    let mp = (month + 9) % 12;
    let doy = (153 * mp + 2) / 5 + day - 1;
    let doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
    let days = era * 146_097 + doe - 719_468;
    Some(days as f64 * 86_400.0 + seconds)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn view(name: &str, azimuth_deg: f64, incidence_deg: f64) -> ImageView {
        ImageView {
            name: name.into(),
            incidence_deg,
            azimuth_deg,
            direction_enu: direction_from_angles(azimuth_deg, 90.0 - incidence_deg),
            covers: vec![true; 100],
            time_unix_s: None,
            sun_azimuth_deg: None,
            sun_elevation_deg: None,
        }
    }

    #[test]
    fn convergence_of_opposite_views_is_the_sum_of_incidences() {
        let views = [view("a", 90.0, 10.0), view("b", 270.0, 8.0)];
        let report = select_pairs(&views, &PairSelectionConfig::default());
        assert!((report.pairs[0].convergence_deg - 18.0).abs() < 1e-9);
        assert!(report.pairs[0].chosen);
        assert_eq!(report.pairs[0].terms.convergence, 1.0);
    }

    #[test]
    fn too_narrow_and_too_wide_pairs_are_rejected_with_reasons() {
        // a–b 3°, a–c and b–c ≈ 48°, c–d 66°; d makes good pairs with a and b.
        let views = [
            view("a", 0.0, 1.5),
            view("b", 180.0, 1.5),
            view("c", 270.0, 48.5),
            view("d", 90.0, 18.0),
        ];
        let report = select_pairs(&views, &PairSelectionConfig::default());
        let find = |x: &str, y: &str| {
            report
                .pairs
                .iter()
                .find(|p| p.reference_name == x && p.target_name == y)
                .unwrap()
        };
        let ab = find("a", "b");
        assert!(!ab.chosen && ab.reason.contains("< 5°"), "{}", ab.reason);
        let ac = find("a", "c");
        assert!(!ac.chosen && ac.reason.contains("> 45°"), "{}", ac.reason);
        assert!(find("a", "d").chosen && find("b", "d").chosen);
        assert_eq!(report.chosen().count(), 2);
        // JSON round trip of the report.
        let json = serde_json::to_string(&report).unwrap();
        let back: PairReport = serde_json::from_str(&json).unwrap();
        assert_eq!(back.pairs.len(), report.pairs.len());
        for (x, y) in back.pairs.iter().zip(&report.pairs) {
            assert_eq!((x.chosen, &x.reason), (y.chosen, &y.reason));
            assert!((x.convergence_deg - y.convergence_deg).abs() < 1e-9);
        }
    }

    #[test]
    fn best_k_prefers_moderate_angles_close_dates_and_full_overlap() {
        let mut views = vec![
            view("ref", 0.0, 0.0),
            view("ideal", 90.0, 20.0),    // 20°, same day
            view("narrow", 90.0, 6.0),    // 6°
            view("late", 270.0, 20.0),    // 20°, a year later
            view("partial", 180.0, 20.0), // 20°, sees 60 % of the area
        ];
        let t0 = parse_datetime_unix_s("2013-06-29T06:43:00Z").unwrap();
        for v in &mut views {
            v.time_unix_s = Some(t0);
        }
        views[3].time_unix_s = Some(t0 + 365.0 * 86_400.0);
        for k in 60..100 {
            views[4].covers[k] = false;
        }
        let cfg = PairSelectionConfig {
            max_pairs: 1,
            ..Default::default()
        };
        let report = select_pairs(&views, &cfg);
        let chosen: Vec<_> = report.chosen().collect();
        assert_eq!(chosen.len(), 1);
        assert_eq!(
            (
                chosen[0].reference_name.as_str(),
                chosen[0].target_name.as_str()
            ),
            ("ref", "ideal")
        );
        let score = |name: &str| {
            report
                .pairs
                .iter()
                .find(|p| p.reference_name == "ref" && p.target_name == name)
                .unwrap()
                .score
        };
        assert!(score("ideal") > score("narrow"));
        assert!(score("ideal") > score("late"));
        assert!(score("ideal") > score("partial"));
        assert!(report
            .pairs
            .iter()
            .any(|p| p.reason.contains("only 1 pair")));
    }

    #[test]
    fn datetimes_parse_to_unix_seconds() {
        assert_eq!(parse_datetime_unix_s("1970-01-01T00:00:00Z"), Some(0.0));
        assert_eq!(parse_datetime_unix_s("2000-03-01"), Some(951_868_800.0));
        let t = parse_datetime_unix_s("2013-06-29T06:43:21.5Z").unwrap();
        assert_eq!(t, 1_372_488_201.5);
        assert_eq!(parse_datetime_unix_s("not a date"), None);
        assert_eq!(
            parse_datetime_unix_s("2013:06:29 06:43:21"),
            parse_datetime_unix_s("2013-06-29T06:43:21Z")
        );
    }
}
