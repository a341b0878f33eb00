//! A small synchronous Chrome DevTools Protocol driver for headless Chromium: launch a
//! browser, open pages, evaluate JavaScript, collect console errors, take screenshots.
#![allow(dead_code)]

use std::io::{BufRead, BufReader, Read, Write};
use std::net::{TcpStream, ToSocketAddrs};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use serde_json::{Value, json};
use tungstenite::{Message, WebSocket};

/// How long the browser may take to start listening.
const LAUNCH_TIMEOUT: Duration = Duration::from_secs(30);
/// How long one DevTools command (or HTTP request) may take.
const CALL_TIMEOUT: Duration = Duration::from_secs(30);
/// How long one blocking socket read waits before the deadline is checked again.
const READ_SLICE: Duration = Duration::from_millis(200);

/// The Chromium binary: `$MODALRT_CHROMIUM` if set, else the first of `chromium`,
/// `chromium-browser`, `google-chrome` found on `PATH`.
pub fn chromium() -> Option<PathBuf> {
    if let Some(p) = std::env::var_os("MODALRT_CHROMIUM") {
        return Some(PathBuf::from(p));
    }
    let path = std::env::var_os("PATH")?;
    ["chromium", "chromium-browser", "google-chrome"]
        .iter()
        .flat_map(|name| std::env::split_paths(&path).map(move |dir| dir.join(name)))
        .find(|p| p.is_file())
}

/// A headless Chromium process with its DevTools endpoint; killed (and waited for) on drop.
pub struct Browser {
    child: Child,
    port: u16,
}

impl Browser {
    /// Starts headless Chromium with its profile in `profile_dir` and waits (≤ 30 s) until it
    /// announces its DevTools endpoint on stderr.
    pub fn launch(profile_dir: &Path) -> Result<Browser, String> {
        let bin = chromium().ok_or("no chromium found (set MODALRT_CHROMIUM)")?;
        let mut child = Command::new(&bin)
            .args([
                "--headless=new",
                "--no-sandbox",
                "--disable-gpu",
                "--disable-dev-shm-usage",
                "--no-first-run",
                "--no-default-browser-check",
                "--disable-extensions",
                "--disable-background-networking",
                "--disable-component-update",
                "--disable-sync",
                "--metrics-recording-only",
                "--remote-debugging-port=0",
                "--remote-debugging-address=127.0.0.1",
            ])
            .arg(format!("--user-data-dir={}", profile_dir.display()))
            .args(["--window-size=1400,1000", "about:blank"])
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .map_err(|e| format!("spawn {}: {e}", bin.display()))?;
        let stderr = child.stderr.take().ok_or("chromium stderr not piped")?;
        let (tx, rx) = mpsc::channel();
        std::thread::spawn(move || drain_stderr(stderr, tx));
        let found = match rx.recv_timeout(LAUNCH_TIMEOUT) {
            Ok(r) => r,
            Err(_) => Err(format!(
                "chromium did not announce DevTools within {LAUNCH_TIMEOUT:?}"
            )),
        };
        let port = found.and_then(|url| {
            let (host, _) = split_ws_url(&url)?;
            let port = host.rsplit(':').next().unwrap_or_default();
            port.parse::<u16>()
                .map_err(|e| format!("bad DevTools port in {url}: {e}"))
        });
        match port {
            Ok(port) => Ok(Browser { child, port }),
            Err(e) => {
                let _ = child.kill();
                let _ = child.wait();
                Err(e)
            }
        }
    }

    /// The port of the DevTools HTTP/WebSocket endpoint on 127.0.0.1.
    pub fn port(&self) -> u16 {
        self.port
    }

    /// Opens a new tab, connects to its own DevTools WebSocket, enables the `Runtime`, `Log`
    /// and `Page` domains (so that no console error of the page is missed) and navigates the
    /// tab to `url`, returning once the document is past `loading` (≤ 30 s).
    pub fn open(&self, url: &str) -> Result<Page, String> {
        let target = http_put(self.port, "/json/new?about:blank")?;
        let ws_url = target["webSocketDebuggerUrl"]
            .as_str()
            .ok_or_else(|| format!("/json/new gave no webSocketDebuggerUrl: {target}"))?;
        let mut page = Page::connect(ws_url)?;
        for domain in ["Runtime", "Log", "Page"] {
            page.call(&format!("{domain}.enable"), json!({}))?;
        }
        let nav = page.call("Page.navigate", json!({ "url": url }))?;
        if let Some(e) = nav.get("errorText").and_then(Value::as_str) {
            return Err(format!("navigating to {url}: {e}"));
        }
        page.wait_until("document.readyState !== 'loading'", CALL_TIMEOUT)?;
        Ok(page)
    }
}

