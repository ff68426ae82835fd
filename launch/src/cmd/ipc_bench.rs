//! `launch ipc-bench`: the observation-to-command round trip between two
//! processes, over iceoryx2 (the graph's slot services: the observation
//! written once into shared memory and read in place) and over a Unix
//! domain socket (the same bytes copied into and out of the kernel), in
//! the same run.
//!
//! ```text
//! launch ipc-bench                    # 20,000 round trips each, after 2,000 to warm up
//! ```
//!
//! Prints `iceoryx2 rtt_us median=F p99=F`: event-driven, as the graph
//! runs (each side sleeps in a WaitSet on the other's doorbell, rung after
//! each message); then `iceoryx2-polling` (both sides spin on their
//! subscriber: the transport alone, at the price of a core each), `uds`
//! (blocking reads, the usual way) and `uds-polling` (non-blocking reads,
//! spinning).

use anyhow::Context;
use common::graph::{Command, Observation};
use common::graph::{Graph, Topic, Waiter};
use common::kinematics::Twist;
use iceoryx2::port::update_connections::UpdateConnections;
use std::io::{Read, Write};
use std::os::unix::net::{UnixListener, UnixStream};
use std::process::Stdio;
use std::time::{Duration, Instant};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Timed round trips per transport.
    #[arg(long, default_value_t = 20_000)]
    pub trips: usize,
    /// Untimed round trips first.
    #[arg(long, default_value_t = 2_000)]
    pub warmup: usize,
    /// Internal: run as the echoing peer (`iceoryx2:RUN` or `uds:PATH`).
    #[arg(long, hide = true)]
    pub echo: Option<String>,
}

fn bytes_of<T: Copy>(v: &T) -> &[u8] {
    // SAFETY: T is a plain `#[repr(C)]` message; reading its bytes is fine.
    unsafe { std::slice::from_raw_parts((v as *const T).cast::<u8>(), std::mem::size_of::<T>()) }
}

fn from_bytes<T: Copy>(b: &[u8]) -> T {
    assert_eq!(b.len(), std::mem::size_of::<T>());
    // SAFETY: the length matches and the messages are plain data written by
    // the same binary.
    unsafe { std::ptr::read_unaligned(b.as_ptr().cast::<T>()) }
}

fn summary(mut us: Vec<f64>) -> (f64, f64) {
    us.sort_by(f64::total_cmp);
    let at = |q: f64| us[((us.len() - 1) as f64 * q).round() as usize];
    (at(0.5), at(0.99))
}

pub fn run(args: Args) -> anyhow::Result<()> {
    if let Some(peer) = &args.echo {
        return echo(peer);
    }
    anyhow::ensure!(args.trips > 0, "--trips must be at least 1");
    let exe = std::env::current_exe().context("locating launch")?;
    let total = args.trips + args.warmup;
    let mut obs = Observation::empty();
    obs.scan.len = 360;

    for events in [true, false] {
        let (m, p) = iceoryx2_trips(&exe, &mut obs, total, args.warmup, events)?;
        let name = if events {
            "iceoryx2"
        } else {
            "iceoryx2-polling"
        };
        println!("{name} rtt_us median={m:.1} p99={p:.1}");
    }

    // The same over a Unix domain socket: blocking reads (the usual way),
    // then non-blocking reads that poll as the iceoryx2 sides do.
    for polling in [false, true] {
        let (m, p) = uds(&exe, &mut obs, total, args.warmup, polling)?;
        let name = if polling { "uds-polling" } else { "uds" };
        println!("{name} rtt_us median={m:.1} p99={p:.1}");
    }
    eprintln!(
        "observation {} bytes, command {} bytes, {} round trips each",
        std::mem::size_of::<Observation>(),
        std::mem::size_of::<Command>(),
        args.trips
    );
    Ok(())
}

