//! `launch view --live`: a folder's newest recording played to Foxglove
//! over the Foxglove WebSocket protocol, with the recordings' own topics
//! and schemas ([`planner_proc::record::topics`]) and messages
//! ([`Recording::timeline`]).
//!
//! Three parts, the first two free of sockets:
//!
//! - [`Follower`] picks what to play: the newest readable recording
//!   under PATH (a recording, or a folder's `*.mcap` and its
//!   `recordings/` folder). Newest is the latest modification time, then
//!   the greatest name. Every file is untrusted: one over
//!   [`MAX_FILE_BYTES`] is refused by its size before it is read, one
//!   that does not decode is skipped, each with one stderr line naming
//!   the file and counted in [`Follower::skipped`]; a file is tried
//!   again only once it changes.
//! - [`play`] sends a timeline paced at its simulated time (`t_ns`),
//!   divided by a speed, on a [`Clock`].
//! - [`LiveServer`]: the `foxglove` crate's WebSocket server on its own
//!   [`foxglove::Context`], one raw channel per topic.
//!
//! [`serve`] ties them: it plays the newest recording to its end, then
//! takes the newest again: the same one is looped, a newer one is
//! switched to (recordings written in between are passed over). So a
//! new episode starts at the end of the current play, never mid-way.

use anyhow::Context as _;
use planner_proc::record::{Recording, TimedMessage, Topic};
use std::collections::HashSet;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant, SystemTime};

/// The largest recording read (a long training episode is a few MiB).
pub const MAX_FILE_BYTES: u64 = 256 << 20;

/// How long a wait for a recording sleeps between looks at the folder.
pub const POLL: Duration = Duration::from_secs(1);

/// The pause after a play, before the next.
pub const BETWEEN_PLAYS: Duration = Duration::from_secs(1);

/// The longest sleep between two looks at the stop flag.
const STOP_CHECK: Duration = Duration::from_millis(100);

/// A file as it was when listed; a file that is rewritten is another.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct FileState {
    pub path: PathBuf,
    pub len: u64,
    pub modified: SystemTime,
}

/// A recording ready to play.
#[derive(Debug, Clone)]
pub struct Episode {
    pub file: FileState,
    pub recording: Recording,
    pub timeline: Vec<TimedMessage>,
}

impl Episode {
    /// One line for the terminal: the file and what it holds.
    pub fn describe(&self) -> String {
        let i = &self.recording.info;
        format!(
            "playing {}: {} {} seed {} ({}), {} steps, {:.1} s simulated, {}",
            self.file.path.display(),
            i.scenario,
            i.planner,
            i.seed,
            i.source,
            self.recording.steps.len(),
            self.timeline.last().map_or(0.0, |m| m.t_ns as f64 * 1e-9),
            self.recording.result.outcome,
        )
    }
}

/// Reads and decodes a recording, refusing one over `max_bytes` by its
/// size before reading it.
pub fn load(file: &FileState, max_bytes: u64) -> anyhow::Result<Episode> {
    let path = &file.path;
    anyhow::ensure!(
        file.len <= max_bytes,
        "{} bytes, over the {max_bytes} bytes a recording may have",
        file.len
    );
    let mut bytes = Vec::new();
    std::fs::File::open(path)
        .context("opening")?
        // The file may have grown since it was listed.
        .take(max_bytes + 1)
        .read_to_end(&mut bytes)
        .context("reading")?;
    anyhow::ensure!(
        bytes.len() as u64 <= max_bytes,
        "over the {max_bytes} bytes a recording may have"
    );
    // The error's own text: its source is already in it.
    let recording = Recording::from_mcap(&bytes).map_err(|e| anyhow::anyhow!("{e}"))?;
    let timeline = recording.timeline()?;
    Ok(Episode {
        file: file.clone(),
        recording,
        timeline,
    })
}

