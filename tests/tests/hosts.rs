//! The graph across hosts: `launch train --actors N --listen ENDPOINT`
//! and `launch join ENDPOINT`. The two "hosts" here are two graphs on
//! one machine under different run names (`RUN` and `RUN-h1`), so their
//! iceoryx2 services never meet: only zenoh over 127.0.0.1 joins them.

use e2e_tests::{
    Spawned, left_running, read, scratch, signal, start_graph, wait_for, wait_for_status,
};
use std::path::Path;
use std::time::Duration;

/// A TCP port that was free a moment ago.
fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// The `launch status` line of remote host `host`.
fn host_line<'a>(out: &'a str, host: &str) -> Option<&'a str> {
    out.lines()
        .find(|l| l.trim_start().starts_with(&format!("host {host} ")))
}

/// A figure in a status line: the number before `unit` (e.g. " transitions").
fn figure(line: &str, unit: &str) -> Option<u64> {
    let end = line.find(unit)?;
    let start = line[..end].rfind(' ').map_or(0, |i| i + 1);
    line[start..end].parse().ok()
}

/// The number after `prefix` (e.g. "weights v").
fn after(line: &str, prefix: &str) -> Option<u64> {
    let at = line.find(prefix)? + prefix.len();
    line[at..]
        .split(|c: char| !c.is_ascii_digit())
        .next()?
        .parse()
        .ok()
}

/// Host `h1`'s credentials file in the learner's run folder `d`.
fn h1_credentials(d: &Path) -> std::path::PathBuf {
    bridge_proc::session::credentials_path(d, "h1")
}

/// `launch join` as host `h1` (its credentials file in the learner's run
/// folder), in an iceoryx2 domain of its own: its
/// `XDG_RUNTIME_DIR` is its own, so its shared memory has another root
/// and prefix (`common::graph::iceoryx_config`) and its processes could
/// not see the learner's host's services even under the same names.
fn join(endpoint: &str, run: &str, runs: &Path, home: &Path) -> Spawned {
    join_into(endpoint, run, runs, runs, home)
}

/// [`join`], its own run folder in `own` (a fresh folder: a fresh slot
/// book, its episodes numbered from 0).
fn join_into(endpoint: &str, run: &str, runs: &Path, own: &Path, home: &Path) -> Spawned {
    // Short (event sockets live under it, and a socket's path is at most
    // 107 bytes): in the test's folder, beside `runs`.
    let xdg = runs.parent().unwrap().join("x");
    std::fs::create_dir_all(&xdg).unwrap();
    std::fs::create_dir_all(home).unwrap();
    Spawned::start_with(
        home,
        &[("XDG_RUNTIME_DIR", &xdg)],
        "launch",
        &[
            "join",
            endpoint,
            "--run",
            run,
            "--actors",
            "1",
            "--credentials",
            h1_credentials(&runs.join(run)).to_str().unwrap(),
            "--runs",
            own.to_str().unwrap(),
        ],
    )
}

