//! The learner's end (`bridge-proc serve`): a zenoh router on the run's
//! endpoint. Remote hosts' batches and episodes go into this graph's
//! `transitions` and `episodes` under remote actor ids; the learner's
//! weights go out to every host, and again to a host whose token appears;
//! the hosts' figures go to this graph's `hosts` service for `launch
//! status`.

use crate::inbox::{Inbox, Message};
use crate::keys;
use crate::session::{self, Transport};
use crate::wire;
use common::graph::{
    EpisodeReport, GRAPH_VERSION, Graph, HostEntry, HostsReport, MAX_ACTORS, MAX_HOST_NAME,
    MAX_HOSTS, TICK, Topic, Waiter, remote_actor,
};
use iceoryx2::port::publisher::Publisher;
use iceoryx2::prelude::{AllocationStrategy, ipc};
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use zenoh::Wait;
use zenoh::sample::SampleKind;

type TransitionsPublisher = Publisher<ipc::Service, [f32], common::graph::TransitionHeader>;

/// What the learner's end serves.
#[derive(Debug, Clone)]
pub struct Serve {
    pub run: String,
    /// A zenoh endpoint, e.g. `tls/0.0.0.0:7447`.
    pub listen: String,
    /// The hosts admitted, each with its credentials file in `dir/join/`.
    pub hosts: Vec<String>,
    /// Plain TCP off this machine is taken (with a warning).
    pub insecure: bool,
    /// More names for the learner's certificate (what hosts dial).
    pub tls_names: Vec<String>,
    /// The run's folder: credentials, and the settings it answers with
    /// (`graph.toml`, `train.toml`, `scenario.toml`).
    pub dir: PathBuf,
    /// What each host may send (`crate::inbox::Rate`).
    pub rate: crate::inbox::Rate,
}

/// The run's settings as a joining host gets them: the texts of the run
/// folder's files.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RunSettings {
    pub graph: String,
    pub train: String,
    pub scenario: String,
}

impl RunSettings {
    pub const FILES: [&str; 3] = ["graph.toml", "train.toml", "scenario.toml"];

    pub fn read(dir: &std::path::Path) -> anyhow::Result<Self> {
        let read = |f: &str| {
            let p = dir.join(f);
            std::fs::read_to_string(&p).map_err(|e| anyhow::anyhow!("reading {}: {e}", p.display()))
        };
        Ok(Self {
            graph: read(Self::FILES[0])?,
            train: read(Self::FILES[1])?,
            scenario: read(Self::FILES[2])?,
        })
    }

    /// Writes the three files into `dir`, each atomically.
    pub fn write(&self, dir: &std::path::Path) -> anyhow::Result<()> {
        for (f, text) in Self::FILES
            .iter()
            .zip([&self.graph, &self.train, &self.scenario])
        {
            common::container::write_atomic(&dir.join(f), text.as_bytes())?;
        }
        Ok(())
    }
}

/// How often each host is told what arrived from it.
const ACK_EVERY: Duration = Duration::from_millis(100);

/// One remote host as this end tracks it.
#[derive(Debug)]
struct Host {
    name: String,
    number: u32,
    alive: bool,
    /// Its liveliness token is there (a host shown gone for its silence
    /// may still hold it, and comes back up at its next message).
    token: bool,
    transitions: u64,
    episodes: u64,
    /// Per slot, transitions since the last figures.
    window: [u64; MAX_ACTORS],
    per_actor: [f32; MAX_ACTORS],
    rate: f32,
    report: wire::HostReport,
    heard: Instant,
    /// What its episode reports may claim.
    ledger: crate::ledger::Ledger,
    /// Its messages refused (malformed, or reports its transitions do
    /// not cover).
    refused: u64,
    /// Its messages dropped because its queue was full...
    queue_dropped: u64,
    /// ...or because it was over its rate.
    over_rate: u64,
    /// Its batch numbers: what it sent that never arrived.
    numbering: wire::Numbering,
    /// When the latest weights were last put again for it (its token
    /// appeared).
    weights_resent: Option<Instant>,
}

