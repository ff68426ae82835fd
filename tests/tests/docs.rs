//! The documentation holds together: the front page fits on a screen or
//! so, every relative link of README.md and docs/ leads to a file and a
//! heading that exist, and every table written by `launch bench
//! --report FILE#NAME` names the file and the markers it sits between.

use std::path::{Path, PathBuf};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .unwrap()
        .to_path_buf()
}

/// README.md and every page of docs/.
fn pages() -> Vec<PathBuf> {
    let mut pages = vec![root().join("README.md")];
    let mut docs: Vec<PathBuf> = std::fs::read_dir(root().join("docs"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "md"))
        .collect();
    docs.sort();
    pages.extend(docs);
    pages
}

/// The lines outside fenced code blocks.
fn prose(text: &str) -> Vec<&str> {
    let mut fence = false;
    text.lines()
        .filter(|l| {
            if l.starts_with("```") {
                fence = !fence;
                return false;
            }
            !fence
        })
        .collect()
}

/// GitHub's anchor for a heading: lower case, punctuation other than
/// `-` and `_` dropped, spaces as `-`.
fn slug(heading: &str) -> String {
    heading
        .trim()
        .to_lowercase()
        .chars()
        .filter(|c| c.is_alphanumeric() || matches!(c, '-' | '_' | ' '))
        .map(|c| if c == ' ' { '-' } else { c })
        .collect()
}

/// The anchors of a page's headings.
fn anchors(text: &str) -> Vec<String> {
    prose(text)
        .into_iter()
        .filter_map(|l| {
            let hashes = l.chars().take_while(|&c| c == '#').count();
            (1..=6)
                .contains(&hashes)
                .then(|| l[hashes..].strip_prefix(' '))
                .flatten()
                .map(slug)
        })
        .collect()
}

/// The targets of a page's Markdown links, `[text](target)`.
fn links(text: &str) -> Vec<String> {
    let mut out = Vec::new();
    for line in prose(text) {
        let mut rest = line;
        while let Some(at) = rest.find("](") {
            rest = &rest[at + 2..];
            if let Some(end) = rest.find(')') {
                out.push(rest[..end].to_string());
                rest = &rest[end..];
            }
        }
    }
    out
}

#[test]
fn the_front_page_fits_and_starts_with_the_two_commands() {
    let text = std::fs::read_to_string(root().join("README.md")).unwrap();
    let lines = text.lines().count();
    assert!(lines <= 220, "README.md has {lines} lines");
    let mut commands = text
        .lines()
        .skip_while(|l| *l != "```sh")
        .skip(1)
        .take_while(|l| *l != "```");
    assert!(
        commands
            .next()
            .is_some_and(|l| l.starts_with("cargo run --release -p launch -- bench"))
    );
    assert!(
        commands
            .next()
            .is_some_and(|l| l.starts_with("cargo test --workspace --release"))
    );
}

#[test]
fn every_relative_link_leads_to_a_file_and_a_heading() {
    let mut checked = 0;
    for page in pages() {
        let text = std::fs::read_to_string(&page).unwrap();
        for target in links(&text) {
            if target.contains("://") || target.starts_with("mailto:") {
                continue;
            }
            let (file, anchor) = target.split_once('#').unwrap_or((&target, ""));
            let path = if file.is_empty() {
                page.clone()
            } else {
                page.parent().unwrap().join(file)
            };
            assert!(
                path.exists(),
                "{}: link {target:?}: no {}",
                page.display(),
                path.display()
            );
            if !anchor.is_empty() {
                let there = std::fs::read_to_string(&path).unwrap();
                assert!(
                    anchors(&there).iter().any(|a| a == anchor),
                    "{}: link {target:?}: no heading #{anchor} in {}",
                    page.display(),
                    path.display()
                );
            }
            checked += 1;
        }
    }
    // The front page alone links each page of docs/.
    assert!(checked >= 20, "only {checked} links");
}

#[test]
fn every_benchmark_table_names_its_own_file_and_markers() {
    let (mut tables, mut named) = (0, 0);
    for page in pages() {
        let text = std::fs::read_to_string(&page).unwrap();
        let name = page.strip_prefix(root()).unwrap().display().to_string();
        let lines: Vec<&str> = text.lines().collect();
        for (k, line) in lines.iter().enumerate() {
            let Some((prefix, command, marker)) = [
                ("bench-report", "launch bench"),
                ("predictor-report", "launch predictor-bench"),
            ]
            .into_iter()
            .find_map(|(prefix, command)| {
                line.strip_prefix(&format!("<!-- {prefix}:"))
                    .and_then(|m| m.strip_suffix(" -->"))
                    .map(|m| (prefix, command, m))
            }) else {
                continue;
            };
            let closing = format!("<!-- /{prefix}:{marker} -->");
            assert!(
                lines[k..].contains(&closing.as_str()),
                "{name}: {prefix}:{marker} is never closed"
            );
            let produced = lines.get(k + 1).copied().unwrap_or("");
            // An empty section waits for its command.
            if produced == closing {
                continue;
            }
            let report = format!("--report {name}#{marker}`");
            assert!(
                produced.starts_with(&format!("Produced by `{command} "))
                    && (produced.contains(&report) || produced.contains(&report.replace('`', " "))),
                "{name}: {prefix}:{marker}: its first line does not name {report:?}: {produced}"
            );
            tables += 1;
        }
        // Every `--report FILE#NAME` the docs name has its markers.
        for (at, _) in text.match_indices("--report ") {
            let arg = text[at + "--report ".len()..]
                .split(|c: char| c.is_whitespace() || c == '`')
                .next()
                .unwrap();
            let Some((file, marker)) = arg.split_once('#') else {
                continue;
            };
            // Placeholders (`FILE.md#NAME`, `FILE.md[#NAME]`) and files
            // written elsewhere are not the docs' own.
            let plain = |t: &str, extra: &[char]| {
                !t.is_empty()
                    && t.chars()
                        .all(|c| c.is_ascii_alphanumeric() || extra.contains(&c))
            };
            if !plain(file, &['.', '/', '-', '_'])
                || !plain(marker, &['-', '_'])
                || file.starts_with("out/")
                || file == "FILE.md"
            {
                continue;
            }
            named += 1;
            let there = std::fs::read_to_string(root().join(file))
                .unwrap_or_else(|e| panic!("{name}: --report {arg}: {file}: {e}"));
            // `launch bench --report`'s markers, `launch predictor-bench
            // --report`'s, or `python -m td3dwa.compare_sb3 --report`'s.
            assert!(
                ["bench-report", "predictor-report", "compare-sb3"]
                    .iter()
                    .any(|prefix| there.contains(&format!("<!-- {prefix}:{marker} -->"))),
                "{name}: --report {arg}: no such marker in {file}"
            );
        }
    }
    assert!(tables >= 10, "only {tables} tables");
    assert!(named >= tables, "only {named} --report FILE#NAME named");
}
