//! `launch view`: the replay viewer, one web page with the recordings in
//! it (`launch bench --record`, a training graph's recordings).
//!
//! ```text
//! launch view out/rec --html out/view.html   # one self-contained page, then exit
//! launch view out/rec                        # served on http://127.0.0.1:8765/
//! launch view runs/td3                       # a graph's recordings, following new episodes live; its plots
//! ```
//!
//! PATH is a recording or a folder. A folder's `*.mcap` files are shown,
//! and those of its `recordings/` folder; its `log.csv` (a training run)
//! and `bench.json` (a benchmark) become the page's plots. Served, the
//! page asks every 2 s for recordings that appeared since, so it follows
//! a running graph.

use anyhow::Context;
use base64::Engine;
use planner_proc::record::Recording;
use std::io::{BufRead, BufReader, Write};
use std::net::{TcpListener, TcpStream};
use std::path::{Path, PathBuf};

/// The page: its script reads the JSON that replaces `__DATA__`.
const PAGE: &str = include_str!("../view/index.html");

#[derive(Debug, clap::Args)]
pub struct Args {
    /// A recording (`.mcap`) or a folder of them.
    pub path: PathBuf,
    /// Write the page, recordings included, to FILE and exit.
    #[arg(long, value_name = "FILE")]
    pub html: Option<PathBuf>,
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
fn recording_files(dir: &Path) -> anyhow::Result<Vec<PathBuf>> {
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
            if name.is_some_and(|n| n.ends_with(".mcap") && !n.starts_with('.')) && p.is_file() {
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
        "bench": bench,
        "live": live,
    });
    // Inside a <script> element nothing may close it.
    let json = data.to_string().replace("</", "<\\/");
    PAGE.replace("__DATA__", &json)
}

pub fn run(args: Args) -> anyhow::Result<()> {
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
    let listener = TcpListener::bind(("127.0.0.1", args.port))
        .with_context(|| format!("listening on 127.0.0.1:{}", args.port))?;
    let addr = listener.local_addr()?;
    eprintln!(
        "viewer on http://{addr}/ ({} recordings{}); Ctrl-C stops it",
        recs.len(),
        if dir.is_some() {
            ", new ones in the folder appear as they are written"
        } else {
            ""
        }
    );
    for stream in listener.incoming() {
        let Ok(stream) = stream else { continue };
        if let Err(e) = serve(stream, &args.path, dir) {
            eprintln!("request: {e:#}");
        }
    }
    Ok(())
}

/// Answers one request: `/` (the page), `/list` (the recordings' names,
/// JSON) or `/rec/NAME` (one recording's bytes).
fn serve(mut stream: TcpStream, path: &Path, dir: Option<&Path>) -> anyhow::Result<()> {
    // One request at a time: a client that sends nothing is dropped soon.
    stream.set_read_timeout(Some(std::time::Duration::from_secs(2)))?;
    let mut line = String::new();
    BufReader::new(&stream).read_line(&mut line)?;
    let Some(target) = line.split_whitespace().nth(1) else {
        return Ok(()); // an empty or cut request
    };
    let (status, kind, body): (&str, &str, Vec<u8>) = match target {
        "/" | "/index.html" => {
            let recs = recordings(path)?;
            (
                "200 OK",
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
            ("200 OK", "application/json", serde_json::to_vec(&names)?)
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
                Some(Ok(bytes)) => ("200 OK", "application/octet-stream", bytes),
                _ => ("404 Not Found", "text/plain", b"no such recording".to_vec()),
            }
        }
        _ => ("404 Not Found", "text/plain", b"not found".to_vec()),
    };
    write!(
        stream,
        "HTTP/1.1 {status}\r\nContent-Type: {kind}\r\nContent-Length: {}\r\nCache-Control: no-store\r\nConnection: close\r\n\r\n",
        body.len()
    )?;
    stream.write_all(&body)?;
    Ok(())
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
    fn names_are_percent_decoded() {
        assert_eq!(percent_decode("a%20b%2Fc.mcap"), "a b/c.mcap");
        assert_eq!(percent_decode("plain-seed1.mcap"), "plain-seed1.mcap");
        assert_eq!(percent_decode("bad%2"), "bad%2");
    }
}
