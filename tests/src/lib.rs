//! Helpers for the end-to-end tests in `tests/tests/`: they run the real
//! binaries as processes.
//!
//! A test that needs another process to have done something waits for
//! that condition (a file, a line in a log, a figure in `launch status`)
//! with [`wait_for`], never for a fixed time: the suite must hold on a
//! machine several times slower than a developer's, and loaded. The
//! deadline is generous ([`deadline`]) and a miss names what was awaited.

pub mod netns;

use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Output, Stdio};
use std::sync::{Arc, Mutex, OnceLock};
use std::time::{Duration, Instant};

/// The path of a workspace binary, built once per test run with the same
/// profile as the tests themselves.
pub fn binary(name: &str) -> PathBuf {
    static BUILT: OnceLock<()> = OnceLock::new();
    let exe = std::env::current_exe().expect("test executable path");
    // target/<profile>/deps/<test> -> target/<profile>
    let profile_dir = exe
        .parent()
        .and_then(|p| p.parent())
        .expect("target/<profile>")
        .to_path_buf();
    BUILT.get_or_init(|| {
        let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
        let mut cmd = Command::new(cargo);
        // The whole workspace with all its targets: the same features as
        // `cargo test --workspace` resolves, so nothing is compiled again.
        cmd.args(["build", "--quiet", "--workspace", "--all-targets"]);
        // Without what `cargo test` set for this test (the package's name,
        // folder and version): a build script that reads one of these
        // declares it an input (ring's does, CARGO_PKG_NAME among them),
        // and cargo compares it with its own environment, so these values
        // would build ring, and everything above it, again.
        for (name, _) in std::env::vars_os() {
            let name = name.to_string_lossy();
            if [
                "CARGO_PKG_",
                "CARGO_MANIFEST_",
                "CARGO_CRATE_",
                "CARGO_BIN_",
            ]
            .iter()
            .any(|p| name.starts_with(p))
                || ["CARGO_PRIMARY_PACKAGE", "CARGO_TARGET_TMPDIR", "OUT_DIR"].contains(&&*name)
            {
                cmd.env_remove(&*name);
            }
        }
        if profile_dir.file_name().is_some_and(|n| n == "release") {
            cmd.arg("--release");
        }
        let status = cmd
            .current_dir(env!("CARGO_MANIFEST_DIR"))
            .status()
            .expect("running cargo build");
        assert!(
            status.success(),
            "cargo build --workspace --all-targets failed"
        );
    });
    profile_dir.join(name)
}

/// Runs `launch` with `args`.
pub fn launch(args: &[&str]) -> Output {
    Command::new(binary("launch"))
        .args(args)
        .output()
        .expect("running launch")
}

