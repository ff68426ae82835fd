//! `launch view`: the replay viewer, one web page with the recordings in
//! it (`launch bench --record`, a training graph's recordings), or the
//! newest of them live in Foxglove.
//!
//! ```text
//! launch view out/rec --html out/view.html   # one self-contained page, then exit
//! launch view out/rec                        # served on http://127.0.0.1:8765/
//! launch view runs/td3                       # a graph's recordings, following new episodes live; its plots
//! launch view --live runs/td3                # its newest episode to Foxglove on ws://127.0.0.1:8765
//! ```
//!
//! PATH is a recording or a folder. A folder's `*.mcap` files are shown,
//! and those of its `recordings/` folder; its `log.csv` (a training run)
//! and `bench.json` (a benchmark) become the page's plots. Served, the
//! page asks every 2 s for recordings that appeared since, so it follows
//! a running graph.
//!
//! With `--live` ([`crate::live`]) there is no page: the newest recording
//! is played over the Foxglove WebSocket protocol with the recordings'
//! own topics and schemas, paced at its simulated time (`--speed`),
//! looped, and replaced at the end of a play by a newer one. An episode
//! is served once its recording is written, after the episode ends.

use anyhow::Context;
use base64::Engine;
use planner_proc::record::Recording;
use std::path::{Path, PathBuf};

/// The page: its script reads the JSON that replaces `__DATA__`.
const PAGE: &str = include_str!("../view/index.html");

#[derive(Debug, clap::Args)]
pub struct Args {
    /// A recording (`.mcap`) or a folder of them.
    pub path: PathBuf,
    /// Write the page, recordings included, to FILE and exit.
    #[arg(long, value_name = "FILE", conflicts_with = "live")]
    pub html: Option<PathBuf>,
    /// Serve the newest recording to Foxglove over the Foxglove WebSocket
    /// protocol instead of the page, looped until a newer one is written.
    #[arg(long)]
    pub live: bool,
    /// With --live: play at this many times the simulated pace.
    #[arg(long, value_name = "X", default_value = "1", value_parser = crate::live::parse_speed, requires = "live")]
    pub speed: f64,
    /// Port to serve on (localhost only); 0 picks a free one.
    #[arg(long, default_value_t = 8765)]
    pub port: u16,
}

/// The recordings under `path`, by file name, in name order. A single
/// file must be a readable recording; in a folder, unreadable files are
/// reported and skipped.
pub fn recordings(path: &Path) -> anyhow::Result<Vec<(String, Vec<u8>)>> {
    let read = |p: &Path| -> anyhow::Result<(String, Vec<u8>)> {
        let bytes = std::fs::read(p).with_context(|| format!("reading {}", p.display()))?;
        Recording::from_mcap(&bytes).with_context(|| format!("{}", p.display()))?;
        let name = p
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        Ok((name, bytes))
    };
    if !path.is_dir() {
        anyhow::ensure!(path.exists(), "{}: no such file or folder", path.display());
        return Ok(vec![read(path)?]);
    }
    let mut out = Vec::new();
    for p in recording_files(path)? {
        match read(&p) {
            Ok(r) => out.push(r),
            Err(e) => eprintln!("skipping {e:#}"),
        }
    }
    Ok(out)
}

/// The `.mcap` files of a folder and of its `recordings/` folder, sorted
/// by name (temporary files of a write in progress are not listed).
pub(crate) fn recording_files(dir: &Path) -> anyhow::Result<Vec<PathBuf>> {
    let mut files = Vec::new();
    for d in [dir.to_path_buf(), dir.join("recordings")] {
        let Ok(entries) = std::fs::read_dir(&d) else {
            continue;
        };
        for e in entries {
            let p = e
                .with_context(|| format!("listing {}", d.display()))?
                .path();
            let name = p.file_name().map(|n| n.to_string_lossy().into_owned());
            // Regular files only: a link in a shared folder could point
            // anywhere on the machine.
            let regular = std::fs::symlink_metadata(&p).is_ok_and(|m| m.file_type().is_file());
            if name.is_some_and(|n| n.ends_with(".mcap") && !n.starts_with('.')) && regular {
                files.push(p);
            }
        }
    }
    files.sort_by_key(|p| p.file_name().map(|n| n.to_os_string()));
    Ok(files)
}