/// A remote host feeds the learner and gets its weights; it dies, and
/// the learner's host goes on and shows it gone; it comes back and gets
/// the latest weights at once; the network drops, and its actors go on
/// while it counts what it could not deliver, then delivers again; the
/// learner's end is killed and started again, and the host delivers to
/// the new one; it comes back from a fresh folder, its episodes
/// numbered from 0 again, and they count.
#[test]
fn a_remote_host_joins_dies_comes_back_and_survives_a_network_drop() {
    let dir = scratch("hosts");
    let run = format!("e2e-hosts-{}", std::process::id());
    let runs = dir.join("runs");
    // Over TLS, as between machines (a bare address is tls/).
    let address = format!("127.0.0.1:{}", free_port());
    let endpoint = format!("tls/{address}");
    let graph = start_graph(
        &dir,
        &run,
        "1",
        "100000000",
        &["--listen", &address, "--hosts", "h1,h2"],
    );
    let d = runs.join(&run);
    wait_for(
        "the hosts' credentials",
        || h1_credentials(&d).is_file().then_some(()),
        || graph.stderr(),
    );
    let remote = format!("{run}-h1");
    let rd = runs.join(&remote);

    // 1. It joins: its actor's transitions and episodes reach the
    //    learner's host, and the learner's weights reach it.
    let host = join(&endpoint, &run, &runs, &dir.join("h1"));
    let out = wait_for_status(&run, "host h1 feeding, with weights and episodes", |out| {
        host_line(out, "h1").is_some_and(|l| {
            l.contains(": up, 1 actor(s)")
                && figure(l, " transitions").is_some_and(|n| n > 0)
                && figure(l, " episodes").is_some_and(|n| n > 0)
                && after(l, "weights v").is_some_and(|v| v > 0)
        })
    });
    assert!(out.contains("bridge"), "{out}");
    // An honest host's reports are all covered by its transitions.
    let line = host_line(&out, "h1").unwrap();
    assert_eq!(figure(line, " messages refused here"), Some(0), "{line}");
    // The remote actor's episodes are in the launcher's count (and
    // log.csv, which has a row for each episode it counts).
    wait_for(
        "the remote actor's episodes in the launcher's progress",
        || {
            let err = graph.stderr();
            let line = err.lines().rev().find(|l| l.contains("(remote "))?;
            (after(line, "(remote ")? > 0).then_some(())
        },
        || graph.stderr(),
    );

    // A second host that asks for the same name is refused.
    let twin = Spawned::start_in(
        &dir.join("h1"),
        "launch",
        &[
            "join",
            &endpoint,
            "--run",
            &run,
            "--runs",
            dir.join("twin").to_str().unwrap(),
            "--credentials",
            h1_credentials(&d).to_str().unwrap(),
        ],
    );
    let (status, _, err) = twin.finish();
    assert!(!status.success() && err.contains("is in use"), "{err}");

    // 2. Every process of the remote host is killed: the learner's host
    //    goes on, and shows it gone.
    host.signal("-STOP");
    let killed = std::time::Instant::now();
    signal("-KILL", &remote);
    host.signal("-KILL");
    drop(host);
    let gone = wait_for_status(&run, "host h1 shown gone", |out| {
        host_line(out, "h1").is_some_and(|l| l.contains(": gone"))
    });
    eprintln!(
        "host h1 shown gone {:.1} s after it was killed",
        killed.elapsed().as_secs_f32()
    );
    let version_gone = after(&gone, "weights v").expect("the learner's weights version");
    wait_for_status(&run, "the learner going on without host h1", |out| {
        after(out, "weights v").is_some_and(|v| v > version_gone + 2)
            && out
                .lines()
                .any(|l| l.starts_with("  transitions/s per actor: actor0 "))
    });
    assert!(
        left_running(&remote).is_empty(),
        "{}",
        left_running(&remote)
    );

    // 3. It comes back and gets the latest weights at once: with the
    //    learner paused, nothing new is published, so what it gets is the
    //    learner's end republishing the latest for it (the learner writes
    //    weights.version just before each publication).
    let learner = format!("learner-proc --run {run} ");
    signal("-STOP", &learner);
    let before: u64 = read(&d.join("weights.version")).trim().parse().unwrap();
    let _ = std::fs::remove_file(rd.join("bridge.log"));
    let host = join(&endpoint, &run, &runs, &dir.join("h1"));
    let first = wait_for(
        "host h1's first weights after it came back, the learner paused",
        || after(&read(&rd.join("bridge.log")), "first weights v"),
        || read(&rd.join("bridge.log")),
    );
    assert!(
        first + 1 >= before && first <= before,
        "v{first} when the learner had published v{before}"
    );
    signal("-CONT", &learner);
    let up = wait_for_status(&run, "host h1 up again", |out| {
        host_line(out, "h1").is_some_and(|l| l.contains(": up, 1 actor(s)"))
    });
    let sent_before = figure(host_line(&up, "h1").unwrap(), " transitions").unwrap();

    // 4. The network drops (the learner's end stops answering): the
    //    remote actor goes on, its bridge drops and counts what it cannot
    //    deliver, and delivers again when the network is back.
    let serve = format!("bridge-proc serve --run {run} ");
    signal("-STOP", &serve);
    wait_for(
        "host h1 seeing no learner",
        || {
            read(&rd.join("bridge.log"))
                .contains("(no learner reachable)")
                .then_some(())
        },
        || read(&rd.join("bridge.log")),
    );
    signal("-CONT", &serve);
    wait_for_status(
        &run,
        "host h1 delivering again, with its drops counted",
        |out| {
            host_line(out, "h1").is_some_and(|l| {
                l.contains(": up")
                    && figure(l, " dropped there").is_some_and(|n| n > 0)
                    && figure(l, " transitions").is_some_and(|n| n > sent_before)
            })
        },
    );

    // 5. The learner's end is killed: the graph starts it again (on the
    //    same port, with the same certificate authority and hosts), the
    //    host reconnects by itself and delivers again.
    let up = wait_for_status(&run, "host h1 up before the bridge is killed", |out| {
        host_line(out, "h1").is_some_and(|l| l.contains(": up"))
    });
    let sent_before = figure(host_line(&up, "h1").unwrap(), " transitions").unwrap();
    signal("-KILL", &serve);
    graph.wait_for_stderr("bridge stopped (signal: 9");
    wait_for_status(&run, "host h1 delivering to the new bridge", |out| {
        host_line(out, "h1").is_some_and(|l| {
            l.contains(": up") && figure(l, " transitions").is_some_and(|n| n > sent_before)
        })
    });

    // 6. It stops and comes back from a fresh folder: its episode
    //    numbers start from 0 again, and its reports are taken (they
    //    were refused as going back, "episode 0 after episode 25").
    host.signal("-INT");
    let (status, _, err) = host.finish();
    assert!(status.success(), "{err}");
    let out = wait_for_status(&run, "host h1 gone before it comes back", |out| {
        host_line(out, "h1").is_some_and(|l| l.contains(": gone"))
    });
    let line = host_line(&out, "h1").unwrap();
    let (episodes, refused) = (
        figure(line, " episodes").unwrap(),
        figure(line, " messages refused here").unwrap(),
    );
    let fresh = dir.join("fresh-runs");
    let host = join_into(&endpoint, &run, &runs, &fresh, &dir.join("h1"));
    let out = wait_for_status(
        &run,
        "host h1's episodes from a fresh folder taken",
        |out| {
            host_line(out, "h1").is_some_and(|l| {
                l.contains(": up") && figure(l, " episodes").is_some_and(|n| n > episodes)
            })
        },
    );
    let line = host_line(&out, "h1").unwrap();
    assert_eq!(
        figure(line, " messages refused here"),
        Some(refused),
        "{line}"
    );
    host.signal("-INT");
    let (status, _, err) = host.finish();
    assert!(status.success(), "{err}");
    graph.signal("-INT");
    let (status, _, err) = graph.finish();
    assert!(status.success(), "{err}");
    assert!(left_running(&run).is_empty(), "{}", left_running(&run));
    assert!(
        left_running(&remote).is_empty(),
        "{}",
        left_running(&remote)
    );
}

