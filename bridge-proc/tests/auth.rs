//! Only the run's hosts get in: the learner's end, configured as
//! `bridge-proc serve` configures it, admits a client with the run's
//! credentials and no one else, so a stranger can neither publish
//! transitions nor read what the run serves.

use bridge_proc::keys;
use bridge_proc::session::{self, Credentials};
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

#[test]
fn a_peer_without_the_runs_credentials_cannot_publish_or_read() {
    let dir = std::env::temp_dir().join(format!("td3dwa-bridge-auth-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let run = "auth";
    let creds = Credentials::in_run_folder(&dir, run).unwrap();
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let router = session::open(
        session::serve_config(&endpoint, &dir.join(session::USERS_FILE)).unwrap(),
        &endpoint,
    )
    .unwrap();
    let arrivals = router
        .declare_subscriber(keys::from_hosts(run))
        .wait()
        .unwrap();
    let _settings = router
        .declare_queryable(keys::config(run))
        .callback(|q| {
            let _ = q.reply(q.key_expr().clone(), "the run's settings").wait();
        })
        .wait()
        .unwrap();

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
    let key = keys::from_host(run, "stranger", "transitions");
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
    let ours = keys::from_host(run, "h1", "transitions");
    let arrived = within(Duration::from_secs(60), || {
        host.put(&ours, vec![2u8; 64]).wait().unwrap();
        arrivals
            .recv_timeout(Duration::from_millis(200))
            .unwrap()
            .map(|s| s.key_expr().as_str().to_string())
    })
    .expect("the host's transitions reached the learner's end");
    assert_eq!(arrived, ours, "the stranger's message arrived");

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
    while let Ok(Some(s)) = arrivals.try_recv() {
        assert_eq!(
            s.key_expr().as_str(),
            ours,
            "the stranger's message arrived"
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}
