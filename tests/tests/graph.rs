//! The process graph, run as a user runs it: `launch train --actors N`
//! starts `sim-proc`, `learner-proc` and N `planner-proc` actors over
//! iceoryx2.

use e2e_tests::{
    Spawned, launch, left_running, read, scratch, signal, start_graph, text, wait_for,
    wait_for_status,
};
use std::path::Path;

/// The weights versions an actor's log reports on stopping.
fn final_weights_version(log: &str) -> u64 {
    let tail = log
        .lines()
        .find(|l| l.contains(": stopped") || l.contains(" stopped after"))
        .unwrap_or_else(|| panic!("no stop line in {log}"));
    let at = tail.find("weights version ").expect("a version") + "weights version ".len();
    tail[at..]
        .split(|c: char| !c.is_ascii_digit())
        .next()
        .unwrap()
        .parse()
        .unwrap()
}

#[test]
fn a_training_graph_advances_the_weights_and_its_actors_load_them() {
    let dir = scratch("graph");
    // On a mixture of two scenarios.
    let small = std::fs::read_to_string(e2e_tests::small_config(&dir)).unwrap();
    let cfg = dir.join("mixture.toml");
    std::fs::write(
        &cfg,
        format!(
            "{small}[[scenario]]\nname = \"room-10x15\"\n[[scenario]]\nname = \"room-10x15-actors\"\n"
        ),
    )
    .unwrap();
    let run = format!("e2e-graph-{}", std::process::id());
    let runs = dir.join("runs");
    let o = launch(&[
        "train",
        "--actors",
        "2",
        "--episodes",
        "60",
        "--config",
        cfg.to_str().unwrap(),
        "--runs",
        runs.to_str().unwrap(),
        "--run",
        &run,
        "--record-every",
        "10",
        "--eval-every",
        "50",
        "--eval-seeds",
        "8000..8002",
    ]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let err = text(&o.stderr);
    assert!(err.contains("60/60 episodes"), "{err}");
    // The launcher scored the learner's weights on the held-out seeds
    // (`launch train`'s own test checks the rule): each score is a row
    // and a line, the best policy is policy.bin, the learner's last
    // policy-last.bin.
    let d = runs.join(&run);
    let eval = std::fs::read_to_string(d.join("eval.csv")).unwrap();
    let mut lines = eval.lines();
    assert_eq!(
        lines.next(),
        Some("episode,updates,episodes,goals,collisions,score")
    );
    let scores: Vec<Vec<String>> = lines
        .map(|l| l.split(',').map(String::from).collect())
        .collect();
    assert!(!scores.is_empty(), "no held-out score: {err}");
    for r in &scores {
        assert_eq!(r[2], "2", "{r:?}");
        assert!(r[1].parse::<u64>().unwrap() >= 50, "{r:?}");
    }
    assert_eq!(
        err.matches("held out at update").count(),
        scores.len(),
        "{err}"
    );
    assert!(d.join("policy-last.bin").is_file() && d.join("policy.bin").is_file());
    assert!(
        std::fs::read_to_string(d.join("plot.svg"))
            .unwrap()
            .contains("held-out"),
        "no held-out scores on the plot"
    );
    // The same run again is refused without --resume.
    let again = launch(&[
        "train",
        "--actors",
        "2",
        "--episodes",
        "2",
        "--runs",
        runs.to_str().unwrap(),
        "--run",
        &run,
    ]);
    assert!(!again.status.success());
    assert!(
        text(&again.stderr).contains("--resume"),
        "{}",
        text(&again.stderr)
    );
    // The graph's log: one row per episode, as the one-process trainer's.
    let log = std::fs::read_to_string(runs.join(&run).join("log.csv")).unwrap();
    assert!(log.starts_with(
        "episode,steps,return,outcome,epsilon,critic_loss,actor_loss,updates,updates_per_s\n"
    ));
    assert!(log.lines().count() > 60, "{log}");
    // Each actor recorded its 1st, 11th, ... episode.
    let recs: Vec<_> = std::fs::read_dir(runs.join(&run).join("recordings"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    for actor in 0..2 {
        let first = runs
            .join(&run)
            .join(format!("recordings/actor{actor}-episode000000-td3.mcap"));
        assert!(recs.contains(&first), "{recs:?}");
    }
    for p in &recs {
        let r = planner_proc::record::Recording::from_mcap(&std::fs::read(p).unwrap()).unwrap();
        assert_eq!(
            (r.info.mode.as_str(), r.info.planner.as_str()),
            ("train", "td3")
        );
        assert!(!r.info.all_pedestrians);
        assert_eq!(r.steps.len() as u32, r.result.steps + 1, "{}", p.display());
        assert!(["goal", "collision", "timeout"].contains(&r.result.outcome.as_str()));
    }
    let sim = std::fs::read_to_string(d.join("sim.log")).unwrap();
    assert!(
        sim.contains("mixture of room-10x15 (1), room-10x15-actors (1)"),
        "{sim}"
    );
    let learner = std::fs::read_to_string(d.join("learner.log")).unwrap();
    assert!(learner.contains("stopped at"), "{learner}");
    let published = final_weights_version(&learner);
    assert!(published > 1, "{learner}");
    // The actors computed every transition's priority with the critic
    // sent along with the weights (they act only once weights came).
    let line = learner.lines().find(|l| l.contains("stopped at")).unwrap();
    let number_before = |marker: &str| -> u64 {
        let head = &line[..line.find(marker).unwrap_or_else(|| panic!("{line}"))];
        head.split_whitespace()
            .last()
            .unwrap()
            .trim_start_matches('(')
            .parse()
            .unwrap()
    };
    let (all, with) = (
        number_before(" transitions"),
        number_before(" with the actor's priority"),
    );
    assert!(all > 0 && with == all, "{line}");
    // The learner's bounds on transitions refused none of its actors'.
    assert!(line.contains(", 0 batches dropped"), "{line}");
    for i in 0..2 {
        let log = std::fs::read_to_string(d.join(format!("actor{i}.log"))).unwrap();
        let loaded = final_weights_version(&log);
        assert!(loaded > 1 && loaded <= published, "actor {i}: {log}");
    }
    // The learner's checkpoint and policy were written on stop, and the
    // policy drives the learned planners.
    assert!(
        std::fs::read(d.join("learner.bin"))
            .unwrap()
            .starts_with(b"td3-dwa learner 1\n")
    );
    let o = launch(&[
        "bench",
        "--scenario",
        "room-10x15",
        "--episodes",
        "1",
        "--planners",
        "td3-dwa",
        "--weights",
        d.to_str().unwrap(),
        "--json",
        dir.join("b.json").to_str().unwrap(),
        "--csv",
        dir.join("b.csv").to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    // No process of the run is left.
    let ps = std::process::Command::new("pgrep")
        .args(["-f", &format!("--run {run}")])
        .output()
        .unwrap();
    assert!(
        text(&ps.stdout).trim().is_empty(),
        "left running: {}",
        text(&ps.stdout)
    );
}

/// Waits until `file` holds `needle` `times` times.
fn wait_for_log(file: &Path, needle: &str, times: usize) {
    wait_for(
        &format!("{times} x {needle:?} in {}", file.display()),
        || (read(file).matches(needle).count() >= times).then_some(()),
        || read(file),
    );
}

/// The weights version in the `n`-th (from 1) start line of a learner log.
fn published_at_start(log: &str, n: usize) -> Option<u64> {
    let line = log
        .lines()
        .filter(|l| l.contains("(published weights version "))
        .nth(n - 1)?;
    let at = line.find("(published weights version ")? + "(published weights version ".len();
    line[at..].trim_end_matches(')').parse().ok()
}

/// The learner's weights version in `launch status` output.
fn status_weights_version(out: &str) -> Option<u64> {
    let at = out.find("weights v")? + "weights v".len();
    out[at..]
        .split(|c: char| !c.is_ascii_digit())
        .next()?
        .parse()
        .ok()
}

/// The episode each slot runs, from the simulator's slot book.
fn book_episodes(book: &Path) -> Vec<(usize, u64)> {
    let text = read(book);
    let b = sim_proc::book::Book::from_toml(&text)
        .unwrap_or_else(|e| panic!("{}: {e}: {text}", book.display()));
    b.open()
        .map(|(i, e)| (i, e.episode.expect("open")))
        .collect()
}

/// Kills the run's simulator (paused first, so that its slot book can be
/// read), waits until the launcher has started it again and every slot
/// of the book has ended an episode under the new simulator, past those
/// it ran at the kill, and returns the book at the kill. `damage`: the
/// book is damaged while the simulator is down (the launcher paused
/// meanwhile), so the new one cannot trust it and starts the slots whose
/// actors remain far ahead.
fn kill_the_simulator(graph: &Spawned, run: &str, d: &Path, damage: bool) -> Vec<(usize, u64)> {
    let sim = format!("sim-proc --run {run} ");
    let book = d.join("sim-slots.toml");
    let log = d.join("sim.log");
    let starts = read(&log).matches(" serving ").count();
    signal("-STOP", &sim);
    let before = book_episodes(&book);
    if damage {
        graph.signal("-STOP");
    }
    signal("-KILL", &sim);
    if damage {
        std::fs::write(&book, "not a book").unwrap();
        graph.signal("-CONT");
    }
    graph.wait_for_stderr("sim-proc stopped");
    wait_for_log(&log, " serving ", starts + 1);
    let said = if damage {
        "set aside"
    } else {
        "going on from its slot book"
    };
    assert!(read(&log).contains(said), "{}", read(&log));
    // What the new simulator opened each slot at (or later): the book is
    // written before a slot's first observation goes out.
    let opened = book_episodes(&book);
    for &(i, e) in &before {
        let o = opened.iter().find(|&&(j, _)| j == i).map(|&(_, o)| o);
        assert!(o.is_some_and(|o| o > e), "slot {i} at {o:?} after {e}");
    }
    wait_for(
        "every slot an episode past the restart",
        || {
            let now = book_episodes(&book);
            let past = opened
                .iter()
                .all(|&(i, o)| now.iter().any(|&(j, f)| j == i && f > o));
            past.then_some(())
        },
        || format!("{}\n{}", read(&book), read(&log)),
    );
    before
}

/// Whether `launch status` output shows transitions coming from each of
/// `actors`.
fn feeding(out: &str, actors: &[&str]) -> bool {
    out.lines()
        .find(|l| l.contains("transitions/s per actor: "))
        .is_some_and(|l| actors.iter().all(|a| l.contains(&format!("{a} "))))
}

#[test]
fn a_killed_actor_or_learner_is_started_again_and_the_rest_go_on() {
    let dir = scratch("graph-kill");
    let run = format!("e2e-kill-{}", std::process::id());
    let graph = start_graph(&dir, &run, "2", "100000000", &["--keep-replay"]);
    let d = dir.join("runs").join(&run);

    // Actor 0, once it drives its slot, is killed and started again.
    wait_for_log(&d.join("actor0.log"), "planner-proc: actor 0 on slot 0", 1);
    signal("-KILL", &format!("planner-proc --run {run} .*--slot 0 "));
    graph.wait_for_stderr("actor 0 stopped");
    wait_for_log(&d.join("actor0.log"), "planner-proc: actor 0 on slot 0", 2);

    // The learner, once it has a checkpoint, is killed and resumes from
    // it, with its replay memory, publishing above every version it
    // published before.
    wait_for(
        "the learner's first checkpoint",
        || d.join("learner.bin").is_file().then_some(()),
        || read(&d.join("learner.log")),
    );
    // Paused first, so that the version it last published can be read
    // (it writes the file before each publication).
    let learner = format!("learner-proc --run {run} ");
    signal("-STOP", &learner);
    let before: u64 = read(&d.join("weights.version")).trim().parse().unwrap();
    signal("-KILL", &learner);
    graph.wait_for_stderr("learner-proc stopped");
    wait_for_log(&d.join("learner.log"), "resumed", 1);
    let learner_log = || read(&d.join("learner.log"));
    // With its replay memory (--keep-replay), not an empty one.
    let log = learner_log();
    let kept: u64 = log
        .lines()
        .find(|l| l.contains("resumed"))
        .and_then(|l| l.split("with ").nth(1))
        .and_then(|w| w.split_whitespace().next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no replay size in the resumed line: {log}"));
    assert!(kept > 0, "{log}");
    let after = wait_for(
        "the restarted learner's first publication",
        || published_at_start(&learner_log(), 2),
        learner_log,
    );
    assert!(
        after > before,
        "v{after} after v{before}: {}",
        learner_log()
    );

    // Both actors feed the resumed learner, which trains and publishes.
    wait_for_status(
        &run,
        "both actors feeding the resumed learner, its weights past the restart",
        |out| {
            status_weights_version(out).is_some_and(|v| v > after)
                && feeding(out, &["actor0", "actor1"])
        },
    );

    // The simulator, killed, is started again, its slot book damaged
    // meanwhile: both slots go on, far past their episodes at the kill,
    // driven by the same actors, and the learner keeps learning from
    // them.
    let before = kill_the_simulator(&graph, &run, &d, true);
    assert_eq!(before.len(), 2, "{before:?}");
    let updates = |out: &str| -> Option<u64> {
        let at = out.find("learner: ")? + "learner: ".len();
        out[at..].split_whitespace().next()?.parse().ok()
    };
    let o = launch(&["status", "--run", &run]);
    let at_restart = updates(&text(&o.stdout)).unwrap_or(0);
    wait_for_status(
        &run,
        "both actors feeding the learner after the simulator's restart",
        |out| updates(out).is_some_and(|u| u > at_restart) && feeding(out, &["actor0", "actor1"]),
    );
    graph.signal("-INT");
    let (status, _, err) = graph.finish();
    assert!(status.success(), "{err}");
    assert_eq!(err.matches("starting it again").count(), 3, "{err}");
    let actor1 = read(&d.join("actor1.log"));
    assert_eq!(
        actor1.matches("planner-proc: actor 1 on slot 1").count(),
        1,
        "actor 1 ran on: {actor1}"
    );
    // Actor 1 went on, and took the restarted learner's weights.
    assert!(final_weights_version(&actor1) >= after, "{actor1}");
    assert!(left_running(&run).is_empty(), "{}", left_running(&run));
}

/// A learner started without a checkpoint but with the run's version file
/// (as `launch train --actors` starts it) publishes above the run's
/// latest version: actors take only versions newer than theirs.
#[test]
fn a_learner_without_a_checkpoint_publishes_above_the_runs_latest_version() {
    let dir = scratch("learner-version");
    let run = format!("e2e-version-{}", std::process::id());
    let file = dir.join("weights.version");
    std::fs::write(&file, "41\n").unwrap();
    let args = ["--run", &run, "--version-file", file.to_str().unwrap()];
    let learner = Spawned::start("learner-proc", &args);
    learner.wait_for_stderr("(published weights version 42)");
    assert_eq!(read(&file), "42\n");
    learner.signal("-INT");
    let (status, _, err) = learner.finish();
    assert!(status.success(), "{err}");
    assert!(err.contains("continue above 41"), "{err}");

    // A damaged version file is an error that names it and what it holds.
    std::fs::write(&file, "forty-two\n").unwrap();
    let o = std::process::Command::new(e2e_tests::binary("learner-proc"))
        .args(args)
        .output()
        .unwrap();
    let err = text(&o.stderr);
    assert!(!o.status.success(), "{err}");
    assert!(
        err.contains("weights.version") && err.contains("forty-two") && !err.contains("panicked"),
        "{err}"
    );
}

/// A learner started alone on `run` with `extra`, stopped with SIGINT once
/// it has published; its stderr.
fn learner_once(run: &str, extra: &[&str]) -> String {
    let mut args = vec!["--run", run];
    args.extend_from_slice(extra);
    let learner = Spawned::start("learner-proc", &args);
    learner.wait_for_stderr("(published weights version");
    learner.signal("-INT");
    let (status, _, err) = learner.finish();
    assert!(status.success(), "{err}");
    err
}

#[test]
fn a_damaged_newest_checkpoint_falls_back_to_the_one_before() {
    let dir = scratch("learner-generations");
    let run = format!("e2e-generations-{}", std::process::id());
    let ck = dir.join("learner.bin");
    let args = ["--checkpoint", ck.to_str().unwrap()];
    learner_once(&run, &args);
    learner_once(&run, &args);
    let older = dir.join("learner.bin.prev");
    assert!(ck.is_file() && older.is_file());
    // The newest cut short, as a crash of the disk or a bad copy leaves it.
    let bytes = std::fs::read(&ck).unwrap();
    std::fs::write(&ck, &bytes[..bytes.len() / 2]).unwrap();
    let err = learner_once(&run, &args);
    assert!(
        err.contains("passed over a checkpoint that does not load")
            && err.contains(&format!("resumed {}", older.display())),
        "{err}"
    );
    // Both damaged: an error that names both files, and no panic.
    std::fs::write(&older, b"td3-dwa learner 1\ngarbage").unwrap();
    std::fs::write(&ck, &bytes[..100]).unwrap();
    let o = std::process::Command::new(e2e_tests::binary("learner-proc"))
        .args(["--run", &run, "--checkpoint", ck.to_str().unwrap()])
        .output()
        .unwrap();
    let err = text(&o.stderr);
    assert!(!o.status.success(), "{err}");
    assert!(
        err.contains("no checkpoint loads")
            && err.contains("learner.bin:")
            && err.contains("learner.bin.prev:")
            && !err.contains("panicked"),
        "{err}"
    );
}

/// Mounts a small tmpfs at `at`; `None` (with the reason) where this
/// machine cannot (not root, no mount).
fn small_tmpfs(at: &Path) -> Option<String> {
    std::fs::create_dir_all(at).unwrap();
    let o = std::process::Command::new("mount")
        .args([
            "-t",
            "tmpfs",
            "-o",
            "size=8m",
            "tmpfs",
            at.to_str().unwrap(),
        ])
        .output();
    match o {
        Ok(o) if o.status.success() => None,
        Ok(o) => Some(text(&o.stderr)),
        Err(e) => Some(e.to_string()),
    }
}

#[test]
fn a_full_disk_pauses_the_learner_instead_of_ending_the_run() {
    const SKIP: &str = "TD3DWA_SKIP_ROOT_TESTS";
    let dir = scratch("learner-full-disk");
    let disk = dir.join("disk");
    if let Some(why) = small_tmpfs(&disk) {
        if std::env::var(SKIP).is_ok_and(|v| v == "1") {
            eprintln!("SKIPPED: {SKIP}=1 skips the full-disk test ({why})");
            return;
        }
        panic!("cannot mount a tmpfs for the full-disk test ({why}); run as root or set {SKIP}=1");
    }
    struct Unmount<'a>(&'a Path);
    impl Drop for Unmount<'_> {
        fn drop(&mut self) {
            let _ = std::process::Command::new("umount").arg(self.0).status();
        }
    }
    let _unmount = Unmount(&disk);
    // Fill it to the last byte.
    let filler = disk.join("filler");
    {
        use std::io::Write;
        let mut f = std::fs::File::create(&filler).unwrap();
        let block = vec![7u8; 1 << 16];
        while f.write_all(&block).is_ok() {}
        while f.write_all(&[7]).is_ok() {}
    }
    let run = format!("e2e-full-disk-{}", std::process::id());
    let (ck, version) = (disk.join("learner.bin"), disk.join("weights.version"));
    let learner = Spawned::start(
        "learner-proc",
        &[
            "--run",
            &run,
            "--checkpoint",
            ck.to_str().unwrap(),
            "--version-file",
            version.to_str().unwrap(),
        ],
    );
    learner.wait_for_stderr("publications are paused until it can be written, training goes on");
    // Still running, and training: it waits for transitions.
    learner.wait_for_stderr(&format!("learner-proc: run {run} training td3"));
    let alive = std::process::Command::new("kill")
        .args(["-0", &learner.id().to_string()])
        .status()
        .unwrap();
    assert!(alive.success(), "{}", learner.stderr());
    // Space again: the owed publication goes out (its version on disk),
    // the checkpoint on stop is written, and no temporary file of the
    // failed writes is left.
    std::fs::remove_file(&filler).unwrap();
    learner.wait_for_stderr("written again; checkpoints and publications go on");
    learner.signal("-INT");
    let (status, _, err) = learner.finish();
    assert!(status.success(), "{err}");
    assert!(ck.is_file(), "{err}");
    let mut left: Vec<String> = std::fs::read_dir(&disk)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    left.sort();
    assert_eq!(left, ["learner.bin", "weights.version"], "{err}");
    assert_eq!(read(&version), "1\n");
}

/// Another user's learner of the same run name starts beside this
/// user's: each user's shared memory has its own root and prefix, and an
/// `iceoryx2.toml` in the working folder (here one that points at this
/// user's root) is not read.
#[test]
fn two_users_graphs_of_one_run_name_run_side_by_side() {
    const SKIP: &str = "TD3DWA_SKIP_ROOT_TESTS";
    let setpriv = std::process::Command::new("setpriv")
        .args(["--reuid=65534", "--regid=65534", "--clear-groups", "true"])
        .status();
    if !setpriv.as_ref().is_ok_and(|s| s.success()) {
        if std::env::var(SKIP).is_ok_and(|v| v == "1") {
            eprintln!("SKIPPED: {SKIP}=1 skips the second-user test (setpriv: {setpriv:?})");
            return;
        }
        panic!(
            "cannot run a process as user 65534 (setpriv: {setpriv:?}); run as root or set {SKIP}=1"
        );
    }
    let dir = scratch("two-users");
    let run = format!("e2e-users-{}", std::process::id());
    let mine = Spawned::start("learner-proc", &["--run", &run]);
    mine.wait_for_stderr("(published weights version 1)");
    // The other user works in a folder whose config/iceoryx2.toml names
    // this user's root: iceoryx2 would take it from the working folder.
    std::fs::create_dir_all(dir.join("config")).unwrap();
    std::fs::write(
        dir.join("config/iceoryx2.toml"),
        format!(
            "[global]\nroot-path = \"{}/\"\nprefix = \"iox2_\"\n",
            common::graph::shm_root().display()
        ),
    )
    .unwrap();
    let mut cmd = std::process::Command::new("setpriv");
    cmd.current_dir(&dir)
        .env_remove("XDG_RUNTIME_DIR")
        .args(["--reuid=65534", "--regid=65534", "--clear-groups"])
        .arg(e2e_tests::binary("learner-proc"))
        .args(["--run", &run]);
    let theirs = Spawned::spawn(cmd);
    theirs.wait_for_stderr("(published weights version 1)");
    for p in [theirs, mine] {
        p.signal("-INT");
        let (status, _, err) = p.finish();
        assert!(status.success() && !err.contains("error"), "{err}");
    }
}

/// The launcher's own files failing (`log.csv` where a folder stands, as
/// a full disk fails a write) do not end the graph: it says so once,
/// trains on, and writes them again once it can. Before, the watch loop
/// returned the error and the whole graph stopped.
#[test]
fn a_failed_log_write_does_not_end_the_graph() {
    let dir = scratch("graph-log-fails");
    let run = format!("e2e-log-fails-{}", std::process::id());
    let graph = start_graph(&dir, &run, "1", "100000000", &[]);
    let log = dir.join("runs").join(&run).join("log.csv");
    wait_for(
        "log.csv to be written",
        || log.is_file().then_some(()),
        || graph.stderr(),
    );
    std::fs::remove_file(&log).unwrap();
    std::fs::create_dir(&log).unwrap();
    graph.wait_for_stderr("cannot write the run's files");
    // Still training: the weights go on.
    let before = wait_for_status(&run, "the weights version", |out| out.contains("weights v"));
    let version = status_weights_version(&before).expect("a weights version");
    wait_for_status(
        &run,
        "newer weights while log.csv cannot be written",
        |out| status_weights_version(out).is_some_and(|v| v > version),
    );
    std::fs::remove_dir(&log).unwrap();
    graph.wait_for_stderr("are written again");
    graph.signal("-INT");
    let (status, _, err) = graph.finish();
    assert!(status.success(), "{err}");
    assert_eq!(
        err.matches("cannot write the run's files").count(),
        1,
        "said once: {err}"
    );
    let rows = read(&log);
    assert!(rows.lines().count() > 1, "{rows}");
    assert!(left_running(&run).is_empty(), "{}", left_running(&run));
}

#[test]
fn ctrl_c_stops_the_graph_cleanly() {
    let dir = scratch("graph-ctrlc");
    let run = format!("e2e-ctrlc-{}", std::process::id());
    let graph = start_graph(&dir, &run, "2", "100000000", &[]);

    // While it runs: `launch status` lists its processes and figures...
    wait_for_status(
        &run,
        "launch status to list the run's processes, its weights and both actors' rates",
        |out| {
            ["sim", "learner", "actor0", "actor1", "launch"]
                .iter()
                .all(|role| out.contains(&format!("  {role} ")))
                && out.contains("weights v")
                && feeding(out, &["actor0", "actor1"])
        },
    );
    // ... and `launch attach` adds an eval actor on a spare slot, which
    // reports the episodes it drives.
    let attached = Spawned::start(
        "launch",
        &[
            "attach",
            "--run",
            &run,
            "--runs",
            dir.join("runs").to_str().unwrap(),
            "--planner",
            "dwa",
        ],
    );
    attached.wait_for_stderr("to slot 2");
    attached.wait_for_stdout("episode 0: ");
    signal("-INT", &format!("planner-proc --run {run} --slot 2 "));
    let (status, _, err) = attached.finish();
    assert!(status.success(), "{err}");

    // SIGINT to the launcher alone (a terminal's Ctrl-C reaches the whole
    // group; the launcher must manage on its own as well).
    graph.signal("-INT");
    let (status, _, err) = graph.finish();
    assert!(status.success(), "{err}");
    assert!(err.contains("stopped;"), "{err}");
    let d = dir.join("runs").join(&run);
    assert!(d.join("learner.bin").is_file() && d.join("policy.bin").is_file());
    let learner = read(&d.join("learner.log"));
    assert!(learner.contains("stopped at"), "{learner}");
    assert!(left_running(&run).is_empty(), "{}", left_running(&run));
    for e in std::fs::read_dir(&d).unwrap() {
        let name = e.unwrap().file_name();
        assert!(!name.to_string_lossy().contains(".tmp"), "{name:?}");
    }
}

#[test]
fn two_runs_side_by_side_do_not_see_each_other() {
    let dir = scratch("graph-two");
    let (a, b) = (
        format!("e2e-a-{}", std::process::id()),
        format!("e2e-b-{}", std::process::id()),
    );
    let ca = start_graph(&dir, &a, "1", "40", &[]);
    let cb = start_graph(&dir, &b, "2", "60", &[]);
    let ((sa, _, ea), (sb, _, eb)) = (ca.finish(), cb.finish());
    assert!(sa.success(), "{ea}");
    assert!(sb.success(), "{eb}");
    // Each launcher counted its own actors' episodes only.
    assert!(ea.contains("40/40 episodes"), "{ea}");
    assert!(eb.contains("60/60 episodes"), "{eb}");
    let slots =
        |run: &str| std::fs::read_to_string(dir.join("runs").join(run).join("sim.log")).unwrap();
    // One and two actors' slots, and room for more on request.
    assert!(
        slots(&a).contains("serving 1 slot(s)") && slots(&b).contains("serving 2 slot(s)"),
        "{}{}",
        slots(&a),
        slots(&b)
    );
    assert!(left_running(&a).is_empty() && left_running(&b).is_empty());
}

#[test]
fn the_graph_benchmarks_print_their_figures() {
    let o = launch(&["ipc-bench", "--trips", "300", "--warmup", "20"]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let out = text(&o.stdout);
    for name in ["iceoryx2", "iceoryx2-polling", "uds", "uds-polling"] {
        let line = out
            .lines()
            .find(|l| l.starts_with(&format!("{name} rtt_us median=")))
            .unwrap_or_else(|| panic!("no {name} line in {out}"));
        let median: f64 = line
            .split("median=")
            .nth(1)
            .and_then(|v| v.split_whitespace().next())
            .and_then(|v| v.parse().ok())
            .unwrap();
        assert!(median > 0.0 && median < 100_000.0, "{line}");
    }
    let o = launch(&["graph-bench", "--actors", "1", "--seconds", "5"]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let out = text(&o.stdout);
    let figure = |prefix: &str, key: &str| e2e_tests::printed(&out, prefix, key);
    let solo = figure("solo learner ", "updates_per_s");
    let alone = figure("actor loop ", "env_steps_per_s");
    let steps = figure("actors=1 ", "env_steps_per_s");
    let updates = figure("actors=1 ", "updates_per_s");
    assert!(
        solo > 0.0 && alone > 0.0 && steps > 0.0 && updates > 0.0,
        "{out}"
    );
    // The ratios are the figures' (as printed, to two places).
    let near = |a: f64, b: f64| (a - b).abs() <= 0.006 + 0.01 * b;
    assert!(
        near(figure("actors=1 ", "learner_of_solo"), updates / solo),
        "{out}"
    );
    assert!(
        near(figure("actors=1 ", "env_of_actor_loop"), steps / alone),
        "{out}"
    );
}

/// `launch bench` through the graph gives what it gives in one process:
/// every figure but the planning times, for the same seeds.
#[test]
fn bench_through_the_graph_matches_the_one_process_bench() {
    let dir = scratch("bench-graph");
    let run = |graph: bool| {
        let json = dir.join(format!("{graph}.json"));
        let mut args = vec![
            "bench",
            "--scenario",
            "room-10x15",
            "--episodes",
            "7",
            "--seed-start",
            "40",
            "--planners",
            "dwa,teb,td3-dwa",
            "--json",
            json.to_str().unwrap(),
            "--csv",
            dir.join(format!("{graph}.csv")).to_str().unwrap(),
        ]
        .into_iter()
        .map(String::from)
        .collect::<Vec<_>>();
        if graph {
            // 7 seeds dealt to 3 actors: 3, 2 and 2 each.
            args.extend(["--graph".into(), "--actors".into(), "3".into()]);
        }
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        let o = launch(&args);
        assert!(o.status.success(), "{}", text(&o.stderr));
        let mut v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
        for row in v.as_array_mut().unwrap() {
            let row = row.as_object_mut().unwrap();
            assert!(row["plan_ms_mean"].as_f64().unwrap() > 0.0, "{row:?}");
            row.remove("plan_ms_mean");
            row.remove("plan_ms_p99");
            // The graph's planning times were measured by its 3 actors.
            let jobs = row.remove("plan_jobs").unwrap();
            if graph {
                assert_eq!(jobs, 3, "{row:?}");
            }
        }
        v
    };
    let one = run(false);
    let graph = run(true);
    assert_eq!(one.as_array().unwrap().len(), 3);
    assert_eq!(one[0]["episodes"], 7);
    assert_eq!(one, graph);
    // Nothing of the graphs is left running or on disk.
    assert!(
        !dir.join("bench-graph").exists()
            || std::fs::read_dir(dir.join("bench-graph"))
                .unwrap()
                .next()
                .is_none()
    );
}

/// A process's CPU time so far (user and system), from /proc.
fn cpu_seconds(pid: u32) -> f64 {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap();
    // The fields after the command's closing parenthesis; utime and stime
    // are the 14th and 15th of the whole line.
    let rest = &stat[stat.rfind(')').unwrap() + 2..];
    let f: Vec<&str> = rest.split(' ').collect();
    let ticks: f64 = f[11].parse::<f64>().unwrap() + f[12].parse::<f64>().unwrap();
    // SAFETY: sysconf has no preconditions.
    ticks / unsafe { libc::sysconf(libc::_SC_CLK_TCK) } as f64
}

/// A graph with nothing to do sleeps on its doorbells: a simulator whose
/// actor waits for weights that no learner sends, that actor, and a
/// learner without actors each use almost no CPU (they once spun and
/// napped, a fifth of a core or more each).
#[test]
fn an_idle_graph_uses_no_cpu() {
    let run = format!("e2e-idle-{}", std::process::id());
    let lonely = format!("e2e-idle-learner-{}", std::process::id());
    let sim = Spawned::start("sim-proc", &["--run", &run]);
    sim.wait_for_stderr("serving 1 slot");
    let actor = Spawned::start("planner-proc", &["--run", &run, "--mode", "train"]);
    actor.wait_for_stderr("planner-proc: actor 0 on slot 0");
    let learner = Spawned::start("learner-proc", &["--run", &lonely]);
    learner.wait_for_stderr("published weights version");
    let procs = [
        ("sim-proc", &sim),
        ("planner-proc", &actor),
        ("learner-proc", &learner),
    ];
    let before: Vec<f64> = procs.iter().map(|(_, p)| cpu_seconds(p.id())).collect();
    let t0 = std::time::Instant::now();
    // The window CPU time is measured over (not a synchronisation: a
    // spinning process fails however long it is).
    std::thread::sleep(std::time::Duration::from_secs(3));
    let wall = t0.elapsed().as_secs_f64();
    for ((name, p), b) in procs.iter().zip(&before) {
        let share = (cpu_seconds(p.id()) - b) / wall;
        eprintln!("{name}: {:.2}% of a core while idle", 100.0 * share);
        assert!(
            share < 0.01,
            "{name} used {:.1}% of a core idle",
            100.0 * share
        );
    }
    for (_, p) in procs {
        p.signal("-INT");
    }
    // The idle actor never answered: the simulator counted no steps.
    let (status, _, err) = sim.finish();
    assert!(
        status.success() && err.contains("stopped after 0 steps"),
        "{err}"
    );
    let (status, _, err) = actor.finish();
    assert!(status.success(), "{err}");
    let (status, _, err) = learner.finish();
    assert!(status.success(), "{err}");
}

/// A paced graph keeps its actors within `transitions_per_update` of the
/// learner (beyond the warmup and each actor's unsent batch and n-step
/// window), and still finishes: once, a paced graph waited forever for a
/// warmup its actors held back.
#[test]
fn a_paced_graph_keeps_the_ratio_and_finishes() {
    let dir = scratch("graph-paced");
    let cfg = dir.join("paced.toml");
    let ratio = 2.0;
    std::fs::write(
        &cfg,
        format!(
            "warmup = 200\nbatch = 32\ncapacity = 20000\ntransitions_per_update = {ratio}\n[td3]\nhidden = 16\n"
        ),
    )
    .unwrap();
    let run = format!("e2e-paced-{}", std::process::id());
    let runs = dir.join("runs");
    let o = launch(&[
        "train",
        "--actors",
        "2",
        "--episodes",
        "40",
        "--config",
        cfg.to_str().unwrap(),
        "--runs",
        runs.to_str().unwrap(),
        "--run",
        &run,
    ]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    assert!(text(&o.stderr).contains("40/40 episodes"));
    let learner = std::fs::read_to_string(runs.join(&run).join("learner.log")).unwrap();
    let line = learner.lines().find(|l| l.contains("stopped at")).unwrap();
    let number_before = |marker: &str| -> f64 {
        let head = &line[..line.find(marker).unwrap_or_else(|| panic!("{line}"))];
        head.split_whitespace().last().unwrap().parse().unwrap()
    };
    let (updates, transitions) = (number_before(" updates"), number_before(" transitions"));
    // Each actor may hold a batch (32) and an n-step window (3) beyond
    // its share, and the stop flushes them: 2 x 2 x 35 at most.
    let most = 200.0 + ratio * updates + 4.0 * 35.0;
    assert!(updates > 0.0 && transitions <= most, "{line}");
}

/// `launch attach --actors K` adds K actors to a running graph, more than
/// any fixed reserve: the simulator creates a slot for each on request,
/// up to the graph's `--max-actors`, and frees it when its actor leaves,
/// so the next actor gets its number again.
#[test]
fn attached_actors_get_slots_on_request_and_free_them_on_leaving() {
    let dir = scratch("graph-attach");
    let run = format!("e2e-attach-{}", std::process::id());
    let runs = dir.join("runs");
    let graph = start_graph(&dir, &run, "1", "100000000", &["--max-actors", "4"]);
    let sim_log = runs.join(&run).join("sim.log");
    wait_for_log(&sim_log, "serving 1 slot(s)", 1);
    let attach = |k: &str| {
        Spawned::start(
            "launch",
            &[
                "attach",
                "--run",
                &run,
                "--runs",
                runs.to_str().unwrap(),
                "--mode",
                "train",
                "--actors",
                k,
            ],
        )
    };
    let three = attach("3");
    for slot in 1..=3 {
        three.wait_for_stderr(&format!("to slot {slot} of run"));
    }
    wait_for_status(&run, "four actors feeding the learner", |out| {
        feeding(out, &["actor0", "actor1", "actor2", "actor3"])
    });
    // A fifth is refused: the graph serves at most four.
    let o = launch(&["attach", "--run", &run, "--runs", runs.to_str().unwrap()]);
    assert!(!o.status.success());
    assert!(
        text(&o.stderr).contains("at most 4 actors"),
        "{}",
        text(&o.stderr)
    );
    // The three leave; their slots are freed, and a newcomer gets slot 1.
    three.signal("-INT");
    let (status, _, err) = three.finish();
    assert!(status.success(), "{err}");
    for slot in 1..=3 {
        wait_for_log(&sim_log, &format!("slot {slot}: its actor left; freed"), 1);
    }
    let again = attach("1");
    again.wait_for_stderr("to slot 1 of run");
    wait_for_status(&run, "the newcomer feeding on slot 1", |out| {
        feeding(out, &["actor0", "actor1"])
    });
    // A killed simulator, started again, serves the requested slot 1 to
    // the actor that still holds it, and slot 0 to the graph's own.
    let before = kill_the_simulator(&graph, &run, &runs.join(&run), false);
    assert_eq!(
        before.iter().map(|&(i, _)| i).collect::<Vec<_>>(),
        vec![0, 1]
    );
    wait_for_log(&sim_log, "slot 1 served again for its actor", 1);
    again.signal("-INT");
    let (status, _, err) = again.finish();
    assert!(status.success(), "{err}");
    graph.signal("-INT");
    let (status, _, err) = graph.finish();
    assert!(status.success(), "{err}");
    assert!(left_running(&run).is_empty(), "{}", left_running(&run));
}

/// A slot book that cannot be read (damaged, or from another build) is
/// reported by its file, and the simulator starts its slots afresh and
/// writes the book anew, instead of failing every restart.
#[test]
fn a_damaged_slot_book_is_reported_and_set_aside() {
    let dir = scratch("sim-book");
    let run = format!("e2e-book-{}", std::process::id());
    let book = dir.join("sim-slots.toml");
    std::fs::write(
        &book,
        "[[slot]]\nnumber = 999\ncreated = 0\nrequested = false\n",
    )
    .unwrap();
    let sim = Spawned::start(
        "sim-proc",
        &["--run", &run, "--state", book.to_str().unwrap()],
    );
    sim.wait_for_stderr("serving 1 slot(s)");
    let err = sim.stderr();
    assert!(
        err.contains(&format!("slot book {}: slot 999", book.display()))
            && err.contains("set aside")
            && !err.contains("going on from its slot book"),
        "{err}"
    );
    // Written anew: slot 0 at its first episode.
    assert_eq!(book_episodes(&book), vec![(0, 0)]);
    sim.signal("-INT");
    let (status, _, err) = sim.finish();
    assert!(status.success(), "{err}");
}

/// A simulator's first start opens each slot at episode 0, even where an
/// actor is already waiting on it (actors may start first); only a
/// simulator that replaces a dead one (`--restarted`, from the launcher)
/// and finds no book takes a waiting actor's slot far ahead.
#[test]
fn a_first_simulator_starts_at_zero_and_a_restarted_one_without_a_book_far_ahead() {
    let dir = scratch("sim-first");
    let run = format!("e2e-first-{}", std::process::id());
    let book = dir.join("sim-slots.toml");
    let actor = Spawned::start("planner-proc", &["--run", &run, "--mode", "train"]);
    actor.wait_for_stderr("planner-proc: actor 0 on slot 0");
    let sim = |extra: &[&str]| {
        let mut args = vec!["--run", &run, "--state", book.to_str().unwrap()];
        args.extend_from_slice(extra);
        let sim = Spawned::start("sim-proc", &args);
        sim.wait_for_stderr("serving 1 slot(s)");
        let episodes = book_episodes(&book);
        sim.signal("-INT");
        let (status, _, err) = sim.finish();
        assert!(status.success(), "{err}");
        episodes
    };
    assert_eq!(sim(&[]), vec![(0, 0)]);
    std::fs::remove_file(&book).unwrap();
    let far = sim(&["--restarted"]);
    assert_eq!(far.len(), 1);
    assert!(far[0].1 >= 1 << 40, "{far:?}");
    actor.signal("-INT");
    let (status, _, err) = actor.finish();
    assert!(status.success(), "{err}");
}
