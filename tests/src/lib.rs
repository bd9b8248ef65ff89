//! Helpers for the end-to-end tests: find (or build) the real binaries, run them.

pub mod browser;
pub mod gdal;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

/// The workspace root.
pub fn workspace_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("tests/ has a parent")
        .to_path_buf()
}

/// `target/<profile>/` of the test binary that is running, e.g. `target/release`.
fn profile_dir() -> PathBuf {
    let exe = std::env::current_exe().expect("current_exe");
    // target/<profile>/deps/<test-binary>
    exe.parent()
        .and_then(Path::parent)
        .expect("test binary lives in target/<profile>/deps")
        .to_path_buf()
}

/// Build the `dsmtiles` binary and the GDAL plugin in this test's profile, once per test process.
fn ensure_built() -> &'static PathBuf {
    static BUILT: OnceLock<PathBuf> = OnceLock::new();
    BUILT.get_or_init(|| {
        let dir = profile_dir();
        let profile = dir
            .file_name()
            .and_then(|n| n.to_str())
            .unwrap_or("debug")
            .to_string();
        let profile = if profile == "debug" {
            "dev".to_string()
        } else {
            profile
        };
        let status = Command::new(env!("CARGO"))
            .current_dir(workspace_root())
            .args([
                "build",
                "--profile",
                &profile,
                "-p",
                "dsmtiles-server",
                "-p",
                "dsmtiles-gdal-plugin",
            ])
            .status()
            .expect("run cargo build");
        assert!(
            status.success(),
            "cargo build of dsmtiles and the plugin failed"
        );
        install_plugin(&dir);
        dir
    })
}

/// GDAL loads plugins named `gdal_<DRIVER>.so` from GDAL_DRIVER_PATH.
fn install_plugin(profile_dir: &Path) {
    let plugin_dir = profile_dir.join("gdalplugins");
    std::fs::create_dir_all(&plugin_dir).expect("create gdalplugins dir");
    std::fs::copy(
        profile_dir.join("libdsmtiles_gdal.so"),
        plugin_dir.join("gdal_DSMTILES.so"),
    )
    .expect("copy libdsmtiles_gdal.so to gdalplugins/gdal_DSMTILES.so");
}

/// Path of the real `dsmtiles` binary.
pub fn dsmtiles_bin() -> PathBuf {
    ensure_built().join("dsmtiles")
}

/// Directory holding `gdal_DSMTILES.so`, for GDAL_DRIVER_PATH.
pub fn gdal_plugin_dir() -> PathBuf {
    ensure_built().join("gdalplugins")
}

/// Run `dsmtiles ARGS…` and capture its output.
pub fn dsmtiles(args: &[&str]) -> Output {
    Command::new(dsmtiles_bin())
        .args(args)
        .output()
        .expect("spawn dsmtiles")
}

/// `dsmtiles sim --out DIR/scene ARGS…`, which must succeed: the scene folder.
pub fn simulate_scene(dir: &Path, args: &[&str]) -> PathBuf {
    let scene = dir.join("scene");
    let mut all = vec![
        "--log",
        "warn",
        "sim",
        "--out",
        scene.to_str().expect("UTF-8 path"),
    ];
    all.extend_from_slice(args);
    let run = dsmtiles(&all);
    assert!(
        run.status.success(),
        "dsmtiles sim {args:?}: {}",
        stderr(&run)
    );
    scene
}

/// A small synthetic city (320² px, 2 views, seed 3), simulated once per test binary: the
/// folder with its views and `truth_dsm.tif`.
pub fn small_city() -> &'static Path {
    static SCENE: OnceLock<(tempfile::TempDir, PathBuf)> = OnceLock::new();
    &SCENE
        .get_or_init(|| {
            let dir = tempfile::tempdir().expect("tempdir");
            let scene = simulate_scene(
                dir.path(),
                &["--size", "320", "--views", "2", "--seed", "3"],
            );
            (dir, scene)
        })
        .1
}

/// `dsmtiles serve` of a small city's three views of one pass (320² px, seed 3) as the
/// stereo layer `city`, computed per tile: two or three pairs, whose agreement varies.
pub fn serve_same_pass_city() -> ServerProcess {
    static SCENE: OnceLock<(tempfile::TempDir, PathBuf)> = OnceLock::new();
    let (_, scene) = SCENE.get_or_init(|| {
        let dir = tempfile::tempdir().expect("tempdir");
        let scene = simulate_scene(
            dir.path(),
            &[
                "--size",
                "320",
                "--views",
                "3",
                "--seed",
                "3",
                "--same-pass",
            ],
        );
        (dir, scene)
    });
    let layer = format!("city={}", scene.join("view_*.tif").display());
    ServerProcess::start(&["--layer", &layer])
}

