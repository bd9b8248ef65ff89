//! The science of dsmtiles, with no HTTP: RPC cameras and geodesy, synthetic scenes,
//! pair selection, rectification, matchers, triangulation, rasterisation, fusion, tiles.
//!
//! Each pipeline stage is one module taking and returning plain data, so every stage
//! can be tested alone.

pub mod align;
pub mod camera;
pub mod compare;
pub mod geodesy;
pub mod image;
pub mod matching;
pub mod tiles;
pub mod versions;

#[cfg(feature = "gis")]
pub mod gis;

#[cfg(feature = "net")]
pub mod net;

#[cfg(feature = "gis")]
pub mod dsm;
pub mod dtm;
pub mod fusion;
pub mod ground_camera;
#[cfg(feature = "gis")]
pub mod gt;
pub mod height_reference;
pub mod las;
#[cfg(feature = "gis")]
pub mod ortho;
pub mod pairs;
pub mod partial;
pub mod rasterize;
pub mod rectify;
#[cfg(feature = "gis")]
pub mod sim;
pub mod triangulate;