/// `launch hosts-bench` prints the three runs' figures and their ratios, and
/// leaves nothing running.
#[test]
fn the_hosts_benchmark_prints_its_figures() {
    // Waited for within the deadline: a bench that hangs fails the test.
    let (status, out, err) = Spawned::start("launch", &["hosts-bench", "--seconds", "8"]).finish();
    assert!(status.success(), "{out}{err}");
    let figure = |prefix: &str, key: &str| e2e_tests::printed(&out, prefix, key);
    let (local, bridged, tls) = (
        figure("local ", "transitions_per_s"),
        figure("bridge ", "transitions_per_s"),
        figure("tls ", "transitions_per_s"),
    );
    assert!(local > 0.0 && bridged > 0.0 && tls > 0.0, "{out}");
    for run in ["local ", "bridge ", "tls "] {
        let (median, p99) = (figure(run, "median"), figure(run, "p99"));
        assert!(0.0 < median && median <= p99, "{out}");
        assert!(figure(run, "publications") > 0.0, "{out}");
    }
    let ratio = figure("bridge_of_local", "bridge_of_local");
    assert!(
        (ratio - bridged / local).abs() <= 0.006 + 0.01 * ratio,
        "{out}"
    );
    let ratio = figure("tls_of_tcp", "tls_of_tcp");
    assert!(
        (ratio - tls / bridged).abs() <= 0.006 + 0.01 * ratio,
        "{out}"
    );
    let ps = std::process::Command::new("pgrep")
        .args(["-fa", "--", "--run hostsbench"])
        .output()
        .unwrap();
    let left = e2e_tests::text(&ps.stdout);
    assert!(left.trim().is_empty(), "left running: {left}");
}