/// A fresh, empty scratch folder for one test. It is removed when the
/// test passes and kept when it fails, for the reader of the failure
/// (its path is in the messages): a suite run leaves nothing behind, so
/// runs after runs do not fill the disk (the copied-model test alone
/// writes 150 MB).
pub fn scratch(test: &str) -> Scratch {
    let dir = std::env::temp_dir().join(format!("td3dwa-e2e-{}-{test}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("scratch folder");
    Scratch(dir)
}

/// A test's scratch folder ([`scratch`]); derefs to its path.
pub struct Scratch(PathBuf);

impl std::ops::Deref for Scratch {
    type Target = Path;
    fn deref(&self) -> &Path {
        &self.0
    }
}

impl AsRef<Path> for Scratch {
    fn as_ref(&self) -> &Path {
        &self.0
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        if std::thread::panicking() {
            eprintln!("kept the failed test's folder {}", self.0.display());
        } else {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }
}

pub fn text(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes).into_owned()
}

/// A file's text, or empty while it does not exist yet.
pub fn read(path: &Path) -> String {
    std::fs::read(path).map(|b| text(&b)).unwrap_or_default()
}

/// How long a test waits for a condition before it fails: 300 s, or
/// `TD3DWA_TEST_DEADLINE_S` seconds. Each condition that the tests wait
/// for takes well under 10 s on a quiet developer's machine.
pub fn deadline() -> Duration {
    let secs = std::env::var("TD3DWA_TEST_DEADLINE_S")
        .ok()
        .and_then(|s| s.parse::<u64>().ok())
        .unwrap_or(300);
    Duration::from_secs(secs)
}

/// Polls `probe` until it gives a value, and returns it. Past
/// [`deadline`] the test fails, naming `what` it waited for and, through
/// `context`, what it saw meanwhile (a log, say).
pub fn wait_for<T>(
    what: &str,
    mut probe: impl FnMut() -> Option<T>,
    context: impl Fn() -> String,
) -> T {
    let limit = deadline();
    let start = Instant::now();
    loop {
        if let Some(v) = probe() {
            return v;
        }
        assert!(
            start.elapsed() < limit,
            "waited {} s for {what}; saw:\n{}",
            limit.as_secs(),
            context()
        );
        // A poll interval, not a synchronisation.
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// A child process whose stdout and stderr are read as they come, so
/// that a test can wait for a line while it runs.
pub struct Spawned {
    child: Child,
    stdout: Arc<Mutex<Vec<u8>>>,
    stderr: Arc<Mutex<Vec<u8>>>,
    readers: Vec<std::thread::JoinHandle<()>>,
}

fn drain(
    mut from: impl Read + Send + 'static,
    into: Arc<Mutex<Vec<u8>>>,
) -> std::thread::JoinHandle<()> {
    std::thread::spawn(move || {
        let mut buf = [0u8; 4096];
        while let Ok(n) = from.read(&mut buf) {
            if n == 0 {
                break;
            }
            into.lock().unwrap().extend_from_slice(&buf[..n]);
        }
    })
}

impl Spawned {
    /// Starts a workspace binary with `args`.
    pub fn start(bin: &str, args: &[&str]) -> Self {
        Self::start_in(Path::new("."), bin, args)
    }

    /// Starts a workspace binary with `args` in folder `cwd`.
    pub fn start_in(cwd: &Path, bin: &str, args: &[&str]) -> Self {
        Self::start_with(cwd, &[], bin, args)
    }

    /// Starts a workspace binary with `args` in folder `cwd`, with the
    /// environment variables `env` set.
    pub fn start_with(cwd: &Path, env: &[(&str, &Path)], bin: &str, args: &[&str]) -> Self {
        let mut cmd = Command::new(binary(bin));
        cmd.current_dir(cwd).envs(env.iter().copied()).args(args);
        Self::spawn(cmd)
    }

    /// Starts `cmd`, its output read as it comes.
    pub fn spawn(mut cmd: Command) -> Self {
        let mut child = cmd
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap_or_else(|e| panic!("starting {cmd:?}: {e}"));
        let (stdout, stderr) = (Arc::default(), Arc::default());
        let readers = vec![
            drain(child.stdout.take().unwrap(), Arc::clone(&stdout)),
            drain(child.stderr.take().unwrap(), Arc::clone(&stderr)),
        ];
        Self {
            child,
            stdout,
            stderr,
            readers,
        }
    }

    pub fn id(&self) -> u32 {
        self.child.id()
    }

    /// What it printed on stdout so far.
    pub fn stdout(&self) -> String {
        text(&self.stdout.lock().unwrap())
    }

    /// What it printed on stderr so far.
    pub fn stderr(&self) -> String {
        text(&self.stderr.lock().unwrap())
    }

    /// Waits until its stderr contains `needle`.
    pub fn wait_for_stderr(&self, needle: &str) {
        wait_for(
            &format!("{needle:?} on stderr"),
            || self.stderr().contains(needle).then_some(()),
            || self.stderr(),
        );
    }

    /// Waits until its stdout contains `needle`.
    pub fn wait_for_stdout(&self, needle: &str) {
        wait_for(
            &format!("{needle:?} on stdout"),
            || self.stdout().contains(needle).then_some(()),
            || format!("stdout:\n{}\nstderr:\n{}", self.stdout(), self.stderr()),
        );
    }

    /// Sends `signal` (as `kill` takes it: `-INT`, `-KILL`) to it.
    pub fn signal(&self, signal: &str) {
        let ok = Command::new("kill")
            .args([signal, &self.child.id().to_string()])
            .status()
            .expect("running kill")
            .success();
        assert!(ok, "kill {signal} {}", self.child.id());
    }

    /// Waits for it to exit (within [`deadline`]) and returns its status
    /// and everything it printed: (status, stdout, stderr).
    pub fn finish(mut self) -> (ExitStatus, String, String) {
        let (child, stderr) = (&mut self.child, &self.stderr);
        let status = wait_for(
            "the process to exit",
            || child.try_wait().expect("waiting for the child"),
            || text(&stderr.lock().unwrap()),
        );
        for r in self.readers.drain(..) {
            let _ = r.join();
        }
        (status, self.stdout(), self.stderr())
    }
}

impl Drop for Spawned {
    /// A test that fails midway leaves nothing running.
    fn drop(&mut self) {
        if matches!(self.child.try_wait(), Ok(None)) {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// Sends `sig` (`-KILL`, `-STOP`...) to every process whose command line
/// matches `pattern`; fails when none does.
pub fn signal(sig: &str, pattern: &str) {
    let ok = Command::new("pkill")
        .args([sig, "-f", pattern])
        .status()
        .unwrap()
        .success();
    assert!(ok, "nothing matched {pattern}");
}

/// What still runs with `--run RUN ` on its command line.
pub fn left_running(run: &str) -> String {
    let ps = Command::new("pgrep")
        .args(["-fa", &format!("--run {run} ")])
        .output()
        .unwrap();
    text(&ps.stdout).trim().to_string()
}

/// Waits until `launch status --run` shows what `ok` wants, and returns
/// that output.
pub fn wait_for_status(run: &str, what: &str, ok: impl Fn(&str) -> bool) -> String {
    let last = std::cell::RefCell::new(String::new());
    wait_for(
        what,
        || {
            let o = launch(&["status", "--run", run]);
            assert!(o.status.success(), "{}", text(&o.stderr));
            let out = text(&o.stdout);
            *last.borrow_mut() = out.clone();
            ok(&out).then_some(out)
        },
        || last.borrow().clone(),
    )
}

/// A training configuration small enough for tests (`small.toml` in
/// `dir`): a short warmup, small batches and networks.
pub fn small_config(dir: &Path) -> PathBuf {
    let cfg = dir.join("small.toml");
    std::fs::write(
        &cfg,
        "warmup = 200\nbatch = 32\ncapacity = 20000\n[td3]\nhidden = 16\n",
    )
    .expect("writing small.toml");
    cfg
}

/// Starts `launch train --actors ACTORS --episodes EPISODES` with the
/// small configuration, runs under `dir/runs`, and `extra` flags, in the
/// background.
pub fn start_graph(dir: &Path, run: &str, actors: &str, episodes: &str, extra: &[&str]) -> Spawned {
    let cfg = small_config(dir);
    let runs = dir.join("runs");
    let mut args = vec![
        "train",
        "--actors",
        actors,
        "--episodes",
        episodes,
        "--config",
        cfg.to_str().unwrap(),
        "--runs",
        runs.to_str().unwrap(),
        "--run",
        run,
    ];
    args.extend_from_slice(extra);
    Spawned::start("launch", &args)
}

/// The figure `key=VALUE` in the line of `out` that starts with
/// `prefix`; fails naming what is missing.
pub fn printed(out: &str, prefix: &str, key: &str) -> f64 {
    let line = out
        .lines()
        .find(|l| l.starts_with(prefix))
        .unwrap_or_else(|| panic!("no {prefix:?} line in {out}"));
    line.split(&format!("{key}="))
        .nth(1)
        .and_then(|v| v.split_whitespace().next())
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("no {key} in {line}"))
}
