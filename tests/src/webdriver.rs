//! A small WebDriver client (the W3C protocol: JSON over HTTP/1.1) for the
//! console's browser test, driving Debian's headless Chromium through
//! chromedriver. Blocking, one request per connection: all a test needs.

use std::io::{Read, Write};
use std::net::TcpStream;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use base64::Engine;
use serde_json::{Value, json};

use crate::{Proc, free_port};

/// The W3C element reference key.
const ELEMENT: &str = "element-6066-11e4-a52e-4f735466cecf";

/// Chromium (headless) through a chromedriver of our own; both end on drop.
pub struct Browser {
    port: u16,
    session: String,
    _driver: Proc,
}

/// Whether this machine has the browser and its driver (scripts/test.sh
/// installs them).
pub fn available() -> bool {
    Path::new("/usr/bin/chromium").exists() && Path::new("/usr/bin/chromedriver").exists()
}

fn request(port: u16, method: &str, path: &str, body: Option<&Value>) -> Value {
    let mut stream = TcpStream::connect(("127.0.0.1", port)).unwrap_or_else(|e| panic!("chromedriver on {port}: {e}"));
    stream.set_read_timeout(Some(Duration::from_secs(60))).unwrap();
    let body = body.map(Value::to_string).unwrap_or_default();
    let head = format!(
        "{method} {path} HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nContent-Type: application/json\r\nContent-Length: {}\r\nConnection: close\r\n\r\n",
        body.len()
    );
    stream.write_all(head.as_bytes()).and_then(|()| stream.write_all(body.as_bytes())).expect("send to chromedriver");
    // chromedriver may keep the connection open: read by Content-Length.
    let mut answer = Vec::new();
    let mut buf = [0u8; 65536];
    let (head_end, length) = loop {
        let n = stream.read(&mut buf).expect("read chromedriver's answer");
        assert!(n > 0, "chromedriver closed the connection mid-answer: {}", String::from_utf8_lossy(&answer));
        answer.extend_from_slice(&buf[..n]);
        if let Some(end) = answer.windows(4).position(|w| w == b"\r\n\r\n") {
            let head = String::from_utf8_lossy(&answer[..end]).to_ascii_lowercase();
            let length = head.lines().find_map(|l| l.strip_prefix("content-length:")).and_then(|v| v.trim().parse::<usize>().ok());
            break (end + 4, length.unwrap_or_else(|| panic!("chromedriver's answer has no content-length: {head}")));
        }
    };
    while answer.len() < head_end + length {
        let n = stream.read(&mut buf).expect("read chromedriver's answer");
        assert!(n > 0, "chromedriver closed the connection mid-answer");
        answer.extend_from_slice(&buf[..n]);
    }
    let json_body = String::from_utf8_lossy(&answer[head_end..head_end + length]);
    let value: Value = serde_json::from_str(&json_body).unwrap_or_else(|e| panic!("chromedriver's answer is not JSON ({e}): {json_body}"));
    value["value"].clone()
}

impl Browser {
    /// Starts chromedriver and a headless Chromium session, `width` x `height`.
    pub fn start(width: u32, height: u32) -> Self {
        let port = free_port();
        let driver = Command::new("/usr/bin/chromedriver")
            .arg(format!("--port={port}"))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("start chromedriver");
        let driver = Proc(driver);
        let deadline = Instant::now() + Duration::from_secs(20);
        while TcpStream::connect(("127.0.0.1", port)).is_err() {
            assert!(Instant::now() < deadline, "chromedriver did not listen on {port} within 20 s");
            std::thread::sleep(Duration::from_millis(100));
        }
        let profile = std::env::temp_dir().join(format!("irl-chromium-{}-{port}", std::process::id()));
        // As root, without a sandbox; no background connections (this
        // machine's network refuses them, many at a time).
        let args = json!([
            "--headless=new",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-dev-shm-usage",
            "--disable-quic",
            "--no-first-run",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            format!("--window-size={width},{height}"),
            format!("--user-data-dir={}", profile.display()),
        ]);
        let caps = json!({"capabilities": {"alwaysMatch": {"browserName": "chrome",
            "goog:chromeOptions": {"binary": "/usr/bin/chromium", "args": args}}}});
        let session = request(port, "POST", "/session", Some(&caps));
        let session = session["sessionId"].as_str().unwrap_or_else(|| panic!("no session: {session}")).to_string();
        Self { port, session, _driver: driver }
    }