/// A host that holds credentials of the run and lies: it sends as
/// another host, puts weights of the largest version and answers the
/// settings query (zenoh's access control refuses all three), sends 3,300 forged "goal" reports without a
/// transition behind them, batches with NaN and with a reward of 3e38,
/// and a batch longer than any actor sends. The run goes on;
/// the launcher counts no more forged episodes than one batch's
/// allowance, and each refusal is counted (the reports by the learner's
/// end per host, refused or dropped from the liar's full queue; the
/// batches by the learner).
#[test]
fn a_lying_host_is_refused_counted_and_the_run_goes_on() {
    use bridge_proc::keys;
    use common::graph::{EpisodeReport, GRAPH_VERSION, MAX_BATCH, TransitionHeader};
    use zenoh::Wait;
    let dir = scratch("liar");
    let run = format!("e2e-liar-{}", std::process::id());
    let endpoint = format!("tls/127.0.0.1:{}", free_port());
    let graph = start_graph(
        &dir,
        &run,
        "1",
        "100000000",
        &["--listen", &endpoint, "--hosts", "liar,h2"],
    );
    let d = dir.join("runs").join(&run);
    let path = |h| bridge_proc::session::credentials_path(&d, h);
    wait_for(
        "the hosts' credentials",
        || path("h2").is_file().then_some(()),
        || graph.stderr(),
    );
    let cred = bridge_proc::session::Credentials::read(&path("liar")).unwrap();
    let z = bridge_proc::session::connect(&endpoint, &cred, e2e_tests::deadline()).unwrap();
    let _token = z
        .liveliness()
        .declare_token(keys::host(&run, "liar"))
        .wait()
        .unwrap();
    wait_for_status(&run, "host liar listed", |out| {
        host_line(out, "liar").is_some_and(|l| l.contains(": up"))
    });
    let put = |what: &str, bytes: Vec<u8>| {
        z.put(keys::from_host(&run, "liar", what), bytes)
            .wait()
            .unwrap()
    };
    // An honest host's view (h2's): the weights it hears and the
    // settings it is answered.
    let h2 = bridge_proc::session::Credentials::read(&path("h2")).unwrap();
    let honest = bridge_proc::session::connect(&endpoint, &h2, e2e_tests::deadline()).unwrap();
    // The liar sends as h2 (its token, an episode, a batch): zenoh's
    // access control refuses each, so h2 is never listed.
    let _stolen = z
        .liveliness()
        .declare_token(keys::host(&run, "h2"))
        .wait()
        .unwrap();
    let as_h2 = EpisodeReport {
        version: GRAPH_VERSION,
        actor: 0,
        episode: 0,
        outcome: common::graph::Outcome::Goal.code(),
        steps: 1,
        return_: 1.0,
        epsilon: 0.0,
        weights_version: 1,
    };
    for _ in 0..10 {
        z.put(
            keys::from_host(&run, "h2", "episodes"),
            bridge_proc::wire::encode_episode(&as_h2),
        )
        .wait()
        .unwrap();
    }
    let weights = honest
        .declare_subscriber(keys::weights(&run))
        .wait()
        .unwrap();
    // The liar answers settings queries (complete, so it would be asked
    // first) and puts weights of the largest version.
    let _answers = z
        .declare_queryable(keys::config(&run))
        .complete(true)
        .callback(|q| {
            let _ = q.reply(q.key_expr().clone(), "graph = \"LIAR\"").wait();
        })
        .wait()
        .unwrap();
    let bogus = common::graph::WeightsHeader {
        version: GRAPH_VERSION,
        weights_version: u64::MAX,
        updates: 0,
        published_ns: 0,
    };
    let real = std::cell::Cell::new(0);
    wait_for(
        "20 weights publications while the liar puts its own",
        || {
            z.put(
                keys::weights(&run),
                bridge_proc::wire::encode_weights(&bogus, b"LIAR"),
            )
            .wait()
            .unwrap();
            while let Ok(Some(s)) = weights.try_recv() {
                let bytes = s.payload().to_bytes();
                let (h, _) = bridge_proc::wire::decode_weights(&bytes).unwrap();
                assert_ne!(
                    h.weights_version,
                    u64::MAX,
                    "the liar's weights got through"
                );
                real.set(real.get() + 1);
            }
            (real.get() >= 20).then_some(())
        },
        || format!("{} so far", real.get()),
    );
    let replies = honest.get(keys::config(&run)).wait().unwrap();
    let mut answers = Vec::new();
    while let Ok(r) = replies.recv() {
        if let Ok(s) = r.result() {
            answers.push(String::from_utf8_lossy(&s.payload().to_bytes()).into_owned());
        }
    }
    assert!(!answers.is_empty(), "no settings came");
    assert!(answers.iter().all(|a| !a.contains("LIAR")), "{answers:?}");
    for i in 0..3300u64 {
        let e = EpisodeReport {
            version: GRAPH_VERSION,
            actor: (i % 8) as u32,
            episode: i,
            outcome: common::graph::Outcome::Goal.code(),
            steps: 1,
            return_: 10.0,
            epsilon: 0.0,
            weights_version: 1,
        };
        put("episodes", bridge_proc::wire::encode_episode(&e));
    }
    // Every report is accounted for: counted as an episode (at most one
    // batch's allowance), refused, or dropped because the liar's queue
    // was full (a flood beyond its share of the learner's end) or it was
    // over its rate.
    let accounted = |l: &str| {
        [
            " episodes",
            " messages refused here",
            " dropped here",
            " over its rate",
        ]
        .iter()
        .map(|k| figure(l, k).unwrap_or(0))
        .sum::<u64>()
    };
    let out = wait_for_status(
        &run,
        "each of the liar's 3,300 reports accounted for",
        |out| host_line(out, "liar").is_some_and(|l| accounted(l) >= 3300),
    );
    let line = host_line(&out, "liar").unwrap();
    assert_eq!(accounted(line), 3300, "{line}");
    // One-step goals, where the run's world needs far more: none counts
    // (once, a batch's allowance of them did).
    assert_eq!(figure(line, " episodes"), Some(0), "{line}");
    let refused_reports = figure(line, " messages refused here").unwrap();
    // Batches of the default observation (41 floats).
    let (obs_dim, count) = (41usize, 4u32);
    let stride = common::graph::stride(obs_dim);
    let header = TransitionHeader {
        version: GRAPH_VERSION,
        actor: 0,
        count,
        obs_dim: obs_dim as u32,
    };
    let sound = vec![0.5f32; count as usize * stride];
    for (at, poison) in [(3, f32::NAN), (obs_dim + 2, 3.0e38)] {
        let mut bad = sound.clone();
        bad[at] = poison;
        put(
            "transitions",
            bridge_proc::wire::encode_transitions(0, &header, &bad),
        );
    }
    let long = TransitionHeader {
        count: MAX_BATCH as u32 + 1,
        ..header
    };
    let data = vec![0.5f32; long.count as usize * stride];
    put(
        "transitions",
        bridge_proc::wire::encode_transitions(0, &long, &data),
    );
    // All three refused here, before they are credited: the bridge runs
    // the learner's own bounds check (the NaN and 3e38 batches were once
    // passed on and bought credit, and only the learner dropped them).
    let out = wait_for_status(&run, "the liar's batches refused", |out| {
        host_line(out, "liar")
            .and_then(|l| figure(l, " messages refused here"))
            .is_some_and(|n| n >= refused_reports + 3)
    });
    let line = host_line(&out, "liar").unwrap();
    // A message far beyond the largest a host sends (8 MiB) is refused
    // by zenoh itself: it never reaches the bridge (which would count
    // it), and the session goes on (the short one after it is counted).
    // Both are sent blocking: a put that finds the liar's own queue full
    // (encrypting 8 MiB on a busy machine) would otherwise be dropped
    // before it left.
    let before = figure(line, " messages refused here").unwrap();
    for bytes in [vec![0u8; 8 << 20], vec![1, 2, 3]] {
        z.put(keys::from_host(&run, "liar", "transitions"), bytes)
            .congestion_control(zenoh::qos::CongestionControl::Block)
            .wait()
            .unwrap();
    }
    let out = wait_for_status(
        &run,
        "the short message after the huge one refused",
        |out| {
            host_line(out, "liar")
                .and_then(|l| figure(l, " messages refused here"))
                .is_some_and(|n| n > before)
        },
    );
    let line = host_line(&out, "liar").unwrap();
    assert_eq!(
        figure(line, " messages refused here"),
        Some(before + 1),
        "{line}"
    );
    // The run goes on: its own actor still feeds the learner. Nothing
    // the liar sent as h2 reached the bridge.
    let out = wait_for_status(&run, "the learner still training", |out| {
        out.lines()
            .find(|l| l.contains("learner: "))
            .and_then(|l| figure(l, " updates"))
            .is_some_and(|n| n > 0)
    });
    assert!(
        host_line(&out, "h2").is_none(),
        "the liar sent as h2:\n{out}"
    );
    // Stopped and waited for, so that nothing writes into the test's
    // folder once it is removed.
    graph.signal("-INT");
    let (status, _, err) = graph.finish();
    assert!(status.success(), "{err}");
}