/// The recording files under `path` as they are now (a file itself, or
/// a folder's, as `launch view` lists them).
fn listing(path: &Path) -> anyhow::Result<Vec<FileState>> {
    let files = if path.is_dir() {
        crate::cmd::view::recording_files(path)?
    } else {
        vec![path.to_path_buf()]
    };
    let mut out = Vec::with_capacity(files.len());
    for p in files {
        // A file removed since the listing is simply not there.
        let Ok(m) = std::fs::metadata(&p) else {
            continue;
        };
        if m.is_file() {
            out.push(FileState {
                len: m.len(),
                modified: m.modified().unwrap_or(SystemTime::UNIX_EPOCH),
                path: p,
            });
        }
    }
    Ok(out)
}

/// Follows PATH: which recording to play next.
#[derive(Debug)]
pub struct Follower {
    path: PathBuf,
    max_bytes: u64,
    playing: Option<FileState>,
    bad: HashSet<FileState>,
    last_error: Option<String>,
    /// How many files were skipped (each counted once while unchanged).
    pub skipped: usize,
}

impl Follower {
    pub fn new(path: impl Into<PathBuf>, max_bytes: u64) -> Self {
        Self {
            path: path.into(),
            max_bytes,
            playing: None,
            bad: HashSet::new(),
            last_error: None,
            skipped: 0,
        }
    }

    /// The newest readable recording when it is not the one playing
    /// (then it is the one playing); `None` to keep playing the current
    /// one, or to keep waiting when there is none. Files that do not
    /// read are reported on stderr, counted and passed over.
    pub fn newer(&mut self) -> Option<Episode> {
        let mut files = match listing(&self.path) {
            Ok(files) => files,
            Err(e) => {
                // Reported once, not at every look.
                let e = format!("{e:#}");
                if self.last_error.as_ref() != Some(&e) {
                    eprintln!("{}: {e}", self.path.display());
                    self.last_error = Some(e);
                }
                return None;
            }
        };
        self.last_error = None;
        files.sort_by(|a, b| {
            (b.modified, b.path.file_name()).cmp(&(a.modified, a.path.file_name()))
        });
        for f in files {
            if self.playing.as_ref() == Some(&f) {
                return None;
            }
            if self.bad.contains(&f) {
                continue;
            }
            match load(&f, self.max_bytes) {
                Ok(episode) => {
                    self.playing = Some(f);
                    return Some(episode);
                }
                Err(e) => {
                    eprintln!("skipping {}: {e:#}", f.path.display());
                    self.skipped += 1;
                    self.bad.insert(f);
                }
            }
        }
        None
    }
}

/// Time as [`play`] sees it.
pub trait Clock {
    /// Time since some fixed instant.
    fn now(&self) -> Duration;
    fn sleep(&mut self, d: Duration);
}

/// The machine's monotonic clock.
#[derive(Debug)]
pub struct WallClock(Instant);

impl Default for WallClock {
    fn default() -> Self {
        Self(Instant::now())
    }
}

impl Clock for WallClock {
    fn now(&self) -> Duration {
        self.0.elapsed()
    }
    fn sleep(&mut self, d: Duration) {
        std::thread::sleep(d);
    }
}

/// When a message at simulated `t_ns` is due, after the play's start,
/// at `speed` times the simulated pace.
pub fn due(t_ns: u64, speed: f64) -> Duration {
    Duration::from_secs_f64(t_ns as f64 * 1e-9 / speed)
}

/// Sleeps on `clock` until `until`, in short sleeps so that `stop` is
/// seen; false when stopped.
fn wait_until(clock: &mut impl Clock, until: Duration, stop: &AtomicBool) -> bool {
    loop {
        if stop.load(Ordering::SeqCst) {
            return false;
        }
        let now = clock.now();
        if now >= until {
            return true;
        }
        clock.sleep((until - now).min(STOP_CHECK));
    }
}

/// Sends `timeline` in order, each message when it is [`due`] after the
/// first one's time; false when `stop` ended it early.
pub fn play(
    timeline: &[TimedMessage],
    speed: f64,
    clock: &mut impl Clock,
    stop: &AtomicBool,
    mut send: impl FnMut(&TimedMessage),
) -> bool {
    let start = clock.now();
    let t0 = timeline.first().map_or(0, |m| m.t_ns);
    for m in timeline {
        if !wait_until(clock, start + due(m.t_ns - t0, speed), stop) {
            return false;
        }
        send(m);
    }
    true
}