impl Drop for Browser {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Reads chromium's stderr line by line: sends the DevTools URL (or, at EOF, an error with the
/// last lines seen) once, then keeps draining so that chromium never blocks on a full pipe.
fn drain_stderr(stderr: impl Read, tx: mpsc::Sender<Result<String, String>>) {
    const PREFIX: &str = "DevTools listening on ";
    let mut tail: Vec<String> = Vec::new();
    let mut sent = false;
    for line in BufReader::new(stderr).lines() {
        let Ok(line) = line else { break };
        if sent {
            continue;
        }
        if let Some(url) = line.trim().strip_prefix(PREFIX) {
            let _ = tx.send(Ok(url.to_string()));
            sent = true;
        } else {
            tail.push(line);
            if tail.len() > 5 {
                tail.remove(0);
            }
        }
    }
    if !sent {
        let _ = tx.send(Err(format!(
            "chromium exited before announcing DevTools; its stderr ended: {}",
            tail.join(" | ")
        )));
    }
}

/// `ws://HOST:PORT/PATH` as (`HOST:PORT`, `/PATH`).
fn split_ws_url(url: &str) -> Result<(String, String), String> {
    let rest = url
        .strip_prefix("ws://")
        .ok_or_else(|| format!("not a ws:// URL: {url}"))?;
    let (host, path) = match rest.find('/') {
        Some(i) => rest.split_at(i),
        None => (rest, "/"),
    };
    if host.is_empty() {
        return Err(format!("no host in {url}"));
    }
    Ok((host.to_string(), path.to_string()))
}

/// A TCP connection to `host` (`HOST:PORT`), with a connect timeout.
fn connect(host: &str) -> Result<TcpStream, String> {
    let addr = host
        .to_socket_addrs()
        .map_err(|e| format!("resolve {host}: {e}"))?
        .next()
        .ok_or_else(|| format!("{host} resolves to nothing"))?;
    TcpStream::connect_timeout(&addr, Duration::from_secs(10))
        .map_err(|e| format!("connect {host}: {e}"))
}

/// `PUT path` to the DevTools HTTP endpoint on 127.0.0.1:`port`; the JSON body of its 200.
fn http_put(port: u16, path: &str) -> Result<Value, String> {
    let host = format!("127.0.0.1:{port}");
    let mut s = connect(&host)?;
    s.set_read_timeout(Some(CALL_TIMEOUT))
        .and_then(|_| s.set_write_timeout(Some(CALL_TIMEOUT)))
        .map_err(|e| format!("socket timeouts: {e}"))?;
    let req = format!(
        "PUT {path} HTTP/1.1\r\nHost: {host}\r\nContent-Length: 0\r\nConnection: close\r\n\r\n"
    );
    s.write_all(req.as_bytes())
        .map_err(|e| format!("PUT {path}: {e}"))?;
    let (head, body) = read_http_response(&mut s).map_err(|e| format!("PUT {path}: {e}"))?;
    let status = head.lines().next().unwrap_or_default();
    if status.split_whitespace().nth(1) != Some("200") {
        return Err(format!(
            "PUT {path}: {status}: {}",
            String::from_utf8_lossy(&body)
        ));
    }
    serde_json::from_slice(&body).map_err(|e| format!("PUT {path}: body not JSON: {e}"))
}

/// An HTTP response's head and its body (by `Content-Length`, else up to EOF).
fn read_http_response(s: &mut TcpStream) -> Result<(String, Vec<u8>), String> {
    let mut buf = Vec::new();
    let mut chunk = [0u8; 4096];
    let mut split: Option<(usize, Option<usize>)> = None;
    loop {
        if let Some((at, Some(len))) = split
            && buf.len() >= at + len
        {
            break;
        }
        let n = s.read(&mut chunk).map_err(|e| format!("read: {e}"))?;
        if n == 0 {
            break;
        }
        buf.extend_from_slice(&chunk[..n]);
        if split.is_none()
            && let Some(i) = buf.windows(4).position(|w| w == b"\r\n\r\n")
        {
            split = Some((i + 4, content_length(&String::from_utf8_lossy(&buf[..i]))));
        }
    }
    let (at, len) = split.ok_or("response ended inside its head")?;
    let head = String::from_utf8_lossy(&buf[..at]).into_owned();
    let end = len.map_or(buf.len(), |l| (at + l).min(buf.len()));
    Ok((head, buf[at..end].to_vec()))
}

/// The `Content-Length` of an HTTP head, if it has one.
fn content_length(head: &str) -> Option<usize> {
    head.lines().find_map(|l| {
        let (k, v) = l.split_once(':')?;
        k.trim()
            .eq_ignore_ascii_case("content-length")
            .then(|| v.trim().parse().ok())?
    })
}

/// One tab's own DevTools session.
pub struct Page {
    ws: WebSocket<TcpStream>,
    next_id: u64,
    errors: Vec<String>,
}

impl Page {
    /// Connects to the page WebSocket `ws_url` (`ws://HOST:PORT/devtools/page/ID`).
    fn connect(ws_url: &str) -> Result<Page, String> {
        let (host, _path) = split_ws_url(ws_url)?;
        let stream = connect(&host)?;
        stream
            .set_read_timeout(Some(Duration::from_secs(10)))
            .map_err(|e| format!("socket timeout: {e}"))?;
        let (ws, _) = tungstenite::client(ws_url, stream)
            .map_err(|e| format!("WebSocket handshake with {ws_url}: {e}"))?;
        ws.get_ref()
            .set_read_timeout(Some(READ_SLICE))
            .map_err(|e| format!("socket timeout: {e}"))?;
        Ok(Page {
            ws,
            next_id: 1,
            errors: Vec::new(),
        })
    }