/// The page for `recordings`, with the folder's plots; `live` makes it
/// poll the server for more.
pub fn page(recordings: &[(String, Vec<u8>)], dir: Option<&Path>, live: bool) -> String {
    let b64 = base64::engine::general_purpose::STANDARD;
    let text = |name: &str| dir.and_then(|d| std::fs::read_to_string(d.join(name)).ok());
    let bench = text("bench.json").and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok());
    let data = serde_json::json!({
        "recordings": recordings
            .iter()
            .map(|(name, bytes)| serde_json::json!({ "name": name, "mcap": b64.encode(bytes) }))
            .collect::<Vec<_>>(),
        "log": text("log.csv"),
        "eval": text("eval.csv"),
        "bench": bench,
        "live": live,
    });
    // Inside a <script> element nothing may close it.
    let json = data.to_string().replace("</", "<\\/");
    PAGE.replace("__DATA__", &json)
}

pub fn run(args: Args) -> anyhow::Result<()> {
    if args.live {
        return live(&args);
    }
    let recs = recordings(&args.path)?;
    let dir = args.path.is_dir().then_some(args.path.as_path());
    if let Some(out) = &args.html {
        anyhow::ensure!(
            !recs.is_empty() || dir.is_some_and(|d| d.join("log.csv").exists()),
            "{}: no recordings to show",
            args.path.display()
        );
        super::write_atomic(out, page(&recs, dir, false).as_bytes())?;
        eprintln!("wrote {} ({} recordings)", out.display(), recs.len());
        return Ok(());
    }
    let server = tiny_http::Server::http(("127.0.0.1", args.port))
        .map_err(|e| anyhow::anyhow!(e))
        .with_context(|| format!("listening on 127.0.0.1:{}", args.port))?;
    eprintln!(
        "viewer on http://{}/ ({} recordings{}); Ctrl-C stops it",
        server.server_addr(),
        recs.len(),
        if dir.is_some() {
            ", new ones in the folder appear as they are written"
        } else {
            ""
        }
    );
    serve(&server, &args.path, dir);
    Ok(())
}

/// `--live`: the newest recording under PATH to Foxglove, until Ctrl-C.
fn live(args: &Args) -> anyhow::Result<()> {
    use crate::live::{Follower, LiveServer, MAX_FILE_BYTES, WallClock};
    use std::sync::Arc;
    use std::sync::atomic::{AtomicBool, Ordering};
    anyhow::ensure!(
        args.path.exists(),
        "{}: no such file or folder",
        args.path.display()
    );
    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = stop.clone();
        ctrlc::set_handler(move || stop.store(true, Ordering::SeqCst))
            .context("setting the Ctrl-C handler")?;
    }
    let server = LiveServer::start(args.port, &planner_proc::record::topics())?;
    println!(
        "serving {} (open it in Foxglove: Open connection > Foxglove WebSocket, or {}); Ctrl-C stops it",
        server.url(),
        server.app_url()
    );
    println!(
        "following {}: its newest recording plays, looped, until a newer one is written",
        args.path.display()
    );
    let mut follower = Follower::new(&args.path, MAX_FILE_BYTES);
    crate::live::serve(
        &mut follower,
        args.speed,
        &mut WallClock::default(),
        &stop,
        |e| println!("{}", e.describe()),
        |m| server.send(m),
    );
    server.stop();
    if follower.skipped > 0 {
        eprintln!(
            "{} files skipped (not recordings, or too large)",
            follower.skipped
        );
    }
    Ok(())
}

/// Answers the server's requests one at a time until it is unblocked. A
/// request that fails gets a 500 with the error, which also goes to
/// stderr; tiny_http itself answers a malformed request with a 400.
///
/// A request whose `Host` header is not this server's own address (a
/// page on another site whose name was rebound to 127.0.0.1, DNS
/// rebinding) gets a 403: the viewer serves recordings and logs, and only
/// a page the user opened at the viewer's address may read them.
fn serve(server: &tiny_http::Server, path: &Path, dir: Option<&Path>) {
    let port = server.server_addr().to_ip().map_or(0, |a| a.port());
    for request in server.incoming_requests() {
        let host = request
            .headers()
            .iter()
            .find(|h| h.field.equiv("Host"))
            .map(|h| h.value.as_str().to_string());
        let reply = if !host.as_deref().is_some_and(|h| own_host(h, port)) {
            Reply::text(
                403,
                format!(
                    "Host {host:?} is not this viewer's address (127.0.0.1:{port} or localhost:{port})"
                ),
            )
        } else {
            answer(request.url(), path, dir).unwrap_or_else(|e| {
                eprintln!("request: {e:#}");
                Reply::text(500, format!("{e:#}"))
            })
        };
        let header = |name: &str, value: &str| {
            tiny_http::Header::from_bytes(name, value).expect("a valid header")
        };
        let response = tiny_http::Response::from_data(reply.body)
            .with_status_code(reply.status)
            .with_header(header("Content-Type", reply.kind))
            .with_header(header("Cache-Control", "no-store"));
        if let Err(e) = request.respond(response) {
            eprintln!("request: {e}");
        }
    }
}

