//! Cross-origin access (CORS): which web pages on other origins may read the API from a
//! browser — a web map loading Terrain-RGB tiles, an app asking for profiles.

use std::str::FromStr;
use std::time::Duration;

use axum::http::{header, HeaderValue, Method};
use serde::Deserialize;
use tower_http::cors::{AllowOrigin, Any, CorsLayer};

/// Origins allowed to read responses in a browser.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub enum CorsOrigins {
    /// Any origin (`*`): tiles are public data and no request carries browser credentials.
    #[default]
    Any,
    /// Same-origin pages only (no CORS headers).
    None,
    /// Exactly these origins (`https://maps.example.org`).
    List(Vec<String>),
}

/// `scheme://host[:port]`, as browsers send it in `Origin`: no path, query or trailing slash.
fn check_origin(origin: &str) -> Result<(), String> {
    let rest = origin
        .strip_prefix("https://")
        .or_else(|| origin.strip_prefix("http://"))
        .ok_or_else(|| format!("CORS origin '{origin}' must start with http:// or https://"))?;
    let ok = !rest.is_empty()
        && rest
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '.' | '-' | ':' | '[' | ']'));
    if ok {
        Ok(())
    } else {
        Err(format!(
            "CORS origin '{origin}' must be scheme://host[:port], without a path or a trailing '/'"
        ))
    }
}

impl FromStr for CorsOrigins {
    type Err = String;

    fn from_str(text: &str) -> Result<Self, String> {
        match text.trim() {
            "*" => Ok(Self::Any),
            "none" => Ok(Self::None),
            "" => Err("CORS origins: give *, none, or a comma-separated list of origins".into()),
            list => {
                let origins: Vec<String> = list.split(',').map(|o| o.trim().to_string()).collect();
                origins.iter().try_for_each(|o| check_origin(o))?;
                Ok(Self::List(origins))
            }
        }
    }
}

impl<'de> Deserialize<'de> for CorsOrigins {
    fn deserialize<D: serde::Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        let text = String::deserialize(deserializer)?;
        text.parse().map_err(serde::de::Error::custom)
    }
}

impl CorsOrigins {
    /// The layer answering preflights and adding the headers; None: no CORS at all.
    pub fn layer(&self) -> Option<CorsLayer> {
        let allow_origin = match self {
            Self::None => return None,
            Self::Any => AllowOrigin::from(Any),
            Self::List(origins) => AllowOrigin::list(
                origins
                    .iter()
                    .filter_map(|o| HeaderValue::from_str(o).ok())
                    .collect::<Vec<_>>(),
            ),
        };
        Some(
            CorsLayer::new()
                .allow_origin(allow_origin)
                .allow_methods([Method::GET, Method::HEAD, Method::POST, Method::DELETE])
                .allow_headers([
                    header::CONTENT_TYPE,
                    header::AUTHORIZATION,
                    header::IF_NONE_MATCH,
                ])
                // What tile clients and job pollers read besides the body.
                .expose_headers([
                    header::ETAG,
                    header::RETRY_AFTER,
                    header::LOCATION,
                    header::CONTENT_LENGTH,
                ])
                .max_age(Duration::from_secs(3600)),
        )
    }
}

impl std::fmt::Display for CorsOrigins {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Any => write!(f, "*"),
            Self::None => write!(f, "none"),
            Self::List(origins) => write!(f, "{}", origins.join(",")),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn origins_parse_from_star_none_or_a_list() {
        assert_eq!("*".parse(), Ok(CorsOrigins::Any));
        assert_eq!("none".parse(), Ok(CorsOrigins::None));
        assert_eq!(
            "https://a.example.org, http://localhost:8000".parse(),
            Ok(CorsOrigins::List(vec![
                "https://a.example.org".into(),
                "http://localhost:8000".into()
            ]))
        );
    }

    #[test]
    fn origins_with_a_path_or_no_scheme_are_refused_with_the_reason() {
        let e = "https://a.example.org/".parse::<CorsOrigins>().unwrap_err();
        assert!(e.contains("without a path"), "{e}");
        let e = "a.example.org".parse::<CorsOrigins>().unwrap_err();
        assert!(e.contains("http:// or https://"), "{e}");
        assert!("".parse::<CorsOrigins>().is_err());
    }
}