/// Each host is held to its rate at the learner's end (`--host-rate 1`:
/// 1 MiB/s, a burst of 16 MiB). One host floods 2,000 sound batches of
/// 64 transitions (44 MiB) as fast as its link takes them while another
/// sends a small batch every 20 ms. What the flood got in is at most
/// its burst and its rate over the time it took, each of its batches is
/// counted (in, over its rate, or dropped at its full queue), and the
/// other host loses nothing.
#[test]
fn a_flooding_host_is_held_to_its_rate_and_another_loses_nothing() {
    use bridge_proc::keys;
    use common::graph::{GRAPH_VERSION, MAX_BATCH, TransitionHeader};
    use zenoh::Wait;
    let dir = scratch("rate");
    let run = format!("e2e-rate-{}", std::process::id());
    let endpoint = format!("tls/127.0.0.1:{}", free_port());
    let graph = start_graph(
        &dir,
        &run,
        "1",
        "100000000",
        &[
            "--listen",
            &endpoint,
            "--hosts",
            "flood,honest",
            "--host-rate",
            "1",
        ],
    );
    let d = dir.join("runs").join(&run);
    let path = |h: &str| bridge_proc::session::credentials_path(&d, h);
    wait_for(
        "the hosts' credentials",
        || path("honest").is_file().then_some(()),
        || graph.stderr(),
    );
    let session = |h: &str| {
        let cred = bridge_proc::session::Credentials::read(&path(h)).unwrap();
        let z = bridge_proc::session::connect(&endpoint, &cred, e2e_tests::deadline()).unwrap();
        let token = z
            .liveliness()
            .declare_token(keys::host(&run, h))
            .wait()
            .unwrap();
        (z, token)
    };
    let (flood, _flood_token) = session("flood");
    let (honest, _honest_token) = session("honest");
    wait_for_status(&run, "both hosts listed", |out| {
        ["flood", "honest"]
            .iter()
            .all(|h| host_line(out, h).is_some_and(|l| l.contains(": up")))
    });
    // Sound batches of the default observation (41 floats); sent
    // blocking, so that none is dropped before it leaves.
    let obs_dim = 41usize;
    let batch = |count: u32, seq: u64| {
        let header = TransitionHeader {
            version: GRAPH_VERSION,
            actor: 0,
            count,
            obs_dim: obs_dim as u32,
        };
        let data = vec![0.5f32; count as usize * common::graph::stride(obs_dim)];
        bridge_proc::wire::encode_transitions(seq, &header, &data)
    };
    let put = |z: &zenoh::Session, host: &str, bytes: Vec<u8>| {
        z.put(keys::from_host(&run, host, "transitions"), bytes)
            .congestion_control(zenoh::qos::CongestionControl::Block)
            .wait()
            .unwrap()
    };
    let (floods, small) = (2000u64, 100u64);
    let big = batch(MAX_BATCH as u32, 0);
    let started = std::time::Instant::now();
    std::thread::scope(|s| {
        s.spawn(|| {
            for k in 0..small {
                put(&honest, "honest", batch(4, 4 * k));
                // The honest host's pace, not a synchronisation.
                std::thread::sleep(Duration::from_millis(20));
            }
        });
        for k in 0..floods {
            put(
                &flood,
                "flood",
                batch(MAX_BATCH as u32, k * MAX_BATCH as u64),
            );
        }
    });
    let counted = |l: &str| {
        figure(l, " transitions").unwrap_or(0) / MAX_BATCH as u64
            + [" messages refused here", " dropped here", " over its rate"]
                .iter()
                .map(|k| figure(l, k).unwrap_or(0))
                .sum::<u64>()
    };
    let out = wait_for_status(&run, "every batch of both hosts counted", |out| {
        host_line(out, "flood").is_some_and(|l| counted(l) >= floods)
            && host_line(out, "honest")
                .and_then(|l| figure(l, " transitions"))
                .is_some_and(|n| n >= 4 * small)
    });
    let took = started.elapsed().as_secs_f64();
    let line = host_line(&out, "flood").unwrap();
    assert_eq!(counted(line), floods, "{line}");
    let got = figure(line, " transitions").unwrap() / MAX_BATCH as u64;
    let rate = bridge_proc::inbox::Rate::mib_per_s(1.0);
    let allowed = (rate.burst + rate.bytes_per_s * took) / big.len() as f64;
    assert!(
        got as f64 <= allowed,
        "{got} batches in {took:.1} s, more than {allowed:.0}: {line}"
    );
    assert!(figure(line, " over its rate").unwrap() > 0, "{line}");
    assert_eq!(figure(line, " messages refused here"), Some(0), "{line}");
    let line = host_line(&out, "honest").unwrap();
    assert_eq!(figure(line, " transitions"), Some(4 * small), "{line}");
    for k in [" dropped here", " over its rate", " never arrived"] {
        assert_eq!(figure(line, k), Some(0), "{k}: {line}");
    }
    graph.signal("-INT");
    let (status, _, err) = graph.finish();
    assert!(status.success(), "{err}");
}