impl Host {
    fn entry(&self) -> HostEntry {
        let mut name = [0u8; MAX_HOST_NAME];
        let n = self.name.len().min(MAX_HOST_NAME);
        name[..n].copy_from_slice(&self.name.as_bytes()[..n]);
        HostEntry {
            name,
            host: self.number,
            alive: self.alive as u32,
            actors: self.per_actor.iter().filter(|r| **r > 0.0).count() as u32,
            transitions_per_s: self.rate,
            transitions: self.transitions,
            sent: self.report.sent,
            dropped: self.report.dropped,
            episodes: self.episodes,
            weights_version: self.report.weights_version,
            silent_s: self.heard.elapsed().as_secs_f32(),
            per_actor: self.per_actor,
            refused: self.refused,
            queue_dropped: self.queue_dropped,
            over_rate: self.over_rate,
            lost: self.numbering.lost,
        }
    }
}

/// The hosts by name; numbers from 1 in the order they first appeared,
/// kept when a host goes and comes back.
#[derive(Debug)]
struct Hosts(Vec<Host>, u32);

impl Hosts {
    /// A host that sent a message: only one whose token was seen.
    fn known(&mut self, name: &str) -> Option<&mut Host> {
        self.0.iter_mut().find(|h| h.name == name)
    }

    /// A host whose token appeared: known, or added (a gone host's entry
    /// makes room when the table is full).
    fn get(&mut self, name: &str) -> Option<&mut Host> {
        if let Some(i) = self.0.iter().position(|h| h.name == name) {
            return Some(&mut self.0[i]);
        }
        if crate::check_host_name(name).is_err() || self.1 > common::graph::MAX_HOST_NUMBER {
            return None;
        }
        if self.0.len() >= MAX_HOSTS {
            let gone = self.0.iter().position(|h| !h.alive)?;
            self.0.remove(gone);
        }
        self.0.push(Host {
            name: name.to_string(),
            // Numbers are never given twice, so actor ids stay apart.
            number: self.1,
            alive: true,
            token: true,
            transitions: 0,
            episodes: 0,
            window: [0; MAX_ACTORS],
            per_actor: [0.0; MAX_ACTORS],
            rate: 0.0,
            report: wire::HostReport::default(),
            heard: Instant::now(),
            ledger: crate::ledger::Ledger::default(),
            refused: 0,
            queue_dropped: 0,
            over_rate: 0,
            numbering: wire::Numbering::default(),
            weights_resent: None,
        });
        self.1 += 1;
        self.0.last_mut()
    }

    fn report(&mut self, elapsed: f32) -> HostsReport {
        let mut r = HostsReport {
            version: GRAPH_VERSION,
            count: self.0.len() as u32,
            ..Default::default()
        };
        for (h, e) in self.0.iter_mut().zip(r.hosts.iter_mut()) {
            for (rate, n) in h.per_actor.iter_mut().zip(h.window.iter_mut()) {
                *rate = *n as f32 / elapsed;
                *n = 0;
            }
            h.rate = h.per_actor.iter().sum();
            *e = h.entry();
        }
        r
    }
}

