//! Headless Chromium for the web page's test, driven over the DevTools
//! protocol: a page target's websocket, commands in, results out (events
//! are read past). Debian's `chromium`, installed by `.ci/run`.
#![allow(dead_code)] // each test binary uses a different part of the harness

use std::io::Read;
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use serde_json::{Value, json};
use tungstenite::{Message, WebSocket};

/// Long enough for the page's builds and renders on two busy cores.
pub const WAIT: Duration = Duration::from_secs(90);

/// The Chromium binary: `QVIS_CHROMIUM`, or Debian's `/usr/bin/chromium`.
/// Without one the caller skips, except in CI (`CI=true`), where it fails.
pub fn chromium_or_skip() -> Option<PathBuf> {
    let binary = std::env::var_os("QVIS_CHROMIUM")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("/usr/bin/chromium"));
    if binary.exists() {
        return Some(binary);
    }
    let message = format!(
        "{} not found: install Debian's chromium (as .ci/run does) or set QVIS_CHROMIUM",
        binary.display()
    );
    if std::env::var("CI").is_ok_and(|v| v == "true") {
        panic!("{message}");
    }
    println!("skipping: {message}");
    None
}

/// A headless Chromium with a fresh profile, and its first page's protocol socket.
pub struct Browser {
    page: WebSocket<TcpStream>,
    next_id: u64,
    chromium: Chromium,
}

impl Browser {
    /// Start `binary` with a `width` × `height` window on `about:blank`.
    pub fn launch(binary: &Path, (width, height): (u32, u32)) -> Self {
        let mut chromium = Chromium::start(binary, (width, height));
        let page = chromium.connect_to_page();
        Self {
            page,
            next_id: 0,
            chromium,
        }
    }

    /// The end of Chromium's own log, for failure messages.
    pub fn log(&self) -> String {
        self.chromium.log()
    }

    /// Send one command and wait for its result (panics on a protocol error).
    pub fn call(&mut self, method: &str, params: Value) -> Value {
        self.next_id += 1;
        let id = self.next_id;
        let command = json!({"id": id, "method": method, "params": params});
        self.page
            .send(Message::text(command.to_string()))
            .expect("send a DevTools command");
        loop {
            let message = self.page.read().expect("a DevTools message");
            let Message::Text(text) = message else {
                continue;
            };
            let reply: Value = serde_json::from_str(text.as_str()).expect("JSON from DevTools");
            if reply["id"] != id {
                continue; // an event
            }
            if let Some(error) = reply.get("error") {
                panic!("{method}: {error}");
            }
            return reply["result"].clone();
        }
    }

    /// Load `url` (returns once navigation is committed; wait for content with [`wait_for`](Self::wait_for)).
    pub fn navigate(&mut self, url: &str) {
        self.call("Page.navigate", json!({"url": url}));
    }

    /// The value of a JavaScript expression (promises awaited).
    pub fn eval(&mut self, expression: &str) -> Value {
        let result = self.call(
            "Runtime.evaluate",
            json!({"expression": expression, "returnByValue": true, "awaitPromise": true}),
        );
        if let Some(exception) = result.get("exceptionDetails") {
            panic!("{expression}: {exception}");
        }
        result["result"]["value"].clone()
    }

    /// Evaluate `expression` every 100 ms until its value is neither null nor
    /// false, and return it; panics after [`WAIT`] saying what was awaited
    /// and what the page reads.
    pub fn wait_for(&mut self, what: &str, expression: &str) -> Value {
        let start = Instant::now();
        loop {
            let value = self.eval(expression);
            if !(value.is_null() || value == false) {
                return value;
            }
            if start.elapsed() > WAIT {
                let text = self.eval("document.body.innerText.slice(0, 3000)");
                panic!(
                    "gave up waiting for {what}; the page reads:\n{}",
                    text.as_str().unwrap_or("")
                );
            }
            std::thread::sleep(Duration::from_millis(100));
        }
    }