/// `dsmtiles serve` of the small city's true DSM as layer `demo`, with `extra` flags.
pub fn serve_small_city(extra: &[&str]) -> ServerProcess {
    let layer = format!("demo={}", small_city().join("truth_dsm.tif").display());
    let mut args = vec!["--layer", layer.as_str()];
    args.extend_from_slice(extra);
    ServerProcess::start(&args)
}

/// The `.tif` tiles of `layer` at zoom `z` over the box west, south, east, north
/// (degrees), fetched from `server` into `dir` and mosaicked by `gdalbuildvrt`: the VRT's
/// path. Every tile must exist (the box lies inside the layer).
pub fn tiles_vrt(
    server: &ServerProcess,
    layer: &str,
    z: u32,
    [west, south, east, north]: [f64; 4],
    dir: &Path,
) -> PathBuf {
    let (x0, y0) = gdal::tile_of(west, north, z);
    let (x1, y1) = gdal::tile_of(east, south, z);
    let mut tiles = Vec::new();
    for y in y0..=y1 {
        for x in x0..=x1 {
            let r = http_get(&server.url(&format!("/layers/{layer}/tiles/{z}/{x}/{y}.tif")));
            assert_eq!(r.status, 200, "tile {z}/{x}/{y} of a box inside the layer");
            let path = dir.join(format!("{z}_{x}_{y}.tif"));
            std::fs::write(&path, &r.body).expect("write tile");
            tiles.push(path);
        }
    }
    let vrt = dir.join(format!("tiles_{z}.vrt"));
    gdal::run(
        Command::new("gdalbuildvrt")
            .arg("-q")
            .arg(&vrt)
            .args(&tiles),
    );
    vrt
}

/// Runs `tests/qgis/SCRIPT` with real QGIS (headless, Debian's python3-qgis) and `args`:
/// the JSON object it prints last.
pub fn qgis_script(script: &str, args: &[&str]) -> serde_json::Value {
    qgis_script_with(script, args, |_| {})
}

/// [`qgis_script`], with `configure` setting up the command further (its environment).
pub fn qgis_script_with(
    script: &str,
    args: &[&str],
    configure: impl FnOnce(&mut Command),
) -> serde_json::Value {
    let runtime_dir = tempfile::tempdir().expect("tempdir");
    let mut command = Command::new("timeout");
    command
        .args(["180", "/usr/bin/python3"])
        .arg(workspace_root().join("tests/qgis").join(script))
        .args(args)
        .env("QT_QPA_PLATFORM", "offscreen")
        .env("XDG_RUNTIME_DIR", runtime_dir.path());
    configure(&mut command);
    let out = command
        .output()
        .expect("python3-qgis is installed (scripts/setup)");
    let text = String::from_utf8_lossy(&out.stdout);
    let line = text
        .lines()
        .rev()
        .find(|l| l.starts_with('{'))
        .unwrap_or_else(|| {
            panic!(
                "{script}: no result: {text}{}",
                String::from_utf8_lossy(&out.stderr)
            )
        });
    serde_json::from_str(line).expect("the script prints JSON")
}

/// Renders a tiled web layer over `bounds` in real QGIS (`tests/qgis/render_tiles.py`,
/// 512 px into `png`): a source URI of its "wms" provider (XYZ, WMTS), or with
/// `vector_tiles` an XYZ source of Mapbox Vector Tiles. Its JSON result, the layer valid.
pub fn qgis_render_tiles(
    source: &str,
    bounds: &[f64],
    png: &Path,
    vector_tiles: bool,
) -> serde_json::Value {
    let mut args: Vec<String> = vec![source.to_string()];
    args.extend(bounds.iter().map(|v| v.to_string()));
    args.push(png.display().to_string());
    if vector_tiles {
        args.push("vectortile".into());
    }
    let result = qgis_script(
        "render_tiles.py",
        &args.iter().map(String::as_str).collect::<Vec<_>>(),
    );
    eprintln!("QGIS rendered {source}: {result}");
    assert_eq!(result["valid"], true, "{result}");
    result
}

/// RGBA pixels of a PNG (grey repeated into R, G and B; opaque without alpha), row-major.
pub fn png_rgba(png_bytes: &[u8]) -> Vec<[u8; 4]> {
    let mut reader = png::Decoder::new(std::io::Cursor::new(png_bytes))
        .read_info()
        .expect("a PNG");
    let mut buf = vec![0; reader.output_buffer_size().expect("PNG size")];
    let info = reader.next_frame(&mut buf).expect("a PNG frame");
    let pixels = &buf[..info.buffer_size()];
    match info.color_type {
        png::ColorType::GrayscaleAlpha => {
            pixels.chunks(2).map(|p| [p[0], p[0], p[0], p[1]]).collect()
        }
        png::ColorType::Grayscale => pixels.iter().map(|&g| [g, g, g, 255]).collect(),
        png::ColorType::Rgb => pixels.chunks(3).map(|p| [p[0], p[1], p[2], 255]).collect(),
        png::ColorType::Rgba => pixels.chunks(4).map(|p| [p[0], p[1], p[2], p[3]]).collect(),
        other => panic!("unexpected PNG colour type {other:?}"),
    }
}

