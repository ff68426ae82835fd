//! The learner's end (`bridge-proc serve`): a zenoh router on the run's
//! endpoint. Remote hosts' batches and episodes go into this graph's
//! `transitions` and `episodes` under remote actor ids; the learner's
//! weights go out to every host, and again to a host whose token appears;
//! the hosts' figures go to this graph's `hosts` service for `launch
//! status`.

use crate::hosts::{AckFor, Forward, Heard, HostTable, Token};
use crate::inbox::Inbox;
use crate::keys;
use crate::session::{self, Transport};
use crate::wire;
use anyhow::Context;
use common::graph::{
    Bell, EpisodeReport, GRAPH_VERSION, Graph, HostsReport, TICK, Topic, TransitionHeader, Waiter,
};
use iceoryx2::port::publisher::Publisher;
use iceoryx2::prelude::{AllocationStrategy, ipc};
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSub;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use zenoh::Wait;
use zenoh::sample::SampleKind;

type TransitionsPublisher = Publisher<ipc::Service, [f32], common::graph::TransitionHeader>;

/// What the learner's end serves: `bridge-proc serve`'s flags (see
/// [`crate::cli`]).
#[derive(Debug, Clone, PartialEq, clap::Args)]
pub struct Serve {
    #[arg(long)]
    pub run: String,
    /// A zenoh endpoint, e.g. tls/0.0.0.0:7447.
    #[arg(long)]
    pub listen: String,
    /// The run's folder: credentials, and the settings it answers with
    /// (graph.toml, train.toml, scenario.toml).
    #[arg(long)]
    pub dir: PathBuf,
    /// The hosts admitted (comma-separated names), each with its
    /// credentials file in DIR/join/.
    #[arg(long, value_delimiter = ',', required = true)]
    pub hosts: Vec<String>,
    /// Take plain TCP to an address that is not loopback (with a warning).
    #[arg(long)]
    pub insecure: bool,
    /// Another name or address for the learner's certificate (what hosts
    /// dial).
    #[arg(long = "tls-name")]
    pub tls_names: Vec<String>,
    /// What each host may send, MiB/s (a burst of one second's worth);
    /// the rest is dropped on arrival and counted (`crate::inbox::Rate`).
    #[arg(long, default_value_t = crate::inbox::Rate::DEFAULT_MIB_PER_S, value_parser = crate::inbox::Rate::parse_mib)]
    pub host_rate: f64,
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

/// Runs until SIGINT or SIGTERM.
pub fn run(s: Serve) -> anyhow::Result<()> {
    let router = Router::open(&s)?;
    let graph = Graph::new(&s.run, "bridge")?;
    let mut p = Process {
        ports: Ports::open(&graph)?,
        table: HostTable::new(router.admission.clone()),
        acked: Instant::now(),
        figures: Instant::now(),
        run: &s.run,
        router: &router,
    };
    eprintln!(
        "bridge-proc: run {} listening on {} ({}), admitting {}: their credentials are in {}",
        s.run,
        s.listen,
        match router.transport {
            Transport::Tls => "mutual TLS",
            Transport::Loopback => "plain TCP on loopback",
            Transport::Insecure => "plain TCP, insecure",
        },
        s.hosts.join(", "),
        s.dir.join(session::JOIN_DIR).display()
    );
    p.report(1.0);
    while graph.wait(Duration::ZERO) {
        // Without weights going out the bridge is no use: its end makes
        // the launcher start it again. (The thread also ends on a stop
        // request, which may come between the check above and this one.)
        if router.weights_thread.is_finished() {
            if !graph.wait(Duration::ZERO) {
                break;
            }
            anyhow::bail!("the weights' forwarding stopped");
        }
        p.tokens();
        p.message();
        p.acks();
        p.figures();
    }
    eprintln!("bridge-proc: stopped");
    let Router {
        z, weights_thread, ..
    } = router;
    session::close_within(move || {
        let _ = weights_thread.join();
        drop(z);
    });
    Ok(())
}

/// The zenoh end of the learner's bridge: the router hosts reach, and
/// what it declared.
struct Router {
    z: zenoh::Session,
    transport: Transport,
    /// What hosts send: into each host's own queue (the subscriber's
    /// callback), never blocking zenoh.
    inbox: Arc<Inbox>,
    /// The newest weights, for hosts that join later.
    latest: Arc<Mutex<Option<Vec<u8>>>>,
    weights_thread: std::thread::JoinHandle<()>,
    tokens: zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
    weights_out: zenoh::pubsub::Publisher<'static>,
    _queryable: zenoh::query::Queryable<()>,
    _data: zenoh::pubsub::Subscriber<()>,
    /// What a host's messages must pass (the run's own bounds).
    admission: common::graph::Admission,
}

impl Router {
    /// Admits `s.hosts` (revoking the others' credentials), and opens the
    /// router on `s.listen` with the run's settings as the answer to a
    /// joining host's query.
    fn open(s: &Serve) -> anyhow::Result<Self> {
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
        let admission = common::graph::Admission::from_texts(&settings.train, &settings.scenario)
            .map_err(|e| anyhow::anyhow!("{}: {e}", s.dir.display()))?;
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
        let queryable = z
            .declare_queryable(keys::config(&s.run))
            .callback(move |q| {
                let _ = q.reply(q.key_expr().clone(), answer.clone()).wait();
            })
            .wait()
            .map_err(|e| anyhow::anyhow!("zenoh queryable: {e}"))?;
        let inbox = Arc::new(Inbox::new(
            &s.hosts,
            crate::inbox::Rate::mib_per_s(s.host_rate),
        ));
        let data = {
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
        Ok(Self {
            z,
            transport,
            inbox,
            latest,
            weights_thread,
            tokens,
            weights_out,
            _queryable: queryable,
            _data: data,
            admission,
        })
    }

    /// Puts the newest weights again (for a host that joined or came
    /// back).
    fn resend(&self) {
        if let Some(w) = self.latest.lock().expect("weights lock").clone() {
            let _ = self.weights_out.put(w).wait();
        }
    }
}

/// The serve loop's state: the host table between the router and this
/// graph's ports, and when it last acknowledged and reported.
struct Process<'a> {
    run: &'a str,
    router: &'a Router,
    ports: Ports,
    table: HostTable,
    acked: Instant,
    figures: Instant,
}

impl Process<'_> {
    /// Hosts that come and go (their liveliness tokens).
    fn tokens(&mut self) {
        while let Ok(Some(t)) = self.router.tokens.try_recv() {
            let Some(name) = keys::parse_host(self.run, t.key_expr().as_str()) else {
                continue;
            };
            let token = match t.kind() {
                SampleKind::Put => Token::Appeared,
                SampleKind::Delete => Token::Went,
            };
            let heard = self.table.token(name, token, Instant::now());
            self.act(&heard);
        }
    }