/// Round trips over the graph's slot 0 of a private run; `events`: each
/// side sleeps on its doorbell, otherwise it spins on its subscriber.
fn iceoryx2_trips(
    exe: &std::path::Path,
    obs: &mut Observation,
    total: usize,
    warmup: usize,
    events: bool,
) -> anyhow::Result<(f64, f64)> {
    let mode = if events {
        "iceoryx2"
    } else {
        "iceoryx2-polling"
    };
    let run = format!("ipcbench{}{}", std::process::id(), events as u8);
    let graph = Graph::new(&run, "bench")?;
    let obs_service = graph.obs(0)?;
    let obs_pub = obs_service
        .publisher_builder()
        .create()
        .context("obs publisher")?;
    let cmd_service = graph.cmd(0)?;
    let cmd_sub = cmd_service
        .subscriber_builder()
        .create()
        .context("cmd subscriber")?;
    let bell = graph.bell(Topic::Obs(0))?;
    let inbox = graph.inbox(Topic::Cmd)?;
    let waiter = Waiter::new()?;
    let _attached = waiter.attach(&inbox)?;
    let mut peer = std::process::Command::new(exe)
        .args(["ipc-bench", "--echo", &format!("{mode}:{run}")])
        .stderr(Stdio::inherit())
        .spawn()
        .context("starting the echo peer")?;
    let mut times = Vec::with_capacity(total - warmup);
    let deadline = Instant::now() + Duration::from_secs(60);
    for k in 0..total {
        obs.step = k as u32;
        let t0 = Instant::now();
        obs_pub
            .loan_uninit()
            .context("loan")?
            .write_payload(*obs)
            .send()
            .context("send")?;
        if events {
            bell.ring();
        }
        loop {
            // Delivers the observation (history 1) to a peer still
            // connecting, and rings it again.
            if k == 0 {
                let _ = obs_pub.update_connections();
                bell.ring();
            }
            if events {
                let ready = || cmd_sub.has_samples().unwrap_or(true);
                anyhow::ensure!(
                    waiter.wait_for(ready, Duration::from_millis(10))?,
                    "interrupted"
                );
                inbox.drain();
            }
            if let Some(c) = cmd_sub.receive().context("receive")?
                && c.step == k as u32
            {
                break;
            }
            anyhow::ensure!(
                Instant::now() < deadline,
                "the iceoryx2 peer does not answer"
            );
        }
        if k >= warmup {
            times.push(t0.elapsed().as_secs_f64() * 1e6);
        }
    }
    // The peer stops at the step past the end.
    obs.step = u32::MAX;
    let _ = obs_pub.send_copy(*obs);
    bell.ring();
    let _ = peer.wait();
    Ok(summary(times))
}

fn uds(
    exe: &std::path::Path,
    obs: &mut Observation,
    total: usize,
    warmup: usize,
    polling: bool,
) -> anyhow::Result<(f64, f64)> {
    let path = std::env::temp_dir().join(format!("td3dwa-ipcbench-{}.sock", std::process::id()));
    let _ = std::fs::remove_file(&path);
    let listener =
        UnixListener::bind(&path).with_context(|| format!("binding {}", path.display()))?;
    let mode = if polling { "uds-polling" } else { "uds" };
    let mut peer = std::process::Command::new(exe)
        .args(["ipc-bench", "--echo", &format!("{mode}:{}", path.display())])
        .spawn()
        .context("starting the echo peer")?;
    let (mut stream, _) = listener.accept()?;
    stream.set_nonblocking(polling)?;
    let mut reply = vec![0u8; std::mem::size_of::<Command>()];
    let mut times = Vec::with_capacity(total - warmup);
    for k in 0..total {
        obs.step = k as u32;
        let t0 = Instant::now();
        write_all(&mut stream, bytes_of(obs))?;
        read_exact(&mut stream, &mut reply)?;
        let c: Command = from_bytes(&reply);
        anyhow::ensure!(
            c.step == k as u32,
            "the socket peer answered step {}",
            c.step
        );
        if k >= warmup {
            times.push(t0.elapsed().as_secs_f64() * 1e6);
        }
    }
    drop(stream);
    let _ = peer.wait();
    let _ = std::fs::remove_file(&path);
    Ok(summary(times))
}

