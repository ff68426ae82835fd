//! Headless Chromium, driven over its DevTools pipe: what the viewer's
//! browser tests need of the Chrome DevTools Protocol, and no more.
//!
//! With `--remote-debugging-pipe` Chromium reads protocol messages from
//! its file descriptor 3 and writes to 4, each a JSON object ended by a
//! NUL byte: a command `{"id", "method", "params", "sessionId"}` is
//! answered by `{"id", "result"}` or `{"id", "error"}`, among events
//! (`{"method", ...}`) that these tests do not use. No websocket, no
//! port, no download: the protocol's own commands, named as the protocol
//! names them (<https://chromedevtools.github.io/devtools-protocol/>).

use e2e_tests::{deadline, wait_for};
use serde_json::{Value, json};
use std::io::{BufRead, BufReader, Write};
use std::os::fd::AsRawFd;
use std::os::unix::process::CommandExt;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::mpsc::{Receiver, RecvTimeoutError};

/// A headless Chromium with one page, attached.
pub struct Chromium {
    child: Child,
    to: std::io::PipeWriter,
    from: Receiver<Value>,
    next_id: u64,
    /// The page's session: page commands go to it.
    session: String,
    /// The browser's own profile folder, removed with it.
    profile: std::path::PathBuf,
}

impl Chromium {
    /// Starts `exe` headless with a `window` of that size and `flags`, and
    /// opens a blank page.
    pub fn start(exe: &Path, window: (u32, u32), flags: &[&str]) -> Self {
        let (to_read, to) = std::io::pipe().expect("a pipe to Chromium");
        let (from, from_write) = std::io::pipe().expect("a pipe from Chromium");
        let profile = std::env::temp_dir().join(format!(
            "td3dwa-chromium-{}-{}",
            std::process::id(),
            NEXT_PROFILE.fetch_add(1, std::sync::atomic::Ordering::Relaxed)
        ));
        let (r, w) = (to_read.as_raw_fd(), from_write.as_raw_fd());
        let mut cmd = Command::new(exe);
        cmd.args([
            "--headless",
            "--no-sandbox",
            "--remote-debugging-pipe",
            &format!("--window-size={},{}", window.0, window.1),
            &format!("--user-data-dir={}", profile.display()),
        ])
        .args(flags)
        .arg("about:blank")
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null());
        // SAFETY: between fork and exec, only async-signal-safe calls
        // (fcntl, dup2) on descriptors this process owns. Each end is
        // first copied above 10, so that a pipe end that happens to be 3
        // or 4 already is not lost, then moved to 3 and 4, where dup2
        // clears close-on-exec.
        unsafe {
            cmd.pre_exec(move || {
                let a = libc::fcntl(r, libc::F_DUPFD_CLOEXEC, 10);
                let b = libc::fcntl(w, libc::F_DUPFD_CLOEXEC, 10);
                if a < 0 || b < 0 || libc::dup2(a, 3) < 0 || libc::dup2(b, 4) < 0 {
                    return Err(std::io::Error::last_os_error());
                }
                Ok(())
            });
        }
        let child = cmd.spawn().expect("starting Chromium");
        // Only Chromium holds these ends now: its exit ends our reads.
        drop((to_read, from_write));
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            let mut from = BufReader::new(from);
            let mut message = Vec::new();
            while from.read_until(0, &mut message).is_ok_and(|n| n > 0) {
                message.pop_if(|b| *b == 0);
                if let Ok(v) = serde_json::from_slice::<Value>(&message)
                    && tx.send(v).is_err()
                {
                    break;
                }
                message.clear();
            }
        });
        let mut chromium = Self {
            child,
            to,
            from: rx,
            next_id: 0,
            session: String::new(),
            profile,
        };
        let target = chromium.call("Target.createTarget", json!({ "url": "about:blank" }));
        let target = target["targetId"]
            .as_str()
            .expect("a target id")
            .to_string();
        let attached = chromium.call(
            "Target.attachToTarget",
            json!({ "targetId": target, "flatten": true }),
        );
        chromium.session = attached["sessionId"]
            .as_str()
            .expect("a session id")
            .to_string();
        chromium
    }

    /// Sends `method` with `params` (to the page, once attached) and
    /// returns its result; an error answer fails the test.
    pub fn call(&mut self, method: &str, params: Value) -> Value {
        self.try_call(method, params)
            .unwrap_or_else(|e| panic!("{method}: Chromium answered {e}"))
    }

    /// [`Chromium::call`], with Chromium's error answer as an error (a
    /// lost answer or a dead browser still fails the test).
    pub fn try_call(&mut self, method: &str, params: Value) -> Result<Value, Value> {
        self.next_id += 1;
        let id = self.next_id;
        let mut message = json!({ "id": id, "method": method, "params": params });
        if !self.session.is_empty() {
            message["sessionId"] = json!(self.session);
        }
        let mut bytes = serde_json::to_vec(&message).unwrap();
        bytes.push(0);
        self.to
            .write_all(&bytes)
            .unwrap_or_else(|e| panic!("{method}: writing to Chromium: {e}"));
        let limit = std::time::Instant::now() + deadline();
        loop {
            let left = limit.saturating_duration_since(std::time::Instant::now());
            match self.from.recv_timeout(left) {
                Ok(v) if v["id"] == id => {
                    return match v.get("error") {
                        Some(e) => Err(e.clone()),
                        None => Ok(v["result"].clone()),
                    };
                }
                // An event, or the answer to another command.
                Ok(_) => {}
                Err(RecvTimeoutError::Timeout) => {
                    panic!(
                        "{method}: no answer from Chromium in {} s",
                        deadline().as_secs()
                    )
                }
                Err(RecvTimeoutError::Disconnected) => panic!("{method}: Chromium exited"),
            }
        }
    }

    /// Loads `url` and waits until the page's document has loaded.
    pub fn navigate(&mut self, url: &str) {
        let r = self.call("Page.navigate", json!({ "url": url }));
        assert!(r.get("errorText").is_none(), "loading {url}: {r}");
        let ready = json!({ "expression": "document.readyState", "returnByValue": true });
        wait_for(
            &format!("{url} to load"),
            || {
                // Asked while the old page goes, it may answer an error.
                let r = self.try_call("Runtime.evaluate", ready.clone()).ok()?;
                (r["result"]["value"] == "complete").then_some(())
            },
            String::new,
        );
    }

    /// Evaluates `expr` in the page (a promise is awaited); its value as
    /// JSON.
    pub fn eval(&mut self, expr: &str) -> Value {
        let r = self.call(
            "Runtime.evaluate",
            json!({ "expression": expr, "returnByValue": true, "awaitPromise": true }),
        );
        if let Some(e) = r.get("exceptionDetails") {
            panic!("{expr}: {e}");
        }
        r["result"]["value"].clone()
    }

    /// Waits until an element matches `selector`.
    pub fn wait_for_element(&mut self, selector: &str) {
        let probe = format!("document.querySelector({}) !== null", json!(selector));
        wait_for(
            &format!("an element {selector}"),
            || (self.eval(&probe) == true).then_some(()),
            String::new,
        );
    }

    /// Clicks the middle of the element that `selector` matches, as a
    /// user's mouse does: moved there, pressed, released.
    pub fn click(&mut self, selector: &str) {
        let at = self.eval(&format!(
            "(() => {{ const e = document.querySelector({}); if (!e) return null; \
             e.scrollIntoView({{block: 'center', inline: 'center'}}); \
             const r = e.getBoundingClientRect(); \
             return [r.left + r.width / 2, r.top + r.height / 2]; }})()",
            json!(selector)
        ));
        let (x, y) = match (at[0].as_f64(), at[1].as_f64()) {
            (Some(x), Some(y)) => (x, y),
            _ => panic!("no element {selector} to click"),
        };
        for kind in ["mouseMoved", "mousePressed", "mouseReleased"] {
            let mut event = json!({ "type": kind, "x": x, "y": y });
            if kind != "mouseMoved" {
                event["button"] = json!("left");
                event["clickCount"] = json!(1);
            }
            self.call("Input.dispatchMouseEvent", event);
        }
    }
}

/// Each browser's own profile folder, within one test process.
static NEXT_PROFILE: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);

impl Drop for Chromium {
    /// A test that ends, passing or not, leaves no browser running and
    /// nothing on disk: asked to close, Chromium removes its own files
    /// (its singleton socket under the temporary folder), and is killed
    /// if it has not exited within the deadline.
    fn drop(&mut self) {
        let close = b"{\"id\":0,\"method\":\"Browser.close\"}\0";
        if self.to.write_all(close).is_ok() {
            let limit = std::time::Instant::now() + deadline();
            while matches!(self.child.try_wait(), Ok(None)) && std::time::Instant::now() < limit {
                // A poll interval, not a synchronisation.
                std::thread::sleep(std::time::Duration::from_millis(20));
            }
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
        let _ = std::fs::remove_dir_all(&self.profile);
    }
}
