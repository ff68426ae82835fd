//! Two hosts on one machine, apart as two machines are: two network
//! namespaces joined by a veth pair, each end's address existing only in
//! its namespace ([`Netns`]), and a relay that gives the link between
//! them a delay and losses ([`Relay`]).
//!
//! Why a relay: a kernel without the `netem` queueing discipline (this
//! machine's) cannot delay or drop packets on the veth. [`Netns::netem`]
//! uses netem where the kernel has it; elsewhere the relay, a TCP proxy
//! inside the learner's namespace, stands between the host and the
//! learner and does to the byte stream what a lossy link does to a TCP
//! connection. TCP delivers every byte in order, so a lost segment is
//! never a hole: it is a stall until the sender's retransmission timer
//! fires, which holds everything behind it (head-of-line blocking). The
//! relay cuts what it reads into segments of a typical MSS (1448 bytes:
//! a 1500-byte MTU less the IP and TCP headers with timestamps), delays
//! each by the one-way delay, and holds the stream for one retransmission
//! timeout for each segment it "loses", Linux's least (`TCP_RTO_MIN`, 200
//! ms; RFC 6298 sets the timer at RTT + 4 RTTVAR, bounded below, and
//! Linux's bound is 200 ms). A stream of segments each lost with
//! probability p then moves at most 1/(p x 200 ms) segments a second, 145
//! KB/s at 5%, the same order as the steady-state throughput Mathis et
//! al. give for TCP at that loss and a 100-ms round trip ("The
//! macroscopic behavior of the TCP congestion avoidance algorithm", 1997:
//! MSS / RTT x 1.22 / sqrt(p), 79 KB/s). It does not model congestion
//! control's window, only its cost in time.

use rand::{RngExt, SeedableRng};
use std::collections::VecDeque;
use std::io::{Read, Write};
use std::net::{Ipv4Addr, Shutdown, SocketAddr, TcpListener, TcpStream};
use std::path::PathBuf;
use std::process::Command;
use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};

/// Runs `ip ARGS`; the error names the command and what it printed.
fn ip(args: &[&str]) -> Result<(), String> {
    let o = Command::new("ip")
        .args(args)
        .output()
        .map_err(|e| format!("ip {}: {e}", args.join(" ")))?;
    if o.status.success() {
        Ok(())
    } else {
        Err(format!(
            "ip {}: {}",
            args.join(" "),
            String::from_utf8_lossy(&o.stderr).trim()
        ))
    }
}

/// Two network namespaces, `a` and `b`, and a veth pair between them:
/// `a` has 10.201.N.1/24, `b` 10.201.N.2/24, each on its end of the pair,
/// and a loopback of its own. Removed (with the pair) when dropped.
#[derive(Debug)]
pub struct Netns {
    pub a: String,
    pub b: String,
    veth_a: String,
    veth_b: String,
    subnet: u8,
}

impl Netns {
    /// Makes the pair, named after `tag` and this process (needs root and
    /// iproute2); the error says what failed.
    pub fn make(tag: &str) -> Result<Self, String> {
        let pid = std::process::id();
        let n = Self {
            a: format!("td3-{tag}-a-{pid}"),
            b: format!("td3-{tag}-b-{pid}"),
            // At most 15 bytes, the kernel's limit on a link's name.
            veth_a: format!("td3a{}", pid % 100_000_000),
            veth_b: format!("td3b{}", pid % 100_000_000),
            subnet: (pid % 250) as u8 + 1,
        };
        // Whatever exists of it is removed on an error (`Drop`).
        ip(&["netns", "add", &n.a])?;
        ip(&["netns", "add", &n.b])?;
        let (a_addr, b_addr) = (format!("{}/24", n.addr_a()), format!("{}/24", n.addr_b()));
        ip(&[
            "link", "add", &n.veth_a, "type", "veth", "peer", "name", &n.veth_b,
        ])?;
        ip(&["link", "set", &n.veth_a, "netns", &n.a])?;
        ip(&["link", "set", &n.veth_b, "netns", &n.b])?;
        ip(&["-n", &n.a, "addr", "add", &a_addr, "dev", &n.veth_a])?;
        ip(&["-n", &n.b, "addr", "add", &b_addr, "dev", &n.veth_b])?;
        for (ns, dev) in [(&n.a, &n.veth_a), (&n.b, &n.veth_b)] {
            ip(&["-n", ns, "link", "set", "lo", "up"])?;
            ip(&["-n", ns, "link", "set", dev, "up"])?;
        }
        Ok(n)
    }

