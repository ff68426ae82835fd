//! Only the run's hosts get in, each as itself: the learner's end,
//! configured as `bridge-proc serve` configures it, admits a client with
//! credentials of the run and no one else, so a stranger can neither
//! publish transitions nor read what the run serves; over TLS a host
//! needs its certificate too, the learner must show the run's, and a host
//! puts only under its own name.

use bridge_proc::keys;
use bridge_proc::session::{self, Authority, Credentials};
use std::path::PathBuf;
use std::time::{Duration, Instant};
use zenoh::Wait;

/// A TCP port that was free a moment ago.
fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// Polls `probe` until it gives a value, for at most `limit`.
fn within<T>(limit: Duration, mut probe: impl FnMut() -> Option<T>) -> Option<T> {
    let start = Instant::now();
    loop {
        if let Some(v) = probe() {
            return Some(v);
        }
        if start.elapsed() > limit {
            return None;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn folder(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("td3dwa-bridge-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// The learner's end of run `run` in `dir` admitting `hosts`, as
/// `bridge-proc serve` opens it, with a subscriber to what hosts send
/// and the settings' queryable.
struct Learner {
    z: zenoh::Session,
    arrivals: zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
    _settings: zenoh::query::Queryable<()>,
    hosts: Vec<Credentials>,
}

fn learner(dir: &std::path::Path, run: &str, endpoint: &str, hosts: &[&str]) -> Learner {
    let names: Vec<String> = hosts.iter().map(|h| h.to_string()).collect();
    let (admitted, _) = session::admit(dir, run, &names).unwrap();
    let tls = endpoint.starts_with("tls/").then(|| {
        Authority::in_run_folder(dir, run)
            .unwrap()
            .learner_tls(&session::learner_names(endpoint, &[]))
            .unwrap()
    });
    let z = session::open(
        session::serve_config_for_run(
            endpoint,
            &dir.join(session::USERS_FILE),
            run,
            &admitted,
            tls.as_ref(),
        )
        .unwrap(),
        endpoint,
    )
    .unwrap();
    let arrivals = z.declare_subscriber(keys::from_hosts(run)).wait().unwrap();
    let settings = z
        .declare_queryable(keys::config(run))
        .callback(|q| {
            let _ = q.reply(q.key_expr().clone(), "the run's settings").wait();
        })
        .wait()
        .unwrap();
    Learner {
        z,
        arrivals,
        _settings: settings,
        hosts: admitted,
    }
}

impl Learner {
    /// Every key that arrived within `wait`.
    fn arrived(&self, wait: Duration) -> Vec<String> {
        let mut keys = Vec::new();
        let end = Instant::now() + wait;
        while let Ok(Some(s)) = self
            .arrivals
            .recv_timeout(end.saturating_duration_since(Instant::now()))
        {
            keys.push(s.key_expr().as_str().to_string());
        }
        keys
    }
}

/// `host` puts on `ours` until it arrives, then 20 puts on `theirs`,
/// then `ours` once more: the keys and first bytes of what arrived after
/// the first put (once the last is in, whatever went before it has had
/// its chance).
fn sends(learner: &Learner, host: &zenoh::Session, ours: &str, theirs: &str) -> Vec<(String, u8)> {
    let arrived = within(Duration::from_secs(60), || {
        host.put(ours, vec![2u8; 64]).wait().unwrap();
        learner
            .arrivals
            .recv_timeout(Duration::from_millis(200))
            .unwrap()
            .map(|s| s.key_expr().as_str().to_string())
    })
    .expect("the host's own transitions reached the learner's end");
    assert_eq!(arrived, ours);
    for _ in 0..20 {
        host.put(theirs, vec![3u8; 64]).wait().unwrap();
    }
    host.put(ours, vec![5u8; 64]).wait().unwrap();
    let mut seen = Vec::new();
    within(Duration::from_secs(60), || {
        let s = learner
            .arrivals
            .recv_timeout(Duration::from_millis(200))
            .unwrap()?;
        let k = (
            s.key_expr().as_str().to_string(),
            s.payload().to_bytes().first().copied().unwrap_or(0),
        );
        let done = k == (ours.to_string(), 5);
        seen.push(k);
        done.then_some(())
    })
    .expect("the host's last put arrived");
    seen
}

#[test]
fn a_peer_without_the_runs_credentials_cannot_publish_or_read() {
    let dir = folder("auth");
    let run = "auth";
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let l = learner(&dir, run, &endpoint, &["h1"]);
    let creds = l.hosts[0].clone();

    // A client without credentials, or with a wrong password, is refused.
    let Err(e) = session::open(session::join_config(&endpoint, None).unwrap(), &endpoint) else {
        panic!("a client without credentials was admitted");
    };
    assert!(e.to_string().contains(&endpoint), "{e}");
    let mut wrong = creds.clone();
    wrong.password = "0".repeat(32);
    assert!(
        session::open(
            session::join_config(&endpoint, Some(&wrong)).unwrap(),
            &endpoint
        )
        .is_err(),
        "a client with a wrong password was admitted"
    );

    // A stranger that opens a peer session (which needs no connection to
    // open) and tries: no link is ever established, and what it sends
    // and asks reaches no one.
    let mut stranger_cfg = session::join_config(&endpoint, None).unwrap();
    stranger_cfg.insert_json5("mode", "\"peer\"").unwrap();
    let stranger = session::open(stranger_cfg, &endpoint).unwrap();
    let key = keys::from_host(run, "h1", "transitions");
    stranger.put(&key, vec![1u8; 64]).wait().unwrap();

    // The run's own host gets in, and what it sends arrives.
    let host = session::open(
        session::join_config(&endpoint, Some(&creds)).unwrap(),
        &endpoint,
    )
    .unwrap();
    let replies = host.get(keys::config(run)).wait().unwrap();
    let answer = replies
        .recv()
        .expect("the host's query was answered")
        .into_result()
        .expect("a reply, not an error");
    assert_eq!(answer.payload().to_bytes().as_ref(), b"the run's settings");
    let ours = keys::from_host(run, "h1", "episodes");
    let seen = sends(&l, &host, &ours, &ours);
    assert!(seen.iter().all(|(k, _)| *k == ours), "{seen:?}");

    // By now the stranger has had as long as the host to connect.
    stranger.put(&key, vec![1u8; 64]).wait().unwrap();
    assert_eq!(
        stranger.info().routers_zid().wait().count() + stranger.info().peers_zid().wait().count(),
        0,
        "the stranger has a link"
    );
    let stranger_replies = stranger
        .get(keys::config(run))
        .timeout(Duration::from_secs(1))
        .wait()
        .unwrap();
    assert!(
        stranger_replies.recv().is_err(),
        "the stranger read the run's settings"
    );
    assert!(
        !l.arrived(Duration::from_millis(500)).contains(&key),
        "the stranger's message arrived"
    );
    drop(l);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn over_tls_each_host_is_itself_and_the_learner_is_the_runs() {
    let dir = folder("tls");
    let run = "tls";
    let endpoint = format!("tls/127.0.0.1:{}", free_port());
    let l = learner(&dir, run, &endpoint, &["h1", "h2"]);
    let (h1, h2) = (l.hosts[0].clone(), l.hosts[1].clone());

    // Host h1 gets in over TLS; its puts arrive, but not the ones it makes
    // under h2's name, nor weights it puts for the others.
    let host = session::connect(&endpoint, &h1, Duration::from_secs(60)).unwrap();
    let weights = l.z.declare_subscriber(keys::weights(run)).wait().unwrap();
    host.put(keys::weights(run), vec![9u8; 64]).wait().unwrap();
    let ours = keys::from_host(run, "h1", "transitions");
    let theirs = keys::from_host(run, "h2", "transitions");
    let seen = sends(&l, &host, &ours, &theirs);
    assert!(
        seen.iter().all(|(k, _)| *k == ours),
        "h1 sent as h2: {seen:?}"
    );
    assert!(
        weights.try_recv().unwrap().is_none(),
        "a host's weights reached the learner's end"
    );
    let replies = host.get(keys::config(run)).wait().unwrap();
    assert!(
        replies.recv().unwrap().into_result().is_ok(),
        "h1 read the settings"
    );

    // Each secret alone is not enough: h1's certificate with h2's
    // password (or the reverse) matches no host, so nothing it sends
    // counts; no certificate, or one of another run's authority, gets no
    // link at all.
    let mixed = Credentials {
        user: h2.user.clone(),
        password: h2.password.clone(),
        ..h1.clone()
    };
    let impostor = session::open(
        session::join_config(&endpoint, Some(&mixed)).unwrap(),
        &endpoint,
    )
    .expect("the TLS link and the password are each valid");
    for _ in 0..20 {
        impostor.put(&theirs, vec![4u8; 64]).wait().unwrap();
        impostor.put(&ours, vec![4u8; 64]).wait().unwrap();
    }
    let mut no_certificate = session::join_config(&endpoint, Some(&h1)).unwrap();
    no_certificate
        .insert_json5("transport/link/tls/enable_mtls", "false")
        .unwrap();
    assert!(
        session::open(no_certificate, &endpoint).is_err(),
        "a host without a certificate got in"
    );
    let other_run = Authority::generate(run)
        .unwrap()
        .host_credentials("h1")
        .unwrap();
    let forged = Credentials {
        user: h1.user.clone(),
        password: h1.password.clone(),
        ..other_run
    };
    assert!(
        session::open(
            session::join_config(&endpoint, Some(&forged)).unwrap(),
            &endpoint
        )
        .is_err(),
        "a certificate of another authority got in"
    );
    // (h1's own session is still in: its put once more proves the
    // impostor's went before it.)
    let seen = sends(&l, &host, &ours, &ours);
    assert!(
        seen.iter().all(|(k, byte)| *k == ours && *byte != 4),
        "the impostor's messages arrived: {seen:?}"
    );

    // A host cannot pose as the learner: its certificate names no address
    // and is for clients only, so a router serving with it is refused by
    // another host. The same
    // router with a learner's certificate is taken, which shows the
    // refusal is the certificate's doing.
    let fake = format!("tls/127.0.0.1:{}", free_port());
    let stolen = session::ServerTls {
        ca: h2.ca.clone(),
        certificate: h2.certificate.clone(),
        key: h2.key.clone(),
    };
    let fake_router = session::open(
        session::serve_config_for_run(
            &fake,
            &dir.join(session::USERS_FILE),
            run,
            &l.hosts,
            Some(&stolen),
        )
        .unwrap(),
        &fake,
    )
    .unwrap();
    assert!(
        session::open(session::join_config(&fake, Some(&h1)).unwrap(), &fake).is_err(),
        "a host took another host's certificate for the learner's"
    );
    drop(fake_router);
    let real = format!("tls/127.0.0.1:{}", free_port());
    let learners = Authority::in_run_folder(&dir, run)
        .unwrap()
        .learner_tls(&session::learner_names(&real, &[]))
        .unwrap();
    let _second = session::open(
        session::serve_config_for_run(
            &real,
            &dir.join(session::USERS_FILE),
            run,
            &l.hosts,
            Some(&learners),
        )
        .unwrap(),
        &real,
    )
    .unwrap();
    session::connect(&real, &h1, Duration::from_secs(60))
        .expect("the learner's certificate is taken");

    // A learner whose certificate does not name the address dialled is
    // refused too (a certificate for another machine of the run).
    let elsewhere = format!("tls/127.0.0.1:{}", free_port());
    let wrong_name = Authority::in_run_folder(&dir, run)
        .unwrap()
        .learner_tls(&["10.9.9.9".to_string()])
        .unwrap();
    let _third = session::open(
        session::serve_config_for_run(
            &elsewhere,
            &dir.join(session::USERS_FILE),
            run,
            &l.hosts,
            Some(&wrong_name),
        )
        .unwrap(),
        &elsewhere,
    )
    .unwrap();
    assert!(
        session::open(
            session::join_config(&elsewhere, Some(&h1)).unwrap(),
            &elsewhere
        )
        .is_err(),
        "a learner's certificate for another address was taken"
    );
    drop(l);
    let _ = std::fs::remove_dir_all(&dir);
}