/// The `foxglove` crate's WebSocket server on localhost, one channel per
/// recording topic.
pub struct LiveServer {
    handle: foxglove::WebSocketServerHandle,
    channels: Vec<Arc<foxglove::RawChannel>>,
    // The channels' context: the server's, not the process's global one.
    _context: Arc<foxglove::Context>,
    gate: Gate,
}

impl LiveServer {
    /// Listens on 127.0.0.1:`port` (0: a free port) and advertises
    /// `topics`.
    pub fn start(port: u16, topics: &[Topic]) -> anyhow::Result<Self> {
        let context = foxglove::Context::new();
        let channels = topics
            .iter()
            .map(|t| {
                context
                    .channel_builder(t.topic)
                    .schema(foxglove::Schema::new(
                        t.schema_name.clone(),
                        t.schema_encoding.clone(),
                        t.schema.clone(),
                    ))
                    .message_encoding(t.message_encoding)
                    .build_raw()
                    .with_context(|| format!("channel {}", t.topic))
            })
            .collect::<anyhow::Result<Vec<_>>>()?;
        // The clients' port is the gate's; the server itself listens on a
        // free loopback port behind it.
        let gate = Gate::bind(port).with_context(|| format!("listening on 127.0.0.1:{port}"))?;
        let handle = foxglove::WebSocketServer::new()
            .name("td3-dwa")
            .context(&context)
            .bind("127.0.0.1", 0)
            .start_blocking()
            .context("starting the Foxglove server on a loopback port")?;
        let gate = gate.open(handle.port())?;
        Ok(Self {
            handle,
            channels,
            _context: context,
            gate,
        })
    }

    pub fn port(&self) -> u16 {
        self.gate.port
    }

    /// The address clients connect to.
    pub fn url(&self) -> String {
        format!("ws://127.0.0.1:{}", self.port())
    }

    /// The Foxglove app's address with this server as its data source.
    pub fn app_url(&self) -> String {
        foxglove::AppUrl::new()
            .with_websocket(self.url())
            .to_string()
    }

    /// Sends `m` to the clients subscribed to its topic, logged now.
    pub fn send(&self, m: &TimedMessage) {
        if let Some(c) = self.channels.get(m.topic) {
            c.log_with_meta(&m.data, foxglove::PartialMetadata::with_log_time(now_ns()));
        }
    }

    /// Closes the connections and stops listening.
    pub fn stop(self) {
        self.gate.close();
        self.handle.stop().wait_blocking();
    }
}

/// The most a request's head may hold before it is refused, bytes.
const MAX_HEAD: usize = 16 << 10;

/// How long a client may take to send its request's head.
const HEAD_TIMEOUT: Duration = Duration::from_secs(5);