    /// `a`'s address on the pair.
    pub fn addr_a(&self) -> Ipv4Addr {
        Ipv4Addr::new(10, 201, self.subnet, 1)
    }

    /// `b`'s address on the pair.
    pub fn addr_b(&self) -> Ipv4Addr {
        Ipv4Addr::new(10, 201, self.subnet, 2)
    }

    /// `bin` (a workspace binary) to run inside namespace `ns`.
    pub fn command(&self, ns: &str, bin: &str) -> Command {
        let mut c = Command::new("ip");
        c.args(["netns", "exec", ns]).arg(crate::binary(bin));
        c
    }

    /// Sets both ends of the pair up or down: down, nothing crosses
    /// between the namespaces (a partition), and the connections across
    /// it stall as a cut cable stalls them.
    pub fn set_link(&self, up: bool) -> Result<(), String> {
        let state = if up { "up" } else { "down" };
        ip(&["-n", &self.a, "link", "set", &self.veth_a, state])?;
        ip(&["-n", &self.b, "link", "set", &self.veth_b, state])
    }

    /// Delay and loss on both ends of the pair with `tc netem`, where the
    /// kernel has it; false where it has not (this machine's), and then
    /// a [`Relay`] has to stand in.
    pub fn netem(&self, delay_ms: u32, loss_percent: u32) -> bool {
        [(&self.a, &self.veth_a), (&self.b, &self.veth_b)]
            .iter()
            .all(|(ns, dev)| {
                Command::new("tc")
                    .args(["-n", ns, "qdisc", "add", "dev", dev, "root", "netem"])
                    .args(["delay", &format!("{delay_ms}ms")])
                    .args(["loss", &format!("{loss_percent}%")])
                    .output()
                    .is_ok_and(|o| o.status.success())
            })
    }

    /// The namespace's handle, for `setns`.
    fn path(ns: &str) -> PathBuf {
        PathBuf::from("/var/run/netns").join(ns)
    }
}

impl Drop for Netns {
    fn drop(&mut self) {
        // Removing a namespace removes the veth end in it, and so the pair.
        for ns in [&self.a, &self.b] {
            let _ = ip(&["netns", "del", ns]);
        }
        // A pair that never reached its namespaces.
        let _ = ip(&["link", "del", &self.veth_a]);
    }
}

/// Whether this machine can make network namespaces here (root,
/// iproute2, a kernel with them); the reason where it cannot.
pub fn unavailable() -> Option<String> {
    Netns::make("probe").err()
}

/// What the relay does to the stream now; changed while it runs.
#[derive(Debug, Default)]
pub struct Faults {
    /// One-way delay, ms.
    pub delay_ms: AtomicU32,
    /// Each segment's probability of loss, in millionths.
    pub loss_ppm: AtomicU32,
    /// Segments lost so far, both ways, all connections.
    pub lost: AtomicU32,
}

impl Faults {
    pub fn set(&self, delay_ms: u32, loss: f64) {
        self.delay_ms.store(delay_ms, Ordering::Relaxed);
        self.loss_ppm
            .store((loss * 1e6).round() as u32, Ordering::Relaxed);
    }
}

/// A typical MSS: a 1500-byte MTU less 20 bytes of IP and 32 of TCP with
/// timestamps.
const SEGMENT: usize = 1448;

/// Linux's least retransmission timeout (`TCP_RTO_MIN`).
const RTO: Duration = Duration::from_millis(200);

/// At most this much of one direction waits in the relay, a router's
/// queue; beyond it the relay stops reading, and the sender's TCP window
/// closes, as on a slow link.
const QUEUE_BYTES: usize = 64 << 10;