    fn call(&self, method: &str, path: &str, body: Option<Value>) -> Value {
        request(self.port, method, &format!("/session/{}{path}", self.session), body.as_ref())
    }

    pub fn goto(&self, url: &str) {
        self.call("POST", "/url", Some(json!({ "url": url })));
    }

    pub fn url(&self) -> String {
        self.call("GET", "/url", None).as_str().unwrap_or_default().to_string()
    }

    /// Runs `script` (a function body; `arguments` are `args`) in the page.
    pub fn eval(&self, script: &str, args: Value) -> Value {
        self.call("POST", "/execute/sync", Some(json!({ "script": script, "args": args })))
    }

    /// The element `css` selects, once there is one (within `within`).
    pub fn find(&self, css: &str, within: Duration) -> String {
        let deadline = Instant::now() + within;
        loop {
            let found = self.call("POST", "/element", Some(json!({ "using": "css selector", "value": css })));
            if let Some(id) = found[ELEMENT].as_str() {
                return id.to_string();
            }
            assert!(Instant::now() < deadline, "no element {css} within {within:?} on {} (the driver: {found})", self.url());
            std::thread::sleep(Duration::from_millis(200));
        }
    }

    /// A real click (the driver's pointer), on what `css` selects.
    pub fn click(&self, css: &str) {
        let id = self.find(css, Duration::from_secs(10));
        self.call("POST", &format!("/element/{id}/click"), Some(json!({})));
    }

    /// Types `text` into what `css` selects (a field, a file input's path).
    pub fn type_into(&self, css: &str, text: &str) {
        let id = self.find(css, Duration::from_secs(10));
        self.call("POST", &format!("/element/{id}/value"), Some(json!({ "text": text })));
    }

    /// Presses (true) and releases (false) keys in this order, as a
    /// keyboard does: real key-down and key-up events ("t", or WebDriver's
    /// codes such as "\u{E013}" for the up arrow).
    pub fn keys(&self, strokes: &[(bool, &str)]) {
        let actions: Vec<Value> =
            strokes.iter().map(|(down, key)| json!({ "type": if *down { "keyDown" } else { "keyUp" }, "value": key })).collect();
        self.call("POST", "/actions", Some(json!({ "actions": [{ "type": "key", "id": "keyboard", "actions": actions }] })));
    }

    /// Waits until `script` returns a truthy value; returns it.
    pub fn wait_for(&self, what: &str, script: &str, within: Duration) -> Value {
        let deadline = Instant::now() + within;
        loop {
            let value = self.eval(script, json!([]));
            let truthy = !(value.is_null() || value == json!(false) || value == json!(0) || value == json!(""));
            if truthy {
                return value;
            }
            assert!(Instant::now() < deadline, "{what}: not within {within:?} on {} (last: {value})", self.url());
            std::thread::sleep(Duration::from_millis(250));
        }
    }

    /// A PNG of the viewport, written to `path`.
    pub fn screenshot(&self, path: &Path) {
        let data = self.call("GET", "/screenshot", None);
        let png = base64::engine::general_purpose::STANDARD.decode(data.as_str().expect("base64 screenshot")).expect("base64");
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir).expect("screenshot directory");
        }
        std::fs::write(path, png).expect("write the screenshot");
    }
}

impl Drop for Browser {
    fn drop(&mut self) {
        let _ = std::panic::catch_unwind(|| request(self.port, "DELETE", &format!("/session/{}", self.session), None));
    }
}