/// `../shared/data/pleiades-s2p` beside the project, when present.
pub fn shared_data() -> Option<PathBuf> {
    let path = workspace_root().join("../shared/data/pleiades-s2p");
    path.is_dir().then_some(path)
}

pub fn stdout(output: &Output) -> String {
    String::from_utf8_lossy(&output.stdout).into_owned()
}

pub fn stderr(output: &Output) -> String {
    String::from_utf8_lossy(&output.stderr).into_owned()
}

/// A running `dsmtiles serve` on a free loopback port, killed when dropped.
pub struct ServerProcess {
    child: std::process::Child,
    pub base_url: String,
    log: tempfile::NamedTempFile,
}

impl ServerProcess {
    /// Starts `dsmtiles serve ARGS… --listen 127.0.0.1:<free port>` and waits for /health.
    pub fn start(args: &[&str]) -> Self {
        let port = free_port();
        let log = tempfile::NamedTempFile::new().expect("log file");
        let mut child = Command::new(dsmtiles_bin())
            .arg("serve")
            .args(args)
            .args(["--listen", &format!("127.0.0.1:{port}")])
            .stdout(std::process::Stdio::null())
            .stderr(log.reopen().expect("reopen log"))
            .spawn()
            .expect("spawn dsmtiles serve");
        let base_url = format!("http://127.0.0.1:{port}");
        let started = std::time::Instant::now();
        loop {
            if let Ok(Some(status)) = child.try_wait() {
                let text = std::fs::read_to_string(log.path()).unwrap_or_default();
                panic!("dsmtiles serve exited with {status} before answering:\n{text}");
            }
            if http_get(&format!("{base_url}/health")).status == 200 {
                break;
            }
            if started.elapsed() > std::time::Duration::from_secs(60) {
                let _ = child.kill();
                let text = std::fs::read_to_string(log.path()).unwrap_or_default();
                panic!("dsmtiles serve did not answer /health within 60 s:\n{text}");
            }
            std::thread::sleep(std::time::Duration::from_millis(50));
        }
        Self {
            child,
            base_url,
            log,
        }
    }

    pub fn url(&self, path: &str) -> String {
        format!("{}{path}", self.base_url)
    }

    /// A layer's bounds from its TileJSON: west, south, east, north (degrees).
    pub fn layer_bounds(&self, layer: &str) -> [f64; 4] {
        let tilejson = http_get(&self.url(&format!("/layers/{layer}/tilejson.json"))).json();
        let b: Vec<f64> = tilejson["bounds"]
            .as_array()
            .unwrap_or_else(|| panic!("no bounds in {tilejson}"))
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect();
        [b[0], b[1], b[2], b[3]]
    }

    /// A layer's finest zoom, from its TileJSON.
    pub fn layer_maxzoom(&self, layer: &str) -> u32 {
        let tilejson = http_get(&self.url(&format!("/layers/{layer}/tilejson.json"))).json();
        tilejson["maxzoom"]
            .as_u64()
            .unwrap_or_else(|| panic!("no maxzoom in {tilejson}")) as u32
    }

    /// Longitude and latitude of the centre of a layer's bounds.
    pub fn layer_centre(&self, layer: &str) -> (f64, f64) {
        let b = self.layer_bounds(layer);
        ((b[0] + b[2]) / 2.0, (b[1] + b[3]) / 2.0)
    }

    /// Process id of the server.
    /// Polls `GET /jobs/{id}` until the job succeeds (panics if it fails, is cancelled or
    /// takes over `limit_s`); its last state.
    pub fn wait_for_job(&self, id: &str, limit_s: u64) -> serde_json::Value {
        let started = std::time::Instant::now();
        loop {
            let info = http_get(&self.url(&format!("/jobs/{id}"))).json();
            match info["state"].as_str().unwrap_or_default() {
                "succeeded" => return info,
                "queued" | "running" => {}
                other => panic!("job {id} ended {other}: {info}"),
            }
            assert!(
                started.elapsed().as_secs() < limit_s,
                "job {id} did not finish in {limit_s} s: {info}"
            );
            std::thread::sleep(std::time::Duration::from_millis(100));
        }
    }

    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// What the server wrote to stderr so far.
    pub fn log(&self) -> String {
        std::fs::read_to_string(self.log.path()).unwrap_or_default()
    }

