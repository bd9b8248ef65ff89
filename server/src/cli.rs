//! The `dsmtiles` command line: one subcommand per job.

use std::path::PathBuf;

use clap::{Parser, Subcommand};

/// dsmtiles: Digital Surface Models from overlapping satellite images with RPC cameras,
/// computed lazily per tile and served over HTTP.
#[derive(Debug, Parser)]
#[command(name = "dsmtiles", version, propagate_version = true)]
pub struct Cli {
    /// Log filter (tracing syntax), e.g. `info`, `debug`, `dsmtiles=trace`. Also DSMTILES_LOG.
    #[arg(long, global = true, env = "DSMTILES_LOG", default_value = "info")]
    pub log: String,

    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// RPC camera geometry of an image: project/localise points (stdin → stdout), info.
    Camera(crate::cmd_camera::CameraArgs),
    /// Write the service's OpenAPI document (YAML), as committed at openapi/openapi.yaml.
    #[command(after_help = "Example:\n  dsmtiles openapi -o openapi/openapi.yaml")]
    Openapi {
        /// Output file; standard output when absent.
        #[arg(short, long)]
        output: Option<PathBuf>,
    },
    Dsm(Box<crate::cmd_dsm::DsmArgs>),
    Dtm(crate::cmd_dtm::DtmArgs),
    Ortho(crate::cmd_ortho::OrthoArgs),
    Compare(crate::cmd_compare::CompareArgs),
    /// Write a synthetic satellite scene (views with RPCs, exact truth DSM/DTM/classes).
    Sim(crate::cmd_sim::SimArgs),
    /// Train the stereo network (config file: stages of dataset sources, crops, output folder).
    Train(crate::cmd_train::TrainArgs),
    /// Evaluate network weights on a dataset source (smooth L1 ×3, EPE, D1, bad-1/2).
    Eval(crate::cmd_eval::EvalArgs),
    /// Serve DSM layers over HTTP: tiles, TileJSON, points, profiles, statistics, contours, jobs.
    Serve(crate::cmd_serve::ServeArgs),
    /// Rectified stereo windows with ground-truth disparity from a LiDAR DSM (training data).
    Gt(Box<crate::cmd_gt::GtArgs>),
    /// Generate the synthetic scene once and serve its DSM computed lazily from the views.
    Demo(crate::cmd_demo::DemoArgs),
}

/// `--version` text: the crate version and the native libraries this binary runs with.
pub fn long_version() -> String {
    let native = engine::versions::native_versions();
    let show = |v: Option<String>| v.unwrap_or_else(|| "not linked".into());
    format!(
        "{}\nlibtorch {}\nGDAL {}\nPROJ {}",
        env!("CARGO_PKG_VERSION"),
        show(native.libtorch),
        show(native.gdal),
        show(native.proj)
    )
}