    /// A PNG of the whole page at `width` CSS pixels.
    pub fn screenshot(&mut self, width: u32) -> Vec<u8> {
        let height = self.eval("document.documentElement.scrollHeight");
        let height = height.as_u64().expect("the page's height");
        self.call(
            "Emulation.setDeviceMetricsOverride",
            json!({"width": width, "height": height, "deviceScaleFactor": 1, "mobile": false}),
        );
        let shot = self.call("Page.captureScreenshot", json!({"format": "png"}));
        use base64::Engine;
        base64::engine::general_purpose::STANDARD
            .decode(shot["data"].as_str().expect("screenshot data"))
            .expect("base64 PNG")
    }
}

/// The Chromium process, killed when dropped (also when starting it panics half-way).
struct Chromium {
    child: Child,
    profile: tempfile::TempDir,
}

impl Chromium {
    fn start(binary: &Path, (width, height): (u32, u32)) -> Self {
        let profile = tempfile::tempdir().expect("a profile folder");
        let log = std::fs::File::create(profile.path().join("chromium.log")).unwrap();
        let child = Command::new(binary)
            .args([
                "--headless",
                "--no-sandbox",
                "--disable-gpu",
                "--disable-quic",
                "--no-first-run",
                "--disable-background-networking",
                "--disable-component-update",
                "--disable-sync",
                "--disable-dev-shm-usage",
                "--remote-debugging-port=0",
                "--hide-scrollbars",
            ])
            .arg(format!("--user-data-dir={}", profile.path().display()))
            .arg(format!("--window-size={width},{height}"))
            .arg("about:blank")
            .stdin(Stdio::null())
            .stdout(log.try_clone().unwrap())
            .stderr(log)
            .spawn()
            .unwrap_or_else(|e| panic!("starting {}: {e}", binary.display()));
        Self { child, profile }
    }

    /// The port Chromium writes to `DevToolsActivePort`, then the page's socket.
    fn connect_to_page(&mut self) -> WebSocket<TcpStream> {
        let file = self.profile.path().join("DevToolsActivePort");
        let start = Instant::now();
        let port: u16 = loop {
            let text = std::fs::read_to_string(&file).unwrap_or_default();
            if let Some(port) = text.lines().next().and_then(|l| l.trim().parse().ok()) {
                break port;
            }
            if let Ok(Some(status)) = self.child.try_wait() {
                panic!("chromium exited ({status}): {}", self.log());
            }
            assert!(
                start.elapsed() < WAIT,
                "chromium opened no DevTools port: {}",
                self.log()
            );
            std::thread::sleep(Duration::from_millis(50));
        };
        let list = format!("http://127.0.0.1:{port}/json/list");
        let targets: Value = serde_json::from_str(
            &ureq::get(&list)
                .call()
                .and_then(|mut r| r.body_mut().read_to_string())
                .expect("the DevTools target list"),
        )
        .expect("JSON targets");
        let url = targets
            .as_array()
            .and_then(|t| t.iter().find(|t| t["type"] == "page"))
            .and_then(|t| t["webSocketDebuggerUrl"].as_str())
            .expect("a page target")
            .to_owned();
        let stream = TcpStream::connect(("127.0.0.1", port)).expect("the DevTools port");
        stream.set_read_timeout(Some(WAIT)).unwrap();
        let (socket, _) = tungstenite::client(url.as_str(), stream).expect("a DevTools websocket");
        socket
    }

    fn log(&self) -> String {
        let mut text = String::new();
        if let Ok(mut f) = std::fs::File::open(self.profile.path().join("chromium.log")) {
            let _ = f.read_to_string(&mut text);
        }
        let tail: Vec<&str> = text.lines().rev().take(20).collect();
        tail.into_iter().rev().collect::<Vec<_>>().join("\n")
    }
}

impl Drop for Chromium {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}