/// Whether a `Host` header names this viewer (or the live server) on the
/// loopback address at `port`.
pub(crate) fn own_host(host: &str, port: u16) -> bool {
    ["127.0.0.1", "localhost", "[::1]"]
        .iter()
        .any(|name| host.eq_ignore_ascii_case(&format!("{name}:{port}")))
}

/// What a request gets: a status code, a content type and a body.
struct Reply {
    status: u16,
    kind: &'static str,
    body: Vec<u8>,
}

impl Reply {
    fn ok(kind: &'static str, body: Vec<u8>) -> Self {
        Self {
            status: 200,
            kind,
            body,
        }
    }

    fn text(status: u16, body: impl Into<String>) -> Self {
        Self {
            status,
            kind: "text/plain",
            body: body.into().into_bytes(),
        }
    }
}

/// The answer to a request for `target`: `/` (the page), `/list` (the
/// recordings' names, JSON) or `/rec/NAME` (one recording's bytes); any
/// other target is not found.
fn answer(target: &str, path: &Path, dir: Option<&Path>) -> anyhow::Result<Reply> {
    Ok(match target {
        "/" | "/index.html" => {
            let recs = recordings(path)?;
            Reply::ok(
                "text/html; charset=utf-8",
                page(&recs, dir, dir.is_some()).into_bytes(),
            )
        }
        "/list" => {
            let names: Vec<String> = match dir {
                Some(d) => recording_files(d)?
                    .iter()
                    .filter_map(|p| p.file_name().map(|n| n.to_string_lossy().into_owned()))
                    .collect(),
                None => Vec::new(),
            };
            Reply::ok("application/json", serde_json::to_vec(&names)?)
        }
        t if t.starts_with("/rec/") => {
            let name = percent_decode(&t["/rec/".len()..]);
            // Only a file the listing names.
            let file = dir.and_then(|d| {
                recording_files(d)
                    .ok()?
                    .into_iter()
                    .find(|p| p.file_name().is_some_and(|n| n.to_string_lossy() == name))
            });
            match file.map(std::fs::read) {
                Some(Ok(bytes)) => Reply::ok("application/octet-stream", bytes),
                _ => Reply::text(404, "no such recording"),
            }
        }
        _ => Reply::text(404, "not found"),
    })
}

