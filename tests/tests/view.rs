//! Recordings and the replay viewer, as a user meets them: `launch bench
//! --record`, then `launch view --html`, opened in real headless Chromium.

mod chromium;

use chromium::Chromium;
use e2e_tests::{launch, scratch, text, wait_for};
use planner_proc::record::Recording;
use std::path::{Path, PathBuf};

/// Set to 1 to skip the browser tests on a machine without Chromium.
const SKIP: &str = "TD3DWA_SKIP_BROWSER_TESTS";

/// Debian's Chromium (`.ci/run` installs it). Without it a browser test
/// fails with how to install it, unless the user asked to skip the
/// browser tests (`TD3DWA_SKIP_BROWSER_TESTS=1`): then it says so and
/// passes.
fn chromium() -> Option<PathBuf> {
    if std::env::var(SKIP).is_ok_and(|v| v == "1") {
        eprintln!("SKIPPED: {SKIP}=1 skips the browser tests");
        return None;
    }
    let found = ["/usr/bin/chromium", "/usr/bin/chromium-browser"]
        .iter()
        .map(PathBuf::from)
        .find(|p| p.exists());
    assert!(
        found.is_some(),
        "the viewer's browser tests need Chromium at /usr/bin/chromium: \
         install it with `apt-get install chromium` (as .ci/run does), \
         or skip these tests with {SKIP}=1"
    );
    found
}

/// Chromium without its background connections (the machine has no
/// network beyond localhost) and without a GPU.
const FLAGS: [&str; 6] = [
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
];

/// Headless Chromium with a blank page; each of its commands waits as
/// long as the tests wait for anything (a loaded machine is slow to
/// render a page).
fn open(chrome: PathBuf, window: (u32, u32)) -> Chromium {
    Chromium::start(&chrome, window, &FLAGS)
}

/// Records DWA and TD3-DWA on one test seed of the small room.
fn record(dir: &Path) -> PathBuf {
    let rec = dir.join("rec");
    let o = launch(&[
        "bench",
        "--scenario",
        "room-10x15",
        "--episodes",
        "1",
        "--seed-start",
        "7",
        "--planners",
        "dwa,td3-dwa",
        "--record",
        rec.to_str().unwrap(),
        "--json",
        dir.join("b.json").to_str().unwrap(),
        "--csv",
        dir.join("b.csv").to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    rec
}

#[test]
fn bench_records_every_episode_and_they_read_back() {
    let dir = scratch("record");
    let rec = record(&dir);
    let mut names: Vec<String> = std::fs::read_dir(&rec)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert_eq!(
        names,
        [
            "bench.json",
            "room-10x15-seed7-dwa.mcap",
            "room-10x15-seed7-td3-dwa.mcap"
        ]
    );
    let bench: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("b.json")).unwrap()).unwrap();
    for (i, planner) in ["dwa", "td3-dwa"].iter().enumerate() {
        let bytes = std::fs::read(rec.join(format!("room-10x15-seed7-{planner}.mcap"))).unwrap();
        let r = Recording::from_mcap(&bytes).unwrap();
        // Written again, the same bytes.
        assert_eq!(r.to_mcap().unwrap(), bytes);
        assert_eq!(r.info.planner, *planner);
        assert_eq!((r.info.seed, r.info.mode.as_str()), (7, "eval"));
        // The recording's outcome is the benchmark's.
        let s = &bench[i];
        let count = |k: &str| s[k].as_u64().unwrap();
        let outcome = match r.result.outcome.as_str() {
            "goal" => "successes",
            "collision" => "collisions",
            "timeout" => "timeouts",
            other => panic!("outcome {other}"),
        };
        assert_eq!(count(outcome), 1, "{s}");
        assert_eq!(r.steps.len() as u32, r.result.steps + 1);
        let learned = r
            .steps
            .iter()
            .filter(|s| s.trajectories.iter().any(|t| t.kind == "learned"))
            .count();
        if *planner == "td3-dwa" {
            assert!(learned > r.steps.len() / 2, "{learned} steps");
        } else {
            assert_eq!(learned, 0);
        }
    }
}

/// The canvas as a data URL: its pixels, compared as a string.
fn pixels(tab: &mut Chromium) -> String {
    js(tab, "document.getElementById('canvas').toDataURL()")
}

/// Evaluates `expr` in the page; a string as it is, anything else as
/// JSON.
fn js(tab: &mut Chromium, expr: &str) -> String {
    match tab.eval(expr) {
        serde_json::Value::String(s) => s,
        other => other.to_string(),
    }
}

