//! A real browser for page tests: Debian's headless Chromium driven through ChromeDriver's
//! W3C WebDriver HTTP API (both installed by `scripts/setup`).

use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use base64::Engine as _;
use serde_json::{json, Value};

use crate::{free_port, http};

const CHROMIUM: &str = "/usr/bin/chromium";
const CHROMEDRIVER: &str = "/usr/bin/chromedriver";
/// WebDriver's key for an element reference.
const ELEMENT_KEY: &str = "element-6066-11e4-a52e-4f735466cecf";

pub struct Browser {
    driver: Child,
    session_url: String,
    _profile: tempfile::TempDir,
}

impl Browser {
    /// Headless Chromium with a `width`×`height` window.
    pub fn start(width: u32, height: u32) -> Self {
        for tool in [CHROMIUM, CHROMEDRIVER] {
            assert!(
                Path::new(tool).exists(),
                "{tool} is missing: run scripts/setup (Debian packages chromium, chromium-driver)"
            );
        }
        let port = free_port();
        let driver = Command::new(CHROMEDRIVER)
            .arg(format!("--port={port}"))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("start chromedriver");
        let base = format!("http://127.0.0.1:{port}");
        let started = Instant::now();
        while http("GET", &format!("{base}/status"), &[], None).status != 200 {
            assert!(
                started.elapsed() < Duration::from_secs(20),
                "chromedriver did not answer"
            );
            std::thread::sleep(Duration::from_millis(100));
        }
        let profile = tempfile::tempdir().unwrap();
        // The flags keep Chromium off the network (this machine has none) and off a GPU.
        let args = [
            "--headless".to_string(),
            "--no-sandbox".into(),
            "--disable-gpu".into(),
            "--disable-quic".into(),
            "--no-first-run".into(),
            "--disable-background-networking".into(),
            "--disable-component-update".into(),
            "--disable-sync".into(),
            "--force-device-scale-factor=1".into(),
            format!("--window-size={width},{height}"),
            format!("--user-data-dir={}", profile.path().display()),
        ];
        let downloads = profile.path().join("downloads");
        std::fs::create_dir_all(&downloads).unwrap();
        let capabilities = json!({"capabilities": {"alwaysMatch": {
            "browserName": "chrome",
            "goog:chromeOptions": {
                "binary": CHROMIUM,
                "args": args,
                "prefs": {
                    "download.default_directory": downloads,
                    "download.prompt_for_download": false,
                },
            },
        }}});
        let mut browser = Self {
            driver,
            session_url: String::new(),
            _profile: profile,
        };
        let session = browser.call("POST", &format!("{base}/session"), Some(capabilities));
        let id = session["sessionId"]
            .as_str()
            .unwrap_or_else(|| panic!("no WebDriver session: {session}"));
        browser.session_url = format!("{base}/session/{id}");
        browser
    }

    fn call(&self, method: &str, url: &str, body: Option<Value>) -> Value {
        let bytes = body.map(|b| b.to_string().into_bytes());
        let response = http(
            method,
            url,
            &[("content-type", "application/json")],
            bytes.as_deref(),
        );
        assert_eq!(
            response.status,
            200,
            "WebDriver {method} {url}: {}",
            response.text()
        );
        response.json()["value"].clone()
    }

    fn command(&self, method: &str, path: &str, body: Option<Value>) -> Value {
        self.call(method, &format!("{}{path}", self.session_url), body)
    }

    pub fn goto(&self, url: &str) {
        self.command("POST", "/url", Some(json!({ "url": url })));
    }

    /// Runs `script` (a function body; `arguments` holds `args`) in the page: its result.
    pub fn execute(&self, script: &str, args: Value) -> Value {
        self.command(
            "POST",
            "/execute/sync",
            Some(json!({"script": script, "args": args})),
        )
    }

    /// Runs `script` asynchronously: it must call `arguments[arguments.length - 1]` with
    /// its result.
    pub fn execute_async(&self, script: &str, args: Value) -> Value {
        self.command(
            "POST",
            "/execute/async",
            Some(json!({"script": script, "args": args})),
        )
    }