    /// The next message from a host, forwarded into this graph or
    /// refused (counted; said at each power of two).
    fn message(&mut self) {
        let Some((name, message)) = self.router.inbox.next(Duration::from_millis(50)) else {
            return;
        };
        let mut heard = Heard::default();
        let why = match self
            .table
            .message(&name, &message, Instant::now(), &mut heard)
        {
            Ok(forward) => self.ports.forward(forward).err().map(|e| {
                self.table.refuse(&name);
                format!("{e:#}")
            }),
            Err(why) => Some(why.to_string()),
        };
        let refused = self.table.refused();
        if let Some(why) = why
            && refused.is_power_of_two()
        {
            eprintln!("bridge-proc: refused a message from {name} ({refused} so far): {why}");
        }
        self.act(&heard);
    }

    /// Every [`ACK_EVERY`], each host told what arrived from it; a host
    /// silent for `join::SILENCE` shown gone.
    fn acks(&mut self) {
        if self.acked.elapsed() < ACK_EVERY {
            return;
        }
        let (acks, silent) = self.table.acks(Instant::now(), crate::join::SILENCE);
        for name in silent {
            eprintln!(
                "bridge-proc: host {name} silent for {} s; shown gone",
                crate::join::SILENCE.as_secs()
            );
        }
        for AckFor { host, ack } in acks {
            // Ahead of the weights on a slow link (a late ack would
            // make the host take the learner for out of reach).
            let _ = self
                .router
                .z
                .put(keys::ack(self.run, &host), wire::encode_ack(&ack))
                .congestion_control(zenoh::qos::CongestionControl::Drop)
                .priority(zenoh::qos::Priority::InteractiveHigh)
                .express(true)
                .wait();
        }
        self.acked = Instant::now();
    }

    /// Every tick, the hosts' figures to this graph's `hosts` service.
    fn figures(&mut self) {
        let elapsed = self.figures.elapsed();
        if elapsed >= TICK {
            self.report(elapsed.as_secs_f32());
            self.figures = Instant::now();
        }
    }

    /// The hosts' figures over the last `elapsed_s` seconds.
    fn report(&mut self, elapsed_s: f32) {
        let inbox = &self.router.inbox;
        let report = self.table.report(elapsed_s, Instant::now(), |h| {
            (inbox.dropped(h), inbox.over_rate(h))
        });
        let _ = self.ports.hosts.send_copy(report);
    }

    /// Logs what `heard` says and puts the weights again where it asks.
    fn act(&self, heard: &Heard) {
        if let Some(line) = &heard.say {
            eprintln!("bridge-proc: {line}");
        }
        if heard.send_weights {
            self.router.resend();
        }
    }
}

/// This graph's ports for what hosts send.
struct Ports {
    transitions_service: PubSub<ipc::Service, [f32], TransitionHeader>,
    /// Created with the first batch's size, as an actor's is; a larger
    /// batch makes it grow.
    transitions: Option<TransitionsPublisher>,
    transitions_bell: Bell,
    episodes: Publisher<ipc::Service, EpisodeReport, ()>,
    hosts: Publisher<ipc::Service, HostsReport, ()>,
}

impl Ports {
    fn open(graph: &Graph) -> anyhow::Result<Self> {
        Ok(Self {
            transitions_service: graph.transitions()?,
            transitions: None,
            transitions_bell: graph.bell(Topic::Transitions)?,
            episodes: graph
                .episodes()?
                .publisher_builder()
                .create()
                .context("episodes publisher")?,
            hosts: graph
                .hosts()?
                .publisher_builder()
                .create()
                .context("hosts publisher")?,
        })
    }

    fn forward(&mut self, forward: Forward) -> anyhow::Result<()> {
        match forward {
            Forward::Transitions { header, floats } => {
                if self.transitions.is_none() {
                    self.transitions = Some(
                        self.transitions_service
                            .publisher_builder()
                            .initial_max_slice_len(floats.len())
                            .allocation_strategy(AllocationStrategy::PowerOfTwo)
                            .create()
                            .context("transitions publisher")?,
                    );
                }
                let publisher = self.transitions.as_ref().expect("created above");
                let sample = publisher
                    .loan_slice_uninit(floats.len())
                    .context("transitions loan")?;
                let mut sample = sample.write_from_slice(floats);
                *sample.user_header_mut() = header;
                sample.send().context("transitions send")?;
                self.transitions_bell.ring();
            }
            Forward::Episode(e) => {
                self.episodes.send_copy(e).context("episodes send")?;
            }
            Forward::Nothing => {}
        }
        Ok(())
    }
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
            .context("weights subscriber")?;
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
            while let Some(sample) = sub.receive().context("weights")? {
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