fn percent_decode(s: &str) -> String {
    let b = s.as_bytes();
    let mut out = Vec::with_capacity(b.len());
    let mut i = 0;
    while i < b.len() {
        let hex = |c: u8| (c as char).to_digit(16);
        if b[i] == b'%'
            && i + 2 < b.len()
            && let (Some(h), Some(l)) = (hex(b[i + 1]), hex(b[i + 2]))
        {
            out.push((h * 16 + l) as u8);
            i += 3;
        } else {
            out.push(b[i]);
            i += 1;
        }
    }
    String::from_utf8_lossy(&out).into_owned()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_the_viewers_own_address_is_a_host() {
        for ok in [
            "127.0.0.1:8000",
            "localhost:8000",
            "LOCALHOST:8000",
            "[::1]:8000",
        ] {
            assert!(own_host(ok, 8000), "{ok}");
        }
        for bad in [
            "evil.example:8000",
            "127.0.0.1:8001",
            "127.0.0.1",
            "localhost",
            "",
        ] {
            assert!(!own_host(bad, 8000), "{bad}");
        }
    }

    #[test]
    fn names_are_percent_decoded() {
        assert_eq!(percent_decode("a%20b%2Fc.mcap"), "a b/c.mcap");
        assert_eq!(percent_decode("plain-seed1.mcap"), "plain-seed1.mcap");
        assert_eq!(percent_decode("bad%2"), "bad%2");
    }

    /// A folder with one (unreadable) recording and a file that is not
    /// one, removed when dropped.
    struct Folder(PathBuf);

    impl Folder {
        fn new(name: &str) -> Self {
            let d = std::env::temp_dir().join(format!("td3dwa-view-{name}-{}", std::process::id()));
            std::fs::create_dir_all(&d).unwrap();
            std::fs::write(d.join("a b.mcap"), b"not really mcap").unwrap();
            std::fs::write(d.join("notes.txt"), b"notes").unwrap();
            Self(d)
        }
    }

    impl Drop for Folder {
        fn drop(&mut self) {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }

    #[test]
    fn the_routes_answer_as_the_page_expects() {
        let f = Folder::new("routes");
        let get = |target: &str| answer(target, &f.0, Some(&f.0)).unwrap();
        let r = get("/");
        assert_eq!((r.status, r.kind), (200, "text/html; charset=utf-8"));
        assert!(String::from_utf8(r.body).unwrap().contains("\"live\":true"));
        assert_eq!(get("/index.html").status, 200);
        let r = get("/list");
        assert_eq!((r.status, r.kind), (200, "application/json"));
        assert_eq!(r.body, br#"["a b.mcap"]"#);
        let r = get("/rec/a%20b.mcap");
        assert_eq!((r.status, r.kind), (200, "application/octet-stream"));
        assert_eq!(r.body, b"not really mcap");
        for (target, body) in [
            ("/rec/notes.txt", "no such recording"),
            ("/rec/../a%20b.mcap", "no such recording"),
            ("/list?x=1", "not found"),
            ("/elsewhere", "not found"),
        ] {
            let r = get(target);
            assert_eq!((r.status, r.kind), (404, "text/plain"), "{target}");
            assert_eq!(r.body, body.as_bytes(), "{target}");
        }
        // A link to a file elsewhere is neither listed nor served.
        std::fs::write(f.0.join("secret"), b"private").unwrap();
        std::os::unix::fs::symlink(f.0.join("secret"), f.0.join("link.mcap")).unwrap();
        assert_eq!(get("/list").body, br#"["a b.mcap"]"#);
        assert_eq!(get("/rec/link.mcap").status, 404);
        // A single recording has no folder to list or serve from.
        assert_eq!(answer("/list", &f.0, None).unwrap().body, b"[]");
        assert_eq!(answer("/rec/a%20b.mcap", &f.0, None).unwrap().status, 404);
    }

    #[test]
    fn the_server_answers_over_http() {
        use std::io::{Read, Write};
        let f = Folder::new("http");
        let server = std::sync::Arc::new(tiny_http::Server::http("127.0.0.1:0").unwrap());
        let addr = server.server_addr().to_ip().unwrap();
        let serving = {
            let (server, dir) = (server.clone(), f.0.clone());
            std::thread::spawn(move || serve(&server, &dir, Some(&dir)))
        };
        let send = |request: &str| {
            let mut s = std::net::TcpStream::connect(addr).unwrap();
            s.set_read_timeout(Some(std::time::Duration::from_secs(10)))
                .unwrap();
            s.write_all(request.as_bytes()).unwrap();
            let mut out = String::new();
            s.read_to_string(&mut out).unwrap();
            out
        };
        let get_from = |host: &str, target: &str| {
            send(&format!(
                "GET {target} HTTP/1.1\r\nHost: {host}\r\nConnection: close\r\n\r\n"
            ))
        };
        let get = |target: &str| get_from(&addr.to_string(), target);
        let r = get("/list");
        assert!(r.starts_with("HTTP/1.1 200 OK\r\n"), "{r}");
        assert!(r.contains("\r\nContent-Type: application/json\r\n"), "{r}");
        assert!(r.contains("\r\nCache-Control: no-store\r\n"), "{r}");
        assert!(r.contains("\r\nContent-Length: 12\r\n"), "{r}");
        assert!(r.ends_with("\r\n\r\n[\"a b.mcap\"]"), "{r}");
        let r = get("/nothing");
        assert!(r.starts_with("HTTP/1.1 404 Not Found\r\n"), "{r}");
        assert!(r.ends_with("\r\n\r\nnot found"), "{r}");
        // DNS rebinding: a page of another site, its name pointed at
        // 127.0.0.1, asks for the recordings with its own Host.
        let r = get_from(&format!("rebound.example:{}", addr.port()), "/list");
        assert!(r.starts_with("HTTP/1.1 403 Forbidden\r\n"), "{r}");
        assert!(!r.contains("a b.mcap"), "{r}");
        let r = get_from(&format!("localhost:{}", addr.port()), "/list");
        assert!(r.starts_with("HTTP/1.1 200 OK\r\n"), "{r}");
        let r = send("nonsense\r\n\r\n");
        assert!(r.contains(" 400 Bad Request\r\n"), "{r}");
        server.unblock();
        serving.join().unwrap();
    }
}