/// A recording of format 1 (before the Foxglove topics), as the build of
/// that format wrote it, opens in the viewer of today.
#[test]
fn a_format_1_recording_opens_in_the_viewer_in_chromium() {
    let Some(chrome) = chromium() else { return };
    let dir = scratch("viewer-format1");
    let fixture = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/format1-gap.mcap");
    let page = dir.join("view.html");
    let o = launch(&[
        "view",
        fixture.to_str().unwrap(),
        "--html",
        page.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let rec = Recording::from_mcap(&std::fs::read(&fixture).unwrap()).unwrap();
    assert_eq!(rec.info.format, 1);
    let mut tab = open(chrome, (1200, 800));
    tab.navigate(&format!("file://{}", page.display()));
    tab.wait_for_element("#canvas");
    assert_eq!(js(&mut tab, "window.__errors.join('; ')"), "");
    assert_eq!(
        js(
            &mut tab,
            "document.querySelector('#meta td[data-k=planner]').textContent"
        ),
        "gap"
    );
    assert_eq!(
        js(&mut tab, "document.getElementById('timeline').max"),
        rec.result.steps.to_string()
    );
}

/// A shared recording whose text fields carry HTML (stored XSS) shows
/// that text as text: nothing in it runs.
#[test]
fn a_recording_that_carries_html_runs_nothing_in_the_viewer() {
    let Some(chrome) = chromium() else { return };
    let dir = scratch("viewer-xss");
    let fixture = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/format1-gap.mcap");
    let mut rec = Recording::from_mcap(&std::fs::read(&fixture).unwrap()).unwrap();
    let payload = "<img src=x onerror=\"window.__pwned=1\">";
    rec.info.planner = payload.into();
    rec.result.outcome = "<b onmouseover=\"window.__pwned=2\">goal</b>".into();
    let bad = dir.join("shared.mcap");
    std::fs::write(&bad, rec.to_mcap().unwrap()).unwrap();
    let page = dir.join("view.html");
    let o = launch(&[
        "view",
        bad.to_str().unwrap(),
        "--html",
        page.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let mut tab = open(chrome, (1200, 800));
    tab.navigate(&format!("file://{}", page.display()));
    tab.wait_for_element("#canvas");
    // The image would have failed to load and run its handler by now, had
    // it been made: the page has drawn, after the list and the key.
    tab.wait_for_element("#episodes button");
    assert_eq!(js(&mut tab, "String(window.__pwned)"), "undefined");
    assert_eq!(
        js(&mut tab, "document.querySelectorAll('img, b').length"),
        "0"
    );
    assert!(js(&mut tab, "document.getElementById('key').textContent").contains(payload));
    assert!(
        js(
            &mut tab,
            "document.querySelector('#episodes button').textContent"
        )
        .contains(payload)
    );
}

#[test]
fn the_viewer_draws_the_recording_and_follows_its_timeline_in_chromium() {
    let Some(chrome) = chromium() else { return };
    let dir = scratch("viewer");
    let rec = record(&dir);
    // A training run's held-out scores beside the recordings.
    std::fs::write(
        rec.join("eval.csv"),
        "episode,updates,episodes,goals,collisions,score\n40,1000,4,1,2,-0.25\n90,2000,4,3,0,0.75\n",
    )
    .unwrap();
    let page = dir.join("view.html");
    let o = launch(&[
        "view",
        rec.to_str().unwrap(),
        "--html",
        page.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let dwa = Recording::from_mcap(&std::fs::read(rec.join("room-10x15-seed7-dwa.mcap")).unwrap())
        .unwrap();

    let mut tab = open(chrome, (1400, 900));
    tab.navigate(&format!("file://{}", page.display()));
    tab.wait_for_element("#canvas");
    let errors = js(&mut tab, "window.__errors.join('; ')");
    assert_eq!(errors, "");

    // The episode list: both planners of seed 7; the first is selected.
    let listed = js(
        &mut tab,
        "[...document.querySelectorAll('#episodes .ep')].map(b => b.dataset.name).join(',')",
    );
    assert_eq!(
        listed,
        "room-10x15-seed7-dwa.mcap,room-10x15-seed7-td3-dwa.mcap"
    );
    // The metadata shown is the recording's.
    let meta = |tab: &mut Chromium, k: &str| {
        js(
            tab,
            &format!("document.querySelector('#meta td[data-k={k}]').textContent"),
        )
    };
    assert_eq!(meta(&mut tab, "planner"), "dwa");
    assert_eq!(meta(&mut tab, "seed"), "7");
    assert_eq!(meta(&mut tab, "outcome"), dwa.result.outcome);
    assert_eq!(meta(&mut tab, "steps"), dwa.result.steps.to_string());
    assert_eq!(
        meta(&mut tab, "path_m"),
        format!("{:.2} m", dwa.result.path_m)
    );
    assert_eq!(
        js(&mut tab, "document.getElementById('timeline').max"),
        dwa.result.steps.to_string()
    );

    // Moving the timeline moves the drawing: a click in the slider's
    // middle jumps there.
    let at_start = pixels(&mut tab);
    tab.click("#timeline");
    let k: usize = js(&mut tab, "document.getElementById('timeline').value")
        .parse()
        .unwrap();
    let last = dwa.result.steps as usize;
    assert!(k > last / 4 && k < 3 * last / 4, "slider at {k} of {last}");
    let moved = pixels(&mut tab);
    assert_ne!(moved, at_start, "the drawing did not change");
    let pose = &dwa.steps[k].pose;
    let shown = js(
        &mut tab,
        "document.querySelector('#stepInfo td:nth-child(2)').textContent",
    );
    assert_eq!(
        shown,
        format!("{:.2}, {:.2}, {:.2}", pose.x, pose.y, pose.theta)
    );
    assert!(
        js(&mut tab, "document.getElementById('clock').textContent")
            .starts_with(&format!("step {k} "))
    );

    // Step forward and back with the buttons.
    tab.click("#stepFwd");
    assert_eq!(
        js(&mut tab, "document.getElementById('timeline').value"),
        (k + 1).to_string()
    );
    assert_ne!(pixels(&mut tab), moved);
    tab.click("#stepBack");
    assert_eq!(
        js(&mut tab, "document.getElementById('timeline').value"),
        k.to_string()
    );
    assert_eq!(
        pixels(&mut tab),
        moved,
        "the same step draws the same picture"
    );

    // A layer off changes the picture; on again restores it.
    tab.click("#layer-lidar");
    assert_ne!(pixels(&mut tab), moved);
    tab.click("#layer-lidar");
    assert_eq!(pixels(&mut tab), moved);

    // TD3-DWA overlaid on the same seed, then side by side.
    tab.click("#compare input[data-name='room-10x15-seed7-td3-dwa.mcap']");
    assert_ne!(pixels(&mut tab), moved);
    js(
        &mut tab,
        "(() => { const s = document.getElementById('layout'); s.value = 'side'; s.dispatchEvent(new Event('change')); return s.value; })()",
    );
    assert_eq!(
        js(
            &mut tab,
            "document.querySelectorAll('#views canvas').length"
        ),
        "2"
    );

    // Play advances the timeline by itself.
    tab.click("#play");
    let seen = std::cell::Cell::new(k);
    wait_for(
        &format!("playing to move the timeline past step {k}"),
        || {
            let at: usize = js(&mut tab, "document.getElementById('timeline').value")
                .parse()
                .unwrap();
            seen.set(at);
            (at > k).then_some(())
        },
        || format!("at step {}", seen.get()),
    );

    // The plots tab draws the benchmark and the held-out scores beside
    // the recordings.
    tab.click("#tab-plots");
    let titles = js(
        &mut tab,
        "[...document.querySelectorAll('#plots canvas')].map((c) => c.title).join('|')",
    );
    assert!(titles.contains("benchmark room-10x15"), "{titles}");
    assert!(
        titles.contains("held-out: success and collision rate (4 seeds each)"),
        "{titles}"
    );
    assert!(titles.contains("recorded episodes"), "{titles}");
}

/// Served, the viewer follows a folder that a running graph records into:
/// a recording that appears is listed without reloading the page.
#[test]
fn the_served_viewer_shows_new_recordings_as_they_appear() {
    let Some(chrome) = chromium() else { return };
    let dir = scratch("viewer-live");
    let rec = record(&dir);
    let live = dir.join("live");
    std::fs::create_dir_all(&live).unwrap();
    std::fs::copy(
        rec.join("room-10x15-seed7-dwa.mcap"),
        live.join("room-10x15-seed7-dwa.mcap"),
    )
    .unwrap();
    let mut server = std::process::Command::new(e2e_tests::binary("launch"))
        .args(["view", live.to_str().unwrap(), "--port", "0"])
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut stderr = std::io::BufReader::new(server.stderr.take().unwrap());
    let mut line = String::new();
    std::io::BufRead::read_line(&mut stderr, &mut line).unwrap();
    // The rest of its stderr is drained, so that the server never writes
    // into a closed pipe.
    std::thread::spawn(move || std::io::copy(&mut stderr, &mut std::io::sink()));
    let url = line
        .split_whitespace()
        .find(|w| w.starts_with("http://127.0.0.1:"))
        .unwrap_or_else(|| panic!("no address in {line:?}"))
        .to_string();
    let mut tab = open(chrome, (1200, 800));
    tab.navigate(&url);
    tab.wait_for_element("#canvas");
    let count = |tab: &mut Chromium| js(tab, "document.querySelectorAll('#episodes .ep').length");
    assert_eq!(count(&mut tab), "1");
    // A recording appears, written as the actors write theirs.
    let bytes = std::fs::read(rec.join("room-10x15-seed7-td3-dwa.mcap")).unwrap();
    let tmp = live.join(".new.mcap.tmp");
    std::fs::write(&tmp, &bytes).unwrap();
    std::fs::rename(&tmp, live.join("room-10x15-seed7-td3-dwa.mcap")).unwrap();
    let listed = std::cell::RefCell::new(String::new());
    wait_for(
        "the new recording to be listed",
        || {
            *listed.borrow_mut() = count(&mut tab);
            (*listed.borrow() == "2").then_some(())
        },
        || format!("{} listed", listed.borrow()),
    );
    // Following, the page switched to it.
    assert_eq!(
        js(
            &mut tab,
            "document.querySelector('#meta td[data-k=planner]').textContent"
        ),
        "td3-dwa"
    );
    assert_eq!(js(&mut tab, "window.__errors.join('; ')"), "");
    let _ = server.kill();
    let _ = server.wait();
}