/// Two hosts apart as two machines are: the learner's graph in one
/// network namespace, the joining host in another, a veth pair between
/// them and nothing else (`e2e_tests::netns`). The link has 50 ms of
/// delay and 5% loss (`tc netem` where the kernel has it, the relay's
/// model of a lossy TCP link elsewhere), then is cut for 10 s. Training
/// goes on throughout, the host reconnects by itself, and once its
/// actors pause, every transition it sent is either at the learner or
/// counted as never arrived, and what it could not send is counted
/// there.
#[test]
fn a_host_across_a_lossy_link_and_a_partition_reconnects_and_every_loss_is_counted() {
    const SKIP: &str = "TD3DWA_SKIP_ROOT_TESTS";
    if let Some(why) = e2e_tests::netns::unavailable() {
        if std::env::var(SKIP).is_ok_and(|v| v == "1") {
            eprintln!("SKIPPED: {SKIP}=1 skips the network-namespace test ({why})");
            return;
        }
        panic!(
            "cannot make network namespaces for the partition test ({why}); run as root with iproute2, or set {SKIP}=1"
        );
    }
    let ns = e2e_tests::netns::Netns::make("hosts").unwrap();
    let dir = scratch("hosts-netns");
    let run = format!("e2e-netns-{}", std::process::id());
    let runs = dir.join("runs");
    let d = runs.join(&run);
    // The namespaces are new: their ports are all free.
    let learner_at = std::net::SocketAddr::from((ns.addr_a(), 7447));
    let relay_at = std::net::SocketAddr::from((ns.addr_a(), 7448));
    let cfg = e2e_tests::small_config(&dir);
    let mut train = ns.command(&ns.a, "launch");
    train.args(["train", "--actors", "1", "--episodes", "100000000"]);
    train.arg("--config").arg(&cfg).arg("--runs").arg(&runs);
    train.args([
        "--run",
        &run,
        "--listen",
        &learner_at.to_string(),
        "--hosts",
        "h1",
    ]);
    let graph = Spawned::spawn(train);
    wait_for(
        "the hosts' credentials",
        || h1_credentials(&d).is_file().then_some(()),
        || graph.stderr(),
    );
    let relay = e2e_tests::netns::Relay::start(&ns.a, relay_at, learner_at).unwrap();
    let netem = ns.netem(50, 5);
    if !netem {
        relay.faults.set(50, 0.05);
    }
    eprintln!(
        "50 ms and 5% loss from {}",
        if netem { "tc netem" } else { "the relay" }
    );

    // The host, in the other namespace, dials the learner's address
    // across the pair (through the relay), over mutual TLS.
    let remote = format!("{run}-h1");
    let home = dir.join("h1");
    let xdg = dir.join("x");
    std::fs::create_dir_all(&home).unwrap();
    std::fs::create_dir_all(&xdg).unwrap();
    let mut join = ns.command(&ns.b, "launch");
    join.current_dir(&home).env("XDG_RUNTIME_DIR", &xdg);
    join.args([
        "join",
        &relay_at.to_string(),
        "--run",
        &run,
        "--actors",
        "1",
    ]);
    join.arg("--credentials").arg(h1_credentials(&d));
    join.arg("--runs").arg(&runs);
    let host = Spawned::spawn(join);

    // 1. Over the lossy link: transitions and episodes come, and weights
    //    go, more than once.
    let first = wait_for_status(&run, "host h1 feeding across the lossy link", |out| {
        host_line(out, "h1").is_some_and(|l| {
            l.contains(": up, 1 actor(s)")
                && figure(l, " transitions").is_some_and(|n| n > 0)
                && figure(l, " episodes").is_some_and(|n| n > 0)
                && after(l, "weights v").is_some_and(|v| v > 0)
        })
    });
    let v1 = after(host_line(&first, "h1").unwrap(), "weights v").unwrap();
    let lossy = wait_for_status(&run, "host h1 taking newer weights across it", |out| {
        host_line(out, "h1").is_some_and(|l| after(l, "weights v").is_some_and(|v| v >= v1 + 2))
    });
    if !netem {
        assert!(
            relay.faults.lost.load(std::sync::atomic::Ordering::Relaxed) > 0,
            "the relay lost no segment"
        );
    }
    let sent_before = figure(host_line(&lossy, "h1").unwrap(), " transitions").unwrap();

    // 2. The link is cut for 10 s: the learner's end shows the host gone
    //    (silent for `bridge_proc::join::SILENCE`; zenoh's lease cannot
    //    end a TLS link whose writer is stuck), and the learner trains on
    //    with its own actor meanwhile.
    let cut = std::time::Instant::now();
    ns.set_link(false).unwrap();
    let gone = wait_for_status(&run, "host h1 shown gone during the partition", |out| {
        host_line(out, "h1").is_some_and(|l| l.contains(": gone"))
    });
    let learner_version = |out: &str| {
        out.lines()
            .find(|l| l.contains("learner: "))
            .and_then(|l| after(l, "weights v"))
    };
    let during = learner_version(&gone).expect("the learner's weights version");
    wait_for_status(
        &run,
        "the learner training on during the partition",
        |out| learner_version(out).is_some_and(|v| v > during + 2),
    );
    // The partition's length is the fault itself, not a wait for
    // something: 10 s in all.
    std::thread::sleep(Duration::from_secs(10).saturating_sub(cut.elapsed()));
    let held = cut.elapsed();
    ns.set_link(true).unwrap();
    relay.faults.set(0, 0.0);

    // 3. The host reconnects by itself: it delivers again and takes the
    //    weights the learner published meanwhile.
    let back = wait_for_status(&run, "host h1 back and delivering", |out| {
        host_line(out, "h1").is_some_and(|l| {
            l.contains(": up")
                && figure(l, " transitions").is_some_and(|n| n > sent_before)
                && after(l, "weights v").is_some_and(|v| v > during)
        })
    });
    eprintln!(
        "the link was cut for {:.1} s; then: {}",
        held.as_secs_f32(),
        host_line(&back, "h1").unwrap()
    );

    // 4. Its actors paused, every transition its bridge sent is at the
    //    learner or counted as never arrived, and it counted what it
    //    could not send while the learner was out of reach.
    signal("-STOP", &format!("planner-proc --run {remote} "));
    let settled = wait_for_status(&run, "host h1's accounts closing", |out| {
        host_line(out, "h1").is_some_and(|l| {
            let (Some(sent), Some(got), Some(lost)) = (
                figure(l, " sent"),
                figure(l, " transitions"),
                figure(l, " never arrived"),
            ) else {
                return false;
            };
            sent == got + lost
        })
    });
    let line = host_line(&settled, "h1").unwrap();
    eprintln!("at the close: {line}");
    assert!(
        figure(line, " dropped there").is_some_and(|n| n > 0),
        "nothing counted as dropped during a 10-s partition: {line}"
    );
    // Not checked: refusals. An episode report whose transitions were
    // lost on the way is refused (they no longer cover it:
    // `bridge_proc::ledger`) and counted, so an honest host may earn some
    // here.
    signal("-CONT", &format!("planner-proc --run {remote} "));

    // 5. Both ends asked to stop with the link cut again: each stops (its
    //    bridge gives zenoh a few seconds to close a link stuck on the
    //    dead peer, then goes without it: `session::close_within`).
    wait_for_status(&run, "host h1 feeding again before the last cut", |out| {
        host_line(out, "h1").is_some_and(|l| {
            l.contains(": up") && figure(l, " transitions").is_some_and(|n| n > sent_before)
        })
    });
    ns.set_link(false).unwrap();
    host.signal("-INT");
    graph.signal("-INT");
    let (status, _, err) = host.finish();
    assert!(status.success(), "{err}");
    let (status, _, err) = graph.finish();
    assert!(status.success(), "{err}");
    assert!(left_running(&run).is_empty(), "{}", left_running(&run));
    assert!(
        left_running(&remote).is_empty(),
        "{}",
        left_running(&remote)
    );
}