    /// Sends the DevTools command `method` with `params` and waits (≤ 30 s) for its response:
    /// its `result`, or an error with its `error`. Events read meanwhile are recorded.
    pub fn call(&mut self, method: &str, params: Value) -> Result<Value, String> {
        let id = self.next_id;
        self.next_id += 1;
        let msg = json!({ "id": id, "method": method, "params": params }).to_string();
        self.ws
            .send(Message::text(msg))
            .map_err(|e| format!("{method}: send: {e}"))?;
        let deadline = Instant::now() + CALL_TIMEOUT;
        loop {
            let Some(v) = self.read_json(deadline, method)? else {
                continue;
            };
            if v.get("id").and_then(Value::as_u64) == Some(id) {
                if let Some(err) = v.get("error") {
                    return Err(format!("{method}: {err}"));
                }
                return Ok(v.get("result").cloned().unwrap_or(Value::Null));
            }
            if let Some(event) = v.get("method").and_then(Value::as_str) {
                if event == "Inspector.targetCrashed" {
                    return Err(format!("{method}: the page crashed"));
                }
                self.record(event, &v["params"]);
            }
        }
    }

    /// The next text message as JSON (`None` for other frames), failing past `deadline`.
    fn read_json(&mut self, deadline: Instant, method: &str) -> Result<Option<Value>, String> {
        use std::io::ErrorKind::{TimedOut, WouldBlock};
        match self.ws.read() {
            Ok(Message::Text(t)) => serde_json::from_str(t.as_str())
                .map(Some)
                .map_err(|e| format!("{method}: message not JSON: {e}")),
            Ok(Message::Close(f)) => Err(format!("{method}: DevTools closed the socket: {f:?}")),
            Ok(_) => Ok(None),
            Err(tungstenite::Error::Io(e)) if matches!(e.kind(), WouldBlock | TimedOut) => {
                if Instant::now() >= deadline {
                    Err(format!("{method}: no response within {CALL_TIMEOUT:?}"))
                } else {
                    Ok(None)
                }
            }
            Err(e) => Err(format!("{method}: read: {e}")),
        }
    }

    /// Keeps the console errors among the events.
    fn record(&mut self, event: &str, p: &Value) {
        let text = match event {
            "Runtime.consoleAPICalled"
                if matches!(p["type"].as_str(), Some("error" | "assert")) =>
            {
                let args = p["args"].as_array().map(Vec::as_slice).unwrap_or_default();
                args.iter().map(remote_text).collect::<Vec<_>>().join(" ")
            }
            "Runtime.exceptionThrown" => {
                let d = &p["exceptionDetails"];
                d["exception"]["description"]
                    .as_str()
                    .or(d["text"].as_str())
                    .unwrap_or("exception")
                    .to_string()
            }
            "Log.entryAdded" if p["entry"]["level"].as_str() == Some("error") => {
                let e = &p["entry"];
                let text = e["text"].as_str().unwrap_or_default();
                match e["url"].as_str() {
                    Some(url) if !url.is_empty() => format!("{text} ({url})"),
                    _ => text.to_string(),
                }
            }
            _ => return,
        };
        self.errors.push(text);
    }

    /// Every console error seen so far: `console.error`/`console.assert` calls, uncaught
    /// exceptions and error log entries (e.g. failed loads), in order of arrival. Events are
    /// read while commands wait for their responses: `eval` something first to catch up.
    pub fn errors(&self) -> Vec<String> {
        self.errors.clone()
    }