/// The relay's own socket buffers, so that it holds no more than a
/// router would: the kernel's defaults grow to megabytes, which the link
/// would take minutes to carry.
const SOCKET_BUFFER: libc::c_int = 64 << 10;

/// Sets `fd`'s receive and send buffers to [`SOCKET_BUFFER`].
fn small_buffers(fd: std::os::fd::RawFd) {
    for opt in [libc::SO_RCVBUF, libc::SO_SNDBUF] {
        // SAFETY: setsockopt with an int option on a socket we own.
        unsafe {
            libc::setsockopt(
                fd,
                libc::SOL_SOCKET,
                opt,
                (&SOCKET_BUFFER as *const libc::c_int).cast(),
                std::mem::size_of::<libc::c_int>() as libc::socklen_t,
            );
        }
    }
}

/// A TCP relay inside a network namespace: it accepts on `listen` and
/// connects each client to `upstream`, passing both ways through
/// [`Faults`]. Stops when dropped.
pub struct Relay {
    pub faults: Arc<Faults>,
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Relay {
    /// Starts the relay in namespace `ns`; returns once it listens.
    pub fn start(ns: &str, listen: SocketAddr, upstream: SocketAddr) -> Result<Self, String> {
        let faults = Arc::new(Faults::default());
        let stop = Arc::new(AtomicBool::new(false));
        let (ready_tx, ready_rx) = std::sync::mpsc::channel();
        let path = Netns::path(ns);
        let thread = {
            let (faults, stop) = (faults.clone(), stop.clone());
            std::thread::spawn(move || {
                // This thread, and the threads it starts, enter the
                // namespace; the test's other threads stay where they are.
                let entered = std::fs::File::open(&path)
                    .map_err(|e| format!("{}: {e}", path.display()))
                    .and_then(|f| {
                        use std::os::fd::AsRawFd;
                        // SAFETY: a valid namespace file descriptor; setns
                        // changes only this thread's network namespace.
                        let r = unsafe { libc::setns(f.as_raw_fd(), libc::CLONE_NEWNET) };
                        if r == 0 {
                            Ok(())
                        } else {
                            Err(format!("setns: {}", std::io::Error::last_os_error()))
                        }
                    });
                let listener = entered.and_then(|()| {
                    let l = TcpListener::bind(listen).map_err(|e| format!("bind {listen}: {e}"))?;
                    // Accepted sockets take the listener's buffers.
                    small_buffers(std::os::fd::AsRawFd::as_raw_fd(&l));
                    l.set_nonblocking(true).map_err(|e| e.to_string())?;
                    Ok(l)
                });
                let listener = match listener {
                    Ok(l) => {
                        let _ = ready_tx.send(Ok(()));
                        l
                    }
                    Err(e) => {
                        let _ = ready_tx.send(Err(e));
                        return;
                    }
                };
                let mut seed = 1u64;
                while !stop.load(Ordering::Relaxed) {
                    match listener.accept() {
                        Ok((client, _)) => {
                            seed += 1;
                            connect(client, upstream, &faults, &stop, seed);
                        }
                        // Polled: the relay must notice `stop`.
                        Err(_) => std::thread::sleep(Duration::from_millis(10)),
                    }
                }
            })
        };
        ready_rx
            .recv()
            .map_err(|_| "the relay's thread died".to_string())??;
        Ok(Self {
            faults,
            stop,
            thread: Some(thread),
        })
    }
}

impl Drop for Relay {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// Connects `client` to `upstream` through two faulty directions; on a
/// failure to connect the client is closed, as a host that cannot be
/// reached closes it.
fn connect(
    client: TcpStream,
    upstream: SocketAddr,
    faults: &Arc<Faults>,
    stop: &Arc<AtomicBool>,
    seed: u64,
) {
    let Ok(server) = TcpStream::connect_timeout(&upstream, Duration::from_secs(5)) else {
        let _ = client.shutdown(Shutdown::Both);
        return;
    };
    small_buffers(std::os::fd::AsRawFd::as_raw_fd(&server));
    let _ = client.set_nonblocking(false);
    let _ = client.set_nodelay(true);
    let _ = server.set_nodelay(true);
    let ends = [client, server];
    let clone = |s: &TcpStream| s.try_clone().expect("a socket's second handle");
    for (k, (from, to)) in [(0, 1), (1, 0)].into_iter().enumerate() {
        let pipe = Arc::new(Pipe::default());
        let (reader, writer) = (clone(&ends[from]), clone(&ends[to]));
        // Either end's failure closes both: the other direction's threads
        // then end too, even one blocked writing to a partitioned peer.
        let both = [clone(&ends[0]), clone(&ends[1])];
        let both2 = [clone(&ends[0]), clone(&ends[1])];
        let (p, f, s) = (pipe.clone(), faults.clone(), stop.clone());
        std::thread::spawn(move || {
            read_side(reader, &p, &f, &s, seed * 2 + k as u64);
            p.close();
            shut(&both);
        });
        let s = stop.clone();
        std::thread::spawn(move || {
            write_side(writer, &pipe, &s);
            shut(&both2);
        });
    }
}

fn shut(ends: &[TcpStream; 2]) {
    for e in ends {
        let _ = e.shutdown(Shutdown::Both);
    }
}

/// One direction's bytes waiting for their time.
#[derive(Default)]
struct Pipe {
    state: Mutex<PipeState>,
    changed: Condvar,
}

#[derive(Default)]
struct PipeState {
    waiting: VecDeque<(Instant, Vec<u8>)>,
    bytes: usize,
    /// When the last waiting byte may leave.
    last: Option<Instant>,
    closed: bool,
}

impl Pipe {
    fn close(&self) {
        self.state.lock().unwrap().closed = true;
        self.changed.notify_all();
    }
}

fn read_side(mut from: TcpStream, pipe: &Pipe, faults: &Faults, stop: &AtomicBool, seed: u64) {
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    let mut buf = vec![0u8; 64 << 10];
    let _ = from.set_read_timeout(Some(Duration::from_millis(100)));
    while !stop.load(Ordering::Relaxed) {
        let n = match from.read(&mut buf) {
            Ok(0) => return,
            Ok(n) => n,
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) =>
            {
                continue;
            }
            Err(_) => return,
        };
        let now = Instant::now();
        let delay = Duration::from_millis(faults.delay_ms.load(Ordering::Relaxed) as u64);
        let p = faults.loss_ppm.load(Ordering::Relaxed) as f64 / 1e6;
        let lost = (0..n.div_ceil(SEGMENT))
            .filter(|_| p > 0.0 && rng.random_bool(p.min(1.0)))
            .count() as u32;
        faults.lost.fetch_add(lost, Ordering::Relaxed);
        let mut s = pipe.state.lock().unwrap();
        // In order: never before what came earlier.
        let due = s.last.map_or(now + delay, |l| l.max(now + delay)) + RTO * lost;
        while s.bytes >= QUEUE_BYTES && !s.closed && !stop.load(Ordering::Relaxed) {
            s = pipe
                .changed
                .wait_timeout(s, Duration::from_millis(100))
                .unwrap()
                .0;
        }
        if s.closed {
            return;
        }
        s.last = Some(due);
        s.bytes += n;
        s.waiting.push_back((due, buf[..n].to_vec()));
        drop(s);
        pipe.changed.notify_all();
    }
}

fn write_side(mut to: TcpStream, pipe: &Pipe, stop: &AtomicBool) {
    loop {
        let next = {
            let mut s = pipe.state.lock().unwrap();
            loop {
                if let Some(front) = s.waiting.pop_front() {
                    s.bytes -= front.1.len();
                    break Some(front);
                }
                if s.closed || stop.load(Ordering::Relaxed) {
                    break None;
                }
                s = pipe
                    .changed
                    .wait_timeout(s, Duration::from_millis(100))
                    .unwrap()
                    .0;
            }
        };
        pipe.changed.notify_all();
        let Some((due, bytes)) = next else {
            return;
        };
        // The link's delay: these bytes are on the wire until `due`.
        let wait = due.saturating_duration_since(Instant::now());
        if !wait.is_zero() {
            std::thread::sleep(wait);
        }
        if to.write_all(&bytes).is_err() {
            pipe.close();
            return;
        }
    }
}