    /// Sends SIGTERM and waits for a graceful exit; returns whether it exited successfully.
    pub fn terminate(mut self) -> bool {
        let pid = self.child.id().to_string();
        let _ = Command::new("kill").args(["-TERM", &pid]).status();
        for _ in 0..200 {
            if let Ok(Some(status)) = self.child.try_wait() {
                return status.success();
            }
            std::thread::sleep(std::time::Duration::from_millis(25));
        }
        false
    }
}

impl Drop for ServerProcess {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// A loopback port nobody listens on now.
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("bind a free port")
}

/// An HTTP answer, whatever its status.
#[derive(Debug)]
pub struct HttpResponse {
    pub status: u16,
    pub headers: Vec<(String, String)>,
    pub body: Vec<u8>,
}

impl HttpResponse {
    pub fn header(&self, name: &str) -> Option<&str> {
        self.headers
            .iter()
            .find(|(k, _)| k.eq_ignore_ascii_case(name))
            .map(|(_, v)| v.as_str())
    }

    pub fn text(&self) -> String {
        String::from_utf8_lossy(&self.body).into_owned()
    }

    pub fn json(&self) -> serde_json::Value {
        serde_json::from_slice(&self.body)
            .unwrap_or_else(|e| panic!("response is not JSON ({e}): {}", self.text()))
    }
}

fn agent() -> &'static ureq::Agent {
    static AGENT: OnceLock<ureq::Agent> = OnceLock::new();
    AGENT.get_or_init(|| {
        ureq::AgentBuilder::new()
            .timeout(std::time::Duration::from_secs(120))
            .max_idle_connections_per_host(64)
            .build()
    })
}

/// `METHOD url` with optional headers and body; connection failures are status 0.
pub fn http(
    method: &str,
    url: &str,
    headers: &[(&str, &str)],
    body: Option<&[u8]>,
) -> HttpResponse {
    let mut request = agent().request(method, url);
    for (k, v) in headers {
        request = request.set(k, v);
    }
    let result = match body {
        Some(bytes) => request.send_bytes(bytes),
        None => request.call(),
    };
    let response = match result {
        Ok(r) => r,
        Err(ureq::Error::Status(_, r)) => r,
        Err(ureq::Error::Transport(_)) => {
            return HttpResponse {
                status: 0,
                headers: Vec::new(),
                body: Vec::new(),
            }
        }
    };
    let status = response.status();
    let headers = response
        .headers_names()
        .into_iter()
        .filter_map(|name| {
            response
                .header(&name)
                .map(|v| (name.clone(), v.to_string()))
        })
        .collect();
    let mut body = Vec::new();
    let _ = std::io::Read::read_to_end(&mut response.into_reader(), &mut body);
    HttpResponse {
        status,
        headers,
        body,
    }
}

pub fn http_get(url: &str) -> HttpResponse {
    http("GET", url, &[], None)
}

/// A `dsmtiles train` config for a tiny network on random-dot scenes, trained `max_steps`
/// steps into `run/` beside the config file: fast enough for any test that needs weights.
pub fn tiny_train_toml(max_disparity: u32, max_steps: u32, epochs: u32, scenes: u32) -> String {
    format!(
        r#"
output = "run"
crop_height = 64
crop_width = 128
max_steps = {max_steps}
checkpoint_every = {checkpoint_every}

[net]
max_disparity = {max_disparity}
width_multiplier = 0.25
blocks = [1, 1, 1, 1]
pool_sizes = [8, 4, 2]

[[stages]]
name = "synthetic"
epochs = {epochs}
learning_rate = 0.001

[[stages.sources]]
kind = "synthetic"
count = {scenes}
seed = 1
width = 128
height = 64
max_disparity = 32.0
"#,
        checkpoint_every = (max_steps / 2).max(1)
    )
}

/// `POST` of a JSON body to `path` of `server`.
pub fn post_json(server: &ServerProcess, path: &str, body: &serde_json::Value) -> HttpResponse {
    let text = body.to_string();
    http(
        "POST",
        &server.url(path),
        &[("content-type", "application/json")],
        Some(text.as_bytes()),
    )
}

/// A closed GeoJSON ring: the square of half-side `r` degrees around (lon, lat).
pub fn square_ring(lon: f64, lat: f64, r: f64) -> serde_json::Value {
    serde_json::json!([
        [lon - r, lat - r],
        [lon + r, lat - r],
        [lon + r, lat + r],
        [lon - r, lat + r],
        [lon - r, lat - r]
    ])
}