/// `read_exact` that also works on a non-blocking socket (by polling).
fn read_exact(s: &mut UnixStream, buf: &mut [u8]) -> std::io::Result<()> {
    let mut at = 0;
    while at < buf.len() {
        match s.read(&mut buf[at..]) {
            Ok(0) => return Err(std::io::ErrorKind::UnexpectedEof.into()),
            Ok(n) => at += n,
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => std::hint::spin_loop(),
            Err(e) => return Err(e),
        }
    }
    Ok(())
}

fn write_all(s: &mut UnixStream, buf: &[u8]) -> std::io::Result<()> {
    let mut at = 0;
    while at < buf.len() {
        match s.write(&buf[at..]) {
            Ok(n) => at += n,
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => std::hint::spin_loop(),
            Err(e) => return Err(e),
        }
    }
    Ok(())
}

/// The peer: answers every observation with a command at once.
fn echo(peer: &str) -> anyhow::Result<()> {
    let iceoryx2 = match (
        peer.strip_prefix("iceoryx2:"),
        peer.strip_prefix("iceoryx2-polling:"),
    ) {
        (Some(run), _) => Some((run, true)),
        (_, Some(run)) => Some((run, false)),
        _ => None,
    };
    if let Some((run, events)) = iceoryx2 {
        let graph = Graph::new(run, "echo")?;
        let obs_service = graph.obs(0)?;
        let obs_sub = obs_service
            .subscriber_builder()
            .create()
            .context("obs subscriber")?;
        let cmd_service = graph.cmd(0)?;
        let cmd_pub = cmd_service
            .publisher_builder()
            .create()
            .context("cmd publisher")?;
        let inbox = graph.inbox(Topic::Obs(0))?;
        let bell = graph.bell(Topic::Cmd)?;
        let waiter = Waiter::new()?;
        let _attached = waiter.attach(&inbox)?;
        let deadline = Instant::now() + Duration::from_secs(60);
        loop {
            if events {
                let ready = || obs_sub.has_samples().unwrap_or(true);
                anyhow::ensure!(
                    waiter.wait_for(ready, Duration::from_millis(10))?,
                    "interrupted"
                );
                inbox.drain();
            }
            while let Some(o) = obs_sub.receive().context("receive")? {
                if o.step == u32::MAX {
                    return Ok(());
                }
                cmd_pub
                    .loan_uninit()
                    .context("loan")?
                    .write_payload(Command::reply(&o, Twist::new(0.5, 0.0)))
                    .send()
                    .context("send")?;
                if events {
                    bell.ring();
                }
            }
            anyhow::ensure!(Instant::now() < deadline, "ipc-bench peer: timed out");
        }
    }
    let (polling, path) = match (peer.strip_prefix("uds:"), peer.strip_prefix("uds-polling:")) {
        (Some(p), _) => (false, p),
        (_, Some(p)) => (true, p),
        _ => anyhow::bail!(
            "--echo {peer:?}: expected iceoryx2:RUN, iceoryx2-polling:RUN, uds:PATH or uds-polling:PATH"
        ),
    };
    let mut stream = UnixStream::connect(path).with_context(|| format!("connecting {path}"))?;
    stream.set_nonblocking(polling)?;
    let mut buf = vec![0u8; std::mem::size_of::<Observation>()];
    while read_exact(&mut stream, &mut buf).is_ok() {
        let o: Observation = from_bytes(&buf);
        write_all(
            &mut stream,
            bytes_of(&Command::reply(&o, Twist::new(0.5, 0.0))),
        )?;
    }
    Ok(())
}