/// The live server's front door on 127.0.0.1: it reads each request's
/// head, refuses with `403` one whose `Host` is not this server's own
/// loopback address (DNS rebinding) or whose `Origin` is a web page other
/// than the Foxglove app's or one served from loopback (any site the user
/// visits could otherwise read the recording being played), and passes
/// the rest, bytes unchanged, to the Foxglove server behind it. The
/// `foxglove` crate's server has no hook for either header.
struct Gate {
    port: u16,
    listener: Option<std::net::TcpListener>,
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Gate {
    fn bind(port: u16) -> std::io::Result<Self> {
        let listener = std::net::TcpListener::bind(("127.0.0.1", port))?;
        Ok(Self {
            port: listener.local_addr()?.port(),
            listener: Some(listener),
            stop: Arc::new(AtomicBool::new(false)),
            thread: None,
        })
    }

    /// Starts passing admitted connections to `inner` (a loopback port).
    fn open(mut self, inner: u16) -> anyhow::Result<Self> {
        let listener = self.listener.take().expect("bound, not yet open");
        let (stop, port) = (self.stop.clone(), self.port);
        self.thread = Some(std::thread::Builder::new().name("live-gate".into()).spawn(
            move || {
                for conn in listener.incoming() {
                    if stop.load(Ordering::Relaxed) {
                        break;
                    }
                    let Ok(conn) = conn else { continue };
                    let _ = std::thread::Builder::new()
                        .name("live-conn".into())
                        .spawn(move || pass(conn, port, inner));
                }
            },
        )?);
        Ok(self)
    }

    fn close(mut self) {
        self.stop.store(true, Ordering::Relaxed);
        // Wakes the accept.
        let _ = std::net::TcpStream::connect(("127.0.0.1", self.port));
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// One client of the gate on `port`: refused, or joined to `inner`.
fn pass(mut client: std::net::TcpStream, port: u16, inner: u16) {
    use std::io::Write;
    let _ = client.set_read_timeout(Some(HEAD_TIMEOUT));
    let mut head = Vec::with_capacity(1024);
    let mut buf = [0u8; 2048];
    let end = loop {
        if let Some(i) = head.windows(4).position(|w| w == b"\r\n\r\n") {
            break Some(i + 4);
        }
        if head.len() > MAX_HEAD {
            break None;
        }
        match client.read(&mut buf) {
            Ok(0) | Err(_) => return,
            Ok(n) => head.extend_from_slice(&buf[..n]),
        }
    };
    let verdict = match end {
        Some(end) => admit(&String::from_utf8_lossy(&head[..end]), port),
        None => Err(format!("a request head over {MAX_HEAD} bytes")),
    };
    if let Err(why) = verdict {
        let body = format!("refused: {why}\n");
        let _ = write!(
            client,
            "HTTP/1.1 403 Forbidden\r\nContent-Type: text/plain\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}",
            body.len()
        );
        return;
    }
    let _ = client.set_read_timeout(None);
    let Ok(mut server) = std::net::TcpStream::connect(("127.0.0.1", inner)) else {
        return;
    };
    if server.write_all(&head).is_err() {
        return;
    }
    let (Ok(mut from_client), Ok(mut to_client)) = (client.try_clone(), server.try_clone()) else {
        return;
    };
    let up = std::thread::spawn(move || {
        let _ = std::io::copy(&mut from_client, &mut server);
        let _ = server.shutdown(std::net::Shutdown::Write);
    });
    let _ = std::io::copy(&mut to_client, &mut client);
    let _ = client.shutdown(std::net::Shutdown::Both);
    let _ = up.join();
}

/// Whether a request's head (`head`, up to its blank line) may reach the
/// live server on `port`; why not, otherwise.
pub fn admit(head: &str, port: u16) -> Result<(), String> {
    let header = |name: &str| {
        head.split("\r\n").skip(1).find_map(|line| {
            let (k, v) = line.split_once(':')?;
            k.trim().eq_ignore_ascii_case(name).then(|| v.trim())
        })
    };
    match header("Host") {
        Some(h) if crate::cmd::view::own_host(h, port) => {}
        Some(h) => {
            return Err(format!(
                "Host {h:?} is not this server's address (127.0.0.1:{port} or localhost:{port})"
            ));
        }
        None => return Err("no Host header".into()),
    }
    match header("Origin") {
        // Not a browser page: a client program sends none.
        None => Ok(()),
        Some(o) if allowed_origin(o) => Ok(()),
        Some(o) => Err(format!(
            "Origin {o:?}: only the Foxglove app ({FOXGLOVE_APP}) and pages served from loopback may connect"
        )),
    }
}

/// The Foxglove app's origin.
pub const FOXGLOVE_APP: &str = "https://app.foxglove.dev";

/// The Foxglove app, or a page served from loopback (any port).
fn allowed_origin(origin: &str) -> bool {
    let o = origin.to_ascii_lowercase();
    o == FOXGLOVE_APP
        || ["http://127.0.0.1", "http://localhost", "http://[::1]"]
            .iter()
            .any(|base| {
                o.strip_prefix(base).is_some_and(|rest| {
                    rest.is_empty()
                        || rest
                            .strip_prefix(':')
                            .is_some_and(|p| !p.is_empty() && p.bytes().all(|b| b.is_ascii_digit()))
                })
            })
}

fn now_ns() -> u64 {
    SystemTime::now()
        .duration_since(SystemTime::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

/// Plays what `follower` gives to `send` until `stop`: the newest
/// recording to its end, then the newest again (a newer one, or the same
/// once more), with `on_new` told of each new one.
pub fn serve(
    follower: &mut Follower,
    speed: f64,
    clock: &mut impl Clock,
    stop: &AtomicBool,
    mut on_new: impl FnMut(&Episode),
    mut send: impl FnMut(&TimedMessage),
) {
    let mut current: Option<Episode> = None;
    while !stop.load(Ordering::SeqCst) {
        if let Some(e) = follower.newer() {
            on_new(&e);
            current = Some(e);
        }
        let pause = match &current {
            Some(e) => {
                if !play(&e.timeline, speed, clock, stop, &mut send) {
                    return;
                }
                BETWEEN_PLAYS
            }
            None => POLL,
        };
        let until = clock.now() + pause;
        if !wait_until(clock, until, stop) {
            return;
        }
    }
}

/// Whether `s` is a speed: a finite number above 0.
pub fn parse_speed(s: &str) -> Result<f64, String> {
    s.parse::<f64>()
        .ok()
        .filter(|&x| common::check::positive(("--speed", x)).is_ok())
        .ok_or_else(|| format!("{s:?} is not a speed (a number above 0, 1 = simulated pace)"))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::cell::Cell;
    use std::rc::Rc;

    /// A clock that only moves when slept on.
    #[derive(Default)]
    struct FakeClock(Rc<Cell<Duration>>);

    impl Clock for FakeClock {
        fn now(&self) -> Duration {
            self.0.get()
        }
        fn sleep(&mut self, d: Duration) {
            self.0.set(self.0.get() + d);
        }
    }

    /// A folder removed when dropped.
    struct Folder(PathBuf);

    impl Folder {
        fn new(name: &str) -> Self {
            let d = std::env::temp_dir().join(format!("td3dwa-live-{name}-{}", std::process::id()));
            let _ = std::fs::remove_dir_all(&d);
            std::fs::create_dir_all(d.join("recordings")).unwrap();
            Self(d)
        }
    }

    impl Drop for Folder {
        fn drop(&mut self) {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }

    fn recording(max_steps: u32, seed: u64) -> Recording {
        let mut cfg = common::config::ScenarioConfig::room_10x15();
        cfg.episode.max_steps = max_steps;
        let pcfg = common::planner_config::PlannerConfig::default();
        let mut dwa = planner_proc::dwa::Dwa::new(&cfg.robot, cfg.episode.dt, &pcfg);
        let (_, rec) = crate::eval::run_episode(&cfg, seed, &mut dwa, 0.1, true).unwrap();
        rec.unwrap()
    }

    /// Writes `bytes` to `path` with modification time `secs` after the
    /// epoch.
    fn write(path: &Path, bytes: &[u8], secs: u64) {
        std::fs::write(path, bytes).unwrap();
        let f = std::fs::File::options().write(true).open(path).unwrap();
        f.set_modified(SystemTime::UNIX_EPOCH + Duration::from_secs(secs))
            .unwrap();
    }

    #[test]
    fn the_newest_recording_is_taken_and_kept_until_a_newer_one() {
        let f = Folder::new("newer");
        let (a, b) = (recording(5, 1), recording(5, 2));
        write(&f.0.join("a.mcap"), &a.to_mcap().unwrap(), 1000);
        let mut follower = Follower::new(&f.0, MAX_FILE_BYTES);
        let e = follower.newer().unwrap();
        assert_eq!(e.recording, a);
        assert_eq!(e.timeline, a.timeline().unwrap());
        // Nothing newer: keep playing it.
        assert!(follower.newer().is_none());
        // An older file is not taken; a newer one in recordings/ is.
        write(&f.0.join("recordings/old.mcap"), &b.to_mcap().unwrap(), 500);
        assert!(follower.newer().is_none());
        write(&f.0.join("recordings/b.mcap"), &b.to_mcap().unwrap(), 2000);
        assert_eq!(follower.newer().unwrap().recording, b);
        assert!(follower.newer().is_none());
        // The same time: the greater name is the newer.
        write(&f.0.join("c.mcap"), &a.to_mcap().unwrap(), 2000);
        assert_eq!(follower.newer().unwrap().file.path, f.0.join("c.mcap"));
        assert_eq!(follower.skipped, 0);
    }

    #[test]
    fn a_speed_is_a_finite_number_above_zero() {
        assert_eq!(parse_speed("2.5"), Ok(2.5));
        for bad in ["0", "-1", "nan", "inf", "fast", ""] {
            let e = parse_speed(bad).unwrap_err();
            assert!(e.contains(&format!("{bad:?} is not a speed")), "{e}");
        }
    }

    #[test]
    fn a_bad_file_is_skipped_and_counted_once() {
        let f = Folder::new("bad");
        let a = recording(5, 1);
        write(&f.0.join("a.mcap"), &a.to_mcap().unwrap(), 1000);
        let mut follower = Follower::new(&f.0, MAX_FILE_BYTES);
        assert!(follower.newer().is_some());
        // Newer, but not a recording: the current one plays on.
        write(&f.0.join("b.mcap"), b"\x89MCAP0\r\nnot really", 2000);
        assert!(follower.newer().is_none());
        assert_eq!(follower.skipped, 1);
        // Not tried again while it is unchanged.
        assert!(follower.newer().is_none());
        assert_eq!(follower.skipped, 1);
        // A file rewritten is looked at again.
        write(&f.0.join("b.mcap"), b"still not", 3000);
        assert!(follower.newer().is_none());
        assert_eq!(follower.skipped, 2);
        // A cut recording, and an MCAP file that is no recording.
        let whole = a.to_mcap().unwrap();
        write(&f.0.join("c.mcap"), &whole[..whole.len() / 2], 4000);
        assert!(follower.newer().is_none());
        let mut empty = mcap::Writer::new(std::io::Cursor::new(Vec::new())).unwrap();
        empty.finish().unwrap();
        write(&f.0.join("d.mcap"), &empty.into_inner().into_inner(), 5000);
        assert!(follower.newer().is_none());
        assert_eq!(follower.skipped, 4);
        let e = load(&listing(&f.0.join("d.mcap")).unwrap()[0], MAX_FILE_BYTES).unwrap_err();
        assert_eq!(
            e.to_string(),
            "no /episode message: not a td3-dwa recording"
        );
        // With only bad files there is nothing to play.
        std::fs::remove_file(f.0.join("a.mcap")).unwrap();
        let mut fresh = Follower::new(&f.0, MAX_FILE_BYTES);
        assert!(fresh.newer().is_none());
        assert_eq!(fresh.skipped, 3);
    }

    #[test]
    fn a_file_over_the_bound_is_refused_by_its_size() {
        let f = Folder::new("big");
        let bytes = recording(5, 1).to_mcap().unwrap();
        write(&f.0.join("a.mcap"), &bytes, 1000);
        let mut follower = Follower::new(&f.0, bytes.len() as u64 - 1);
        assert!(follower.newer().is_none());
        assert_eq!(follower.skipped, 1);
        // The size alone refuses it: a file that claims to be larger than
        // it reads is never opened.
        let state = FileState {
            path: f.0.join("missing.mcap"),
            len: 10,
            modified: SystemTime::UNIX_EPOCH,
        };
        let e = load(&state, 9).unwrap_err().to_string();
        assert!(e.contains("10 bytes, over the 9 bytes"), "{e}");
        assert!(
            load(&state, 10)
                .unwrap_err()
                .to_string()
                .contains("opening")
        );
        assert!(Follower::new(&f.0, bytes.len() as u64).newer().is_some());
    }

    #[test]
    fn a_single_file_is_followed_as_it_changes() {
        let f = Folder::new("single");
        let path = f.0.join("a.mcap");
        write(&path, &recording(5, 1).to_mcap().unwrap(), 1000);
        let mut follower = Follower::new(&path, MAX_FILE_BYTES);
        assert_eq!(follower.newer().unwrap().recording.info.seed, 1);
        assert!(follower.newer().is_none());
        write(&path, &recording(5, 2).to_mcap().unwrap(), 2000);
        assert_eq!(follower.newer().unwrap().recording.info.seed, 2);
        let mut none = Follower::new(f.0.join("nothing.mcap"), MAX_FILE_BYTES);
        assert!(none.newer().is_none());
    }

    #[test]
    fn the_server_listens_on_localhost_and_says_where() {
        let topics = planner_proc::record::topics();
        let server = LiveServer::start(0, &topics).unwrap();
        let port = server.port();
        assert_ne!(port, 0);
        assert_eq!(server.url(), format!("ws://127.0.0.1:{port}"));
        assert!(server.app_url().contains("ds=foxglove-websocket"));
        assert!(std::net::TcpStream::connect(("127.0.0.1", port)).is_ok());
        // Nobody subscribed: sending is a no-op, as is an unknown topic.
        server.send(&message(0, 0));
        server.send(&message(0, topics.len()));
        // A port in use is an error that names it.
        let e = LiveServer::start(port, &topics).err().unwrap();
        assert!(
            format!("{e:#}").contains(&format!("listening on 127.0.0.1:{port}")),
            "{e:#}"
        );
        server.stop();
        // The listener closes on the server's runtime, soon after.
        let end = Instant::now() + Duration::from_secs(10);
        while std::net::TcpStream::connect(("127.0.0.1", port)).is_ok() {
            assert!(Instant::now() < end, "still listening on {port}");
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// The gate: a page of another origin, a rebound Host or no Host is
    /// refused with 403 naming why; the Foxglove app, loopback pages and
    /// programs (no Origin) get through to the server behind it.
    #[test]
    fn only_the_foxglove_app_loopback_pages_and_programs_may_connect() {
        let ok = "GET / HTTP/1.1\r\nHost: 127.0.0.1:9000\r\n";
        for head in [
            format!("{ok}\r\n"),
            format!("{ok}Origin: https://app.foxglove.dev\r\n\r\n"),
            format!("{ok}origin: http://localhost:5173\r\n\r\n"),
            format!("{ok}Origin: http://127.0.0.1\r\n\r\n"),
            "GET / HTTP/1.1\r\nhost: localhost:9000\r\n\r\n".to_string(),
        ] {
            assert_eq!(admit(&head, 9000), Ok(()), "{head}");
        }
        for (head, says) in [
            (
                format!("{ok}Origin: https://evil.example\r\n\r\n"),
                "Origin \"https://evil.example\"",
            ),
            (
                format!("{ok}Origin: http://localhost.evil.example\r\n\r\n"),
                "Origin",
            ),
            (
                format!("{ok}Origin: https://app.foxglove.dev.evil\r\n\r\n"),
                "Origin",
            ),
            (format!("{ok}Origin: null\r\n\r\n"), "Origin \"null\""),
            (
                "GET / HTTP/1.1\r\nHost: evil.example:9000\r\n\r\n".into(),
                "Host \"evil.example:9000\"",
            ),
            (
                "GET / HTTP/1.1\r\nHost: 127.0.0.1:9001\r\n\r\n".into(),
                "Host",
            ),
            ("GET / HTTP/1.1\r\n\r\n".into(), "no Host"),
        ] {
            let why = admit(&head, 9000).unwrap_err();
            assert!(why.contains(says), "{head}: {why}");
        }

        // Through a running server: the refusal is an HTTP answer.
        let server = LiveServer::start(0, &planner_proc::record::topics()).unwrap();
        let port = server.port();
        let ask = |extra: &str| {
            use std::io::Write;
            let mut c = std::net::TcpStream::connect(("127.0.0.1", port)).unwrap();
            c.set_read_timeout(Some(Duration::from_secs(30))).unwrap();
            write!(
                c,
                "GET / HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nConnection: Upgrade\r\nUpgrade: websocket\r\n\
                 Sec-WebSocket-Version: 13\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n\
                 Sec-WebSocket-Protocol: foxglove.sdk.v1\r\n{extra}\r\n"
            )
            .unwrap();
            let mut answer = Vec::new();
            let mut buf = [0u8; 1024];
            while !answer.windows(4).any(|w| w == b"\r\n\r\n") {
                match c.read(&mut buf) {
                    Ok(0) | Err(_) => break,
                    Ok(n) => answer.extend_from_slice(&buf[..n]),
                }
            }
            String::from_utf8_lossy(&answer).into_owned()
        };
        let refused = ask("Origin: https://evil.example\r\n");
        assert!(refused.starts_with("HTTP/1.1 403"), "{refused}");
        // Garbage: a head that never ends is refused past its bound, and
        // bytes that are no HTTP get a 403 for want of a Host.
        let raw = |bytes: &[u8]| {
            use std::io::Write;
            let mut c = std::net::TcpStream::connect(("127.0.0.1", port)).unwrap();
            c.set_read_timeout(Some(Duration::from_secs(30))).unwrap();
            let _ = c.write_all(bytes);
            let mut answer = String::new();
            let _ = c.read_to_string(&mut answer);
            answer
        };
        let endless = raw(&vec![b'x'; MAX_HEAD + 4096]);
        assert!(
            endless.starts_with("HTTP/1.1 403") && endless.contains("over 16384 bytes"),
            "{endless}"
        );
        let noise = raw(&[0xff, 0x00, 0x13, b'\r', b'\n', b'\r', b'\n']);
        assert!(noise.contains("no Host header"), "{noise}");
        let through = ask("Origin: https://app.foxglove.dev\r\n");
        assert!(through.starts_with("HTTP/1.1 101"), "{through}");
        server.stop();
    }

    fn message(t_ns: u64, topic: usize) -> TimedMessage {
        TimedMessage {
            t_ns,
            topic,
            data: vec![topic as u8],
        }
    }

    #[test]
    fn pacing_follows_the_simulated_time() {
        let timeline = [
            message(0, 0),
            message(0, 1),
            message(100_000_000, 1),
            message(250_000_000, 2),
            message(2_000_000_000, 1),
        ];
        let stop = AtomicBool::new(false);
        for speed in [1.0, 4.0, 0.5] {
            let start = Duration::from_secs(7);
            let mut clock = FakeClock(Rc::new(Cell::new(start)));
            let time = clock.0.clone();
            let mut sent = Vec::new();
            assert!(play(&timeline, speed, &mut clock, &stop, |m| sent.push((
                time.get() - start,
                m.t_ns,
                m.topic
            ))));
            // In order, each when due (the fake clock stands still
            // between sleeps).
            let want: Vec<_> = timeline
                .iter()
                .map(|m| {
                    (
                        Duration::from_secs_f64(m.t_ns as f64 * 1e-9 / speed),
                        m.t_ns,
                        m.topic,
                    )
                })
                .collect();
            assert_eq!(sent.len(), want.len());
            for (s, w) in sent.iter().zip(&want) {
                assert!(s.0.abs_diff(w.0) < Duration::from_micros(1), "{s:?} {w:?}");
                assert_eq!((s.1, s.2), (w.1, w.2));
            }
        }
        // A stop ends the play before the next message is due.
        let stop = AtomicBool::new(false);
        let mut clock = FakeClock::default();
        let mut n = 0;
        let done = play(&timeline, 1.0, &mut clock, &stop, |_| {
            n += 1;
            if n == 3 {
                stop.store(true, Ordering::SeqCst);
            }
        });
        assert!(!done);
        assert_eq!(n, 3);
    }

    #[test]
    fn serving_loops_the_newest_and_switches_at_the_end_of_a_play() {
        let f = Folder::new("serve");
        let (a, b) = (recording(5, 1), recording(5, 2));
        write(&f.0.join("a.mcap"), &a.to_mcap().unwrap(), 1000);
        let mut follower = Follower::new(&f.0, MAX_FILE_BYTES);
        let stop = AtomicBool::new(false);
        let mut clock = FakeClock::default();
        let (mut started, mut episodes) = (Vec::new(), 0);
        let n = a.timeline().unwrap().len();
        let mut sent = 0;
        serve(
            &mut follower,
            10.0,
            &mut clock,
            &stop,
            |e| started.push(e.recording.info.seed),
            |m| {
                sent += 1;
                if m.topic == 0 {
                    episodes += 1;
                    // During the second play of a, b appears; during b's
                    // second, stop.
                    if episodes == 2 {
                        write(&f.0.join("b.mcap"), &b.to_mcap().unwrap(), 2000);
                    }
                    if episodes == 4 {
                        stop.store(true, Ordering::SeqCst);
                    }
                }
            },
        );
        assert_eq!(started, [1, 2]);
        assert_eq!(sent, 3 * n + 1);
    }
}