    /// `Runtime.evaluate` of `expr`: the outer error is the transport's, the inner one an
    /// exception thrown by the expression.
    fn evaluate(&mut self, expr: &str) -> Result<Result<Value, String>, String> {
        let params = json!({ "expression": expr, "returnByValue": true, "awaitPromise": true });
        let r = self.call("Runtime.evaluate", params)?;
        if let Some(d) = r.get("exceptionDetails") {
            let what = d["exception"]["description"]
                .as_str()
                .or(d["text"].as_str())
                .unwrap_or("exception");
            return Ok(Err(format!("`{expr}` threw: {what}")));
        }
        Ok(Ok(r["result"].get("value").cloned().unwrap_or(Value::Null)))
    }

    /// The value of the JavaScript expression `expr` (promises awaited; `undefined` and
    /// non-serialisable values are `null`); an exception in it is an error with its description.
    pub fn eval(&mut self, expr: &str) -> Result<Value, String> {
        self.evaluate(expr)?
    }

    /// Evaluates `expr` every 100 ms until its value is truthy (not null, false, 0 or "") and
    /// returns that value; exceptions count as not yet. Fails after `timeout`.
    pub fn wait_until(&mut self, expr: &str, timeout: Duration) -> Result<Value, String> {
        let deadline = Instant::now() + timeout;
        loop {
            let last = match self.evaluate(expr)? {
                Ok(v) if truthy(&v) => return Ok(v),
                Ok(v) => format!("last value {v}"),
                Err(e) => e,
            };
            if Instant::now() >= deadline {
                return Err(format!("`{expr}` not truthy within {timeout:?} ({last})"));
            }
            std::thread::sleep(Duration::from_millis(100));
        }
    }

    /// A PNG of the whole page (beyond the viewport) written to `path`.
    pub fn screenshot(&mut self, path: &Path) -> Result<(), String> {
        let params = json!({ "format": "png", "captureBeyondViewport": true });
        self.capture(params, path)
    }

    /// A PNG of the first element matching the CSS `selector` written to `path`.
    pub fn screenshot_element(&mut self, selector: &str, path: &Path) -> Result<(), String> {
        let sel = serde_json::to_string(selector).map_err(|e| format!("selector: {e}"))?;
        let expr = format!(
            "(() => {{ const e = document.querySelector({sel}); if (!e) return null; \
             const r = e.getBoundingClientRect(); \
             return {{ x: r.left + window.scrollX, y: r.top + window.scrollY, \
             width: r.width, height: r.height }}; }})()"
        );
        let rect = self.eval(&expr)?;
        if rect.is_null() {
            return Err(format!("no element matches {selector}"));
        }
        let num = |k: &str| {
            rect[k]
                .as_f64()
                .ok_or_else(|| format!("{selector}: no {k}"))
        };
        let (x, y, w, h) = (num("x")?, num("y")?, num("width")?, num("height")?);
        if w <= 0.0 || h <= 0.0 {
            return Err(format!("{selector} has an empty box ({w}×{h})"));
        }
        let clip = json!({ "x": x, "y": y, "width": w, "height": h, "scale": 1 });
        let params = json!({ "format": "png", "captureBeyondViewport": true, "clip": clip });
        self.capture(params, path)
    }

    /// `Page.captureScreenshot` with `params`, its image decoded into `path`.
    fn capture(&mut self, params: Value, path: &Path) -> Result<(), String> {
        use base64::Engine;
        let r = self.call("Page.captureScreenshot", params)?;
        let data = r["data"]
            .as_str()
            .ok_or("Page.captureScreenshot gave no data")?;
        let png = base64::engine::general_purpose::STANDARD
            .decode(data)
            .map_err(|e| format!("screenshot not base64: {e}"))?;
        std::fs::write(path, png).map_err(|e| format!("write {}: {e}", path.display()))
    }

    /// Emulates a `w`×`h` CSS-pixel viewport (device scale factor 1, not mobile).
    pub fn set_viewport(&mut self, w: u32, h: u32) -> Result<(), String> {
        let params = json!({ "width": w, "height": h, "deviceScaleFactor": 1, "mobile": false });
        self.call("Emulation.setDeviceMetricsOverride", params)
            .map(|_| ())
    }
}

/// A console argument as text: strings as they are, other values as JSON, else their
/// description.
fn remote_text(arg: &Value) -> String {
    match arg.get("value") {
        Some(Value::String(s)) => s.clone(),
        Some(v) => v.to_string(),
        None => arg["unserializableValue"]
            .as_str()
            .or(arg["description"].as_str())
            .unwrap_or_else(|| arg["type"].as_str().unwrap_or("?"))
            .to_string(),
    }
}

/// JavaScript truthiness of a JSON value (NaN arrives as null).
fn truthy(v: &Value) -> bool {
    match v {
        Value::Null => false,
        Value::Bool(b) => *b,
        Value::Number(n) => n.as_f64().is_some_and(|f| f != 0.0),
        Value::String(s) => !s.is_empty(),
        _ => true,
    }
}