    /// Polls `script` until it returns something truthy: that value.
    pub fn wait_for(&self, script: &str, limit: Duration) -> Value {
        let started = Instant::now();
        loop {
            let value = self.execute(script, json!([]));
            let truthy = !matches!(&value, Value::Null | Value::Bool(false))
                && value != json!("")
                && value != json!(0);
            if truthy {
                return value;
            }
            assert!(
                started.elapsed() < limit,
                "page never satisfied `{script}` within {limit:?}"
            );
            std::thread::sleep(Duration::from_millis(100));
        }
    }

    fn element(&self, css: &str) -> String {
        let found = self.command(
            "POST",
            "/element",
            Some(json!({"using": "css selector", "value": css})),
        );
        found[ELEMENT_KEY]
            .as_str()
            .unwrap_or_else(|| panic!("no element {css}: {found}"))
            .to_string()
    }

    pub fn click(&self, css: &str) {
        let id = self.element(css);
        self.command("POST", &format!("/element/{id}/click"), Some(json!({})));
    }

    /// Moves the mouse to (x, y) CSS pixels from the top-left of element `css`; clicks there
    /// when `click` is set.
    pub fn mouse_at(&self, css: &str, x: i64, y: i64, click: bool) {
        let id = self.element(css);
        // WebDriver offsets are from the element's centre.
        let rect = self.command("GET", &format!("/element/{id}/rect"), None);
        let (w, h) = (
            rect["width"].as_f64().unwrap(),
            rect["height"].as_f64().unwrap(),
        );
        let mut actions = vec![json!({
            "type": "pointerMove",
            "duration": 0,
            "origin": {ELEMENT_KEY: id},
            "x": x - (w / 2.0) as i64,
            "y": y - (h / 2.0) as i64,
        })];
        if click {
            actions.push(json!({"type": "pointerDown", "button": 0}));
            actions.push(json!({"type": "pointerUp", "button": 0}));
        }
        self.command(
            "POST",
            "/actions",
            Some(json!({"actions": [{
                "type": "pointer",
                "id": "mouse",
                "parameters": {"pointerType": "mouse"},
                "actions": actions,
            }]})),
        );
    }

    /// Where the browser saves downloads.
    pub fn downloads_dir(&self) -> std::path::PathBuf {
        self._profile.path().join("downloads")
    }

    /// The contents of download `name` once the browser has finished saving it.
    pub fn downloaded(&self, name: &str, limit: Duration) -> Vec<u8> {
        let path = self.downloads_dir().join(name);
        let partial = self.downloads_dir().join(format!("{name}.crdownload"));
        let started = Instant::now();
        // Chromium first reserves NAME as an empty file, writes `NAME.crdownload` and renames
        // it over NAME when complete: NAME alone, with content, is the finished download.
        let finished = || !partial.exists() && std::fs::metadata(&path).is_ok_and(|m| m.len() > 0);
        while !finished() {
            if started.elapsed() >= limit {
                assert!(
                    path.exists(),
                    "no download {name} in {limit:?}: {:?}",
                    std::fs::read_dir(self.downloads_dir())
                        .map(|d| d.flatten().map(|e| e.file_name()).collect::<Vec<_>>())
                );
                // Still empty or partial after the limit: the caller's checks say what is wrong.
                break;
            }
            std::thread::sleep(Duration::from_millis(100));
        }
        std::fs::read(path).unwrap()
    }

    /// Presses and releases one key (a character, or a WebDriver key code such as
    /// `"\u{E014}"`, ArrowRight) in the focused element.
    pub fn press(&self, key: &str) {
        self.command(
            "POST",
            "/actions",
            Some(json!({"actions": [{
                "type": "key",
                "id": "keyboard",
                "actions": [{"type": "keyDown", "value": key}, {"type": "keyUp", "value": key}],
            }]})),
        );
    }

    /// A PNG of the window as the user sees it.
    pub fn screenshot_png(&self) -> Vec<u8> {
        let encoded = self.command("GET", "/screenshot", None);
        base64::engine::general_purpose::STANDARD
            .decode(encoded.as_str().expect("screenshot is base64 text"))
            .expect("screenshot decodes")
    }
}

impl Drop for Browser {
    fn drop(&mut self) {
        if !self.session_url.is_empty() {
            let _ = http("DELETE", &self.session_url, &[], None);
        }
        let _ = self.driver.kill();
        let _ = self.driver.wait();
    }
}