/// Runs until SIGINT or SIGTERM.
pub fn run(s: Serve) -> anyhow::Result<()> {
    common::graph::check_run_name(&s.run)?;
    let transport = session::transport(&s.listen, s.insecure)?;
    if transport == Transport::Insecure {
        eprintln!("bridge-proc: {}", session::INSECURE_WARNING);
    }
    let (admitted, revoked) = session::admit(&s.dir, &s.run, &s.hosts)?;
    for r in revoked {
        eprintln!(
            "bridge-proc: host `{r}` is no longer admitted (not in --hosts); its credentials file is removed"
        );
    }
    let tls = match transport {
        Transport::Tls => Some(
            session::Authority::in_run_folder(&s.dir, &s.run)?
                .learner_tls(&session::learner_names(&s.listen, &s.tls_names))?,
        ),
        Transport::Loopback | Transport::Insecure => None,
    };
    let settings = RunSettings::read(&s.dir)?;
    let config = session::serve_config_for_run(
        &s.listen,
        &s.dir.join(session::USERS_FILE),
        &s.run,
        &admitted,
        tls.as_ref(),
    )?;
    let z = session::open(config, &s.listen)?;
    let latest: Arc<Mutex<Option<Vec<u8>>>> = Arc::default();
    let weights_thread = {
        let (z, run, latest) = (z.clone(), s.run.clone(), latest.clone());
        std::thread::Builder::new()
            .name("weights".into())
            .spawn(move || forward_weights(&z, &run, &latest))?
    };
    let answer = toml::to_string(&settings)?;
    let _queryable = z
        .declare_queryable(keys::config(&s.run))
        .callback(move |q| {
            let _ = q.reply(q.key_expr().clone(), answer.clone()).wait();
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("zenoh queryable: {e}"))?;
    // What hosts send: into each host's own queue, never blocking zenoh.
    let inbox = Arc::new(Inbox::new(&s.hosts, s.rate));
    let _data = {
        let (inbox, run) = (inbox.clone(), s.run.clone());
        z.declare_subscriber(keys::from_hosts(&s.run))
            .callback(move |sample| {
                let key = sample.key_expr().as_str();
                let (host, what) = keys::parse_from_host(&run, key).unwrap_or(("", ""));
                inbox.push(host, what, &sample.payload().to_bytes());
            })
            .wait()
            .map_err(|e| anyhow::anyhow!("zenoh subscriber: {e}"))?
    };
    let tokens = z
        .liveliness()
        .declare_subscriber(keys::hosts(&s.run))
        .history(true)
        .wait()
        .map_err(|e| anyhow::anyhow!("zenoh liveliness subscriber: {e}"))?;
    let weights_out = z
        .declare_publisher(keys::weights(&s.run))
        .wait()
        .map_err(|e| anyhow::anyhow!("zenoh publisher: {e}"))?;

    let graph = Graph::new(&s.run, "bridge")?;
    let transitions_service = graph.transitions()?;
    // Created with the first batch's size, as an actor's is; a larger
    // batch makes it grow.
    let mut transitions: Option<TransitionsPublisher> = None;
    let transitions_bell = graph.bell(Topic::Transitions)?;
    let episodes_service = graph.episodes()?;
    let episodes = episodes_service
        .publisher_builder()
        .create()
        .map_err(|e| anyhow::anyhow!("episodes publisher: {e:?}"))?;
    let hosts_service = graph.hosts()?;
    let hosts_out = hosts_service
        .publisher_builder()
        .create()
        .map_err(|e| anyhow::anyhow!("hosts publisher: {e:?}"))?;
    eprintln!(
        "bridge-proc: run {} listening on {} ({}), admitting {}: their credentials are in {}",
        s.run,
        s.listen,
        match transport {
            Transport::Tls => "mutual TLS",
            Transport::Loopback => "plain TCP on loopback",
            Transport::Insecure => "plain TCP, insecure",
        },
        s.hosts.join(", "),
        s.dir.join(session::JOIN_DIR).display()
    );

    let mut hosts = Hosts(Vec::new(), 1);
    let (mut floats, mut refused) = (Vec::new(), 0u64);
    let (mut figures, mut acked) = (Instant::now(), Instant::now());
    let _ = hosts_out.send_copy(hosts.report(1.0));
    while graph.wait(Duration::ZERO) {
        // Without weights going out the bridge is no use: its end makes
        // the launcher start it again. (The thread also ends on a stop
        // request, which may come between the check above and this one.)
        if weights_thread.is_finished() {
            if !graph.wait(Duration::ZERO) {
                break;
            }
            anyhow::bail!("the weights' forwarding stopped");
        }
        // Hosts that come and go.
        while let Ok(Some(t)) = tokens.try_recv() {
            let Some(name) = keys::parse_host(&s.run, t.key_expr().as_str()) else {
                continue;
            };
            let Some(h) = hosts.get(name) else {
                eprintln!(
                    "bridge-proc: host {name:?} refused (a bad name, {MAX_HOSTS} hosts alive already, or the run's host numbers used up)"
                );
                continue;
            };
            h.heard = Instant::now();
            match t.kind() {
                SampleKind::Put => {
                    if !h.token {
                        // Joined again: perhaps from a fresh folder, its
                        // episodes numbered from 0 again.
                        h.ledger.rejoined();
                    }
                    h.alive = true;
                    h.token = true;
                    eprintln!("bridge-proc: host {name} (number {}) joined", h.number);
                    // It gets the latest weights at once; at most once a
                    // second per host, so a host that drops and declares
                    // its token in a loop cannot make the learner's end
                    // flood every host with weights.
                    let due = h
                        .weights_resent
                        .is_none_or(|t| t.elapsed() >= Duration::from_secs(1));
                    if due && let Some(w) = latest.lock().expect("weights lock").clone() {
                        let _ = weights_out.put(w).wait();
                        h.weights_resent = Some(Instant::now());
                    }
                }
                SampleKind::Delete => {
                    h.alive = false;
                    h.token = false;
                    eprintln!("bridge-proc: host {name} gone");
                }
            }
        }
        if let Some((name, Message { what, bytes })) = inbox.next(Duration::from_millis(50)) {
            let name = name.as_str();
            let Some(h) = hosts.known(name) else {
                refused += 1;
                continue;
            };
            h.heard = Instant::now();
            if !h.alive && h.token {
                // Shown gone for its silence, with its token still there:
                // it is up again, and gets the latest weights.
                h.alive = true;
                eprintln!("bridge-proc: host {name} heard again");
                if h.weights_resent
                    .is_none_or(|t| t.elapsed() >= Duration::from_secs(1))
                    && let Some(w) = latest.lock().expect("weights lock").clone()
                {
                    let _ = weights_out.put(w).wait();
                    h.weights_resent = Some(Instant::now());
                }
            }
            let outcome: anyhow::Result<()> = (|| {
                match what.as_str() {
                    "transitions" => {
                        let (seq, mut header) = wire::decode_transitions(&bytes, &mut floats)?;
                        let slot = header.actor as usize;
                        anyhow::ensure!(slot < MAX_ACTORS, "slot {slot}");
                        header.actor = remote_actor(h.number, header.actor)
                            .ok_or_else(|| anyhow::anyhow!("host number {}", h.number))?;
                        if transitions.is_none() {
                            transitions = Some(
                                transitions_service
                                    .publisher_builder()
                                    .initial_max_slice_len(floats.len())
                                    .allocation_strategy(AllocationStrategy::PowerOfTwo)
                                    .create()
                                    .map_err(|e| anyhow::anyhow!("transitions publisher: {e:?}"))?,
                            );
                        }
                        let publisher = transitions.as_ref().expect("created above");
                        let sample = publisher
                            .loan_slice_uninit(floats.len())
                            .map_err(|e| anyhow::anyhow!("transitions loan: {e:?}"))?;
                        let mut sample = sample.write_from_slice(&floats);
                        *sample.user_header_mut() = header;
                        sample
                            .send()
                            .map_err(|e| anyhow::anyhow!("transitions send: {e:?}"))?;
                        transitions_bell.ring();
                        h.numbering.arrived(seq, header.count);
                        h.transitions += header.count as u64;
                        h.window[slot] += header.count as u64;
                        h.ledger.transitions(slot, header.count);
                    }
                    "episodes" => {
                        let mut e: EpisodeReport = wire::decode_episode(&bytes)?;
                        h.ledger
                            .episode(e.actor as usize, &e)
                            .map_err(|why| anyhow::anyhow!("episode report: {why}"))?;
                        e.actor = remote_actor(h.number, e.actor)
                            .ok_or_else(|| anyhow::anyhow!("host number {}", h.number))?;
                        episodes
                            .send_copy(e)
                            .map_err(|e| anyhow::anyhow!("episodes send: {e:?}"))?;
                        h.episodes += 1;
                    }
                    "report" => {
                        h.report = wire::decode_report(&bytes)?;
                        h.numbering.reported(h.report.sent);
                    }
                    other => anyhow::bail!("unknown message kind {other:?}"),
                }
                Ok(())
            })();
            if let Err(e) = outcome {
                refused += 1;
                h.refused += 1;
                if refused.is_power_of_two() {
                    eprintln!(
                        "bridge-proc: refused a message from {name} ({refused} so far): {e:#}"
                    );
                }
            }
        }
        // What arrived, to each host, and the hosts gone silent shown
        // gone (zenoh's lease may never end a stuck link: see the
        // crate's doc).
        if acked.elapsed() >= ACK_EVERY {
            for h in hosts.0.iter_mut().filter(|h| h.alive) {
                if h.heard.elapsed() >= crate::join::SILENCE {
                    h.alive = false;
                    eprintln!(
                        "bridge-proc: host {} silent for {} s; shown gone",
                        h.name,
                        crate::join::SILENCE.as_secs()
                    );
                    continue;
                }
                // Before its first batch too: a host that hears nothing
                // sends nothing.
                let ack = wire::Ack {
                    version: GRAPH_VERSION,
                    expected: h.numbering.expected().unwrap_or(0),
                };
                // Ahead of the weights on a slow link (a late ack would
                // make the host take the learner for out of reach).
                let _ = z
                    .put(keys::ack(&s.run, &h.name), wire::encode_ack(&ack))
                    .congestion_control(zenoh::qos::CongestionControl::Drop)
                    .priority(zenoh::qos::Priority::InteractiveHigh)
                    .express(true)
                    .wait();
            }
            acked = Instant::now();
        }
        let elapsed = figures.elapsed();
        if elapsed >= TICK {
            for h in hosts.0.iter_mut() {
                h.queue_dropped = inbox.dropped(&h.name);
                h.over_rate = inbox.over_rate(&h.name);
            }
            let _ = hosts_out.send_copy(hosts.report(elapsed.as_secs_f32()));
            figures = Instant::now();
        }
    }
    eprintln!("bridge-proc: stopped");
    session::close_within(move || {
        let _ = weights_thread.join();
        drop(z);
    });
    Ok(())
}

/// The learner's weights to every host, as they are published; the
/// newest kept in `latest` for hosts that join later.
fn forward_weights(z: &zenoh::Session, run: &str, latest: &Mutex<Option<Vec<u8>>>) {
    let outcome = (|| -> anyhow::Result<()> {
        let graph = Graph::new(run, "bridge-weights")?;
        let service = graph.weights()?;
        let sub = service
            .subscriber_builder()
            .create()
            .map_err(|e| anyhow::anyhow!("weights subscriber: {e:?}"))?;
        let inbox = graph.inbox(Topic::Weights)?;
        let waiter = Waiter::new()?;
        let _attached = waiter.attach(&inbox)?;
        // Created after the subscriber, as an actor's: its arrival makes
        // the learner deliver its latest weights (history 1) here.
        let _announce = graph.bell(Topic::Transitions)?;
        let publisher = z
            .declare_publisher(keys::weights(run))
            .wait()
            .map_err(|e| anyhow::anyhow!("zenoh publisher: {e}"))?;
        while waiter.wait_for(|| sub.has_samples().unwrap_or(true), TICK)? {
            inbox.drain();
            let mut newest = None;
            while let Some(sample) = sub
                .receive()
                .map_err(|e| anyhow::anyhow!("weights: {e:?}"))?
            {
                if sample.user_header().version == GRAPH_VERSION {
                    newest = Some(wire::encode_weights(sample.user_header(), sample.payload()));
                }
            }
            if let Some(w) = newest {
                publisher
                    .put(w.clone())
                    .wait()
                    .map_err(|e| anyhow::anyhow!("zenoh put: {e}"))?;
                *latest.lock().expect("weights lock") = Some(w);
            }
        }
        Ok(())
    })();
    if let Err(e) = outcome {
        eprintln!("bridge-proc: weights: {e:#}");
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn host_numbers_never_wrap_into_local_actor_ids() {
        let mut hosts = Hosts(Vec::new(), 1);
        // Names cycled through the table: each new name a new number, the
        // gone ones making room.
        for i in 0..40 {
            let h = hosts.get(&format!("h{i}")).expect("room in the table");
            assert_eq!(h.number, i + 1);
            h.alive = false;
        }
        hosts.1 = common::graph::MAX_HOST_NUMBER;
        let last = hosts.get("last").expect("the last number").number;
        let id = remote_actor(last, 0xffff).unwrap();
        assert!(id >= 1 << 16, "{id:#x} is a local actor's id");
        assert!(hosts.get("one-more").is_none(), "a number past the last");
        assert!(hosts.get("last").is_some(), "a known host keeps its number");
        assert_eq!(remote_actor(0x1_0000, 3), None);
        assert_eq!(remote_actor(0, 3), None);
    }
}
