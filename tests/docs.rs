//! The docs kept true: every `tvsyn ...` command in a code block of README.md and
//! docs/**/*.md is accepted by the command line's parser (nothing runs), and every
//! relative link and image of those pages names a file of the repository.

use std::path::{Path, PathBuf};

use clap::Parser;
use tvsyn_cli::Cli;

/// README.md and every page under docs/, recursively.
fn pages() -> Vec<PathBuf> {
    fn walk(dir: &Path, out: &mut Vec<PathBuf>) {
        let mut entries: Vec<PathBuf> = std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().path()).collect();
        entries.sort();
        for path in entries {
            if path.is_dir() {
                walk(&path, out);
            } else if path.extension().is_some_and(|e| e == "md") {
                out.push(path);
            }
        }
    }
    let root = tvsyn_e2e::root();
    let mut out = vec![root.join("README.md")];
    walk(&root.join("docs"), &mut out);
    out
}

/// The lines inside fenced code blocks, with their line numbers, a line ending in `\`
/// joined with the next.
fn code_lines(text: &str) -> Vec<(usize, String)> {
    let mut out: Vec<(usize, String)> = Vec::new();
    let (mut fenced, mut pending): (bool, Option<(usize, String)>) = (false, None);
    for (i, line) in text.lines().enumerate() {
        if line.trim_start().starts_with("```") {
            fenced = !fenced;
            continue;
        }
        if !fenced {
            continue;
        }
        let (number, mut joined) = pending.take().unwrap_or((i + 1, String::new()));
        joined.push_str(line.trim_end().trim_end_matches('\\'));
        if line.trim_end().ends_with('\\') {
            joined.push(' ');
            pending = Some((number, joined));
        } else {
            out.push((number, joined));
        }
    }
    out
}

/// The arguments of each `tvsyn` invocation on a shell line (after `$ `, environment
/// assignments, `&&`, `;` or `|`; `cargo run ... -- ARGS` of tvsyn-cli too), with comments,
/// redirections and the usage notation's optional `[...]` groups left out, and a
/// placeholder in capitals (DIR, N, ...) given the value 1. `None` for a line that has no
/// invocation, or one with a `<...>` placeholder the parser cannot take.
fn invocations(line: &str) -> Vec<Option<Vec<String>>> {
    let line = line.trim_start().trim_start_matches("$ ");
    let line = line.split(" #").next().unwrap_or("");
    let mut out = Vec::new();
    for segment in line.split("&&").flat_map(|s| s.split(';')).flat_map(|s| s.split(" | ")) {
        let mut tokens: Vec<&str> = segment.split_whitespace().skip_while(|t| is_assignment(t)).collect();
        if tokens.first().is_some_and(|t| *t == "cargo") && tokens.contains(&"tvsyn-cli") {
            let Some(dash) = tokens.iter().position(|t| *t == "--") else { continue };
            tokens = std::iter::once("tvsyn").chain(tokens[dash + 1..].iter().copied()).collect();
        }
        if !tokens.first().is_some_and(|t| *t == "tvsyn" || t.ends_with("/tvsyn")) {
            continue;
        }
        let mut args = vec!["tvsyn".to_string()];
        let mut depth = 0usize;
        for token in &tokens[1..] {
            if token.starts_with('>') || token.starts_with("2>") {
                break;
            }
            let opens = token.matches('[').count();
            let closes = token.matches(']').count();
            let inside = depth > 0 || opens > 0;
            depth = (depth + opens).saturating_sub(closes);
            if inside {
                continue;
            }
            let token = token.trim_matches(|c| c == '"' || c == '\'');
            args.push(if is_placeholder(token) { "1".to_string() } else { token.to_string() });
        }
        out.push((!args.iter().any(|a| a.contains('<'))).then_some(args));
    }
    out
}

fn is_assignment(token: &str) -> bool {
    token
        .split_once('=')
        .is_some_and(|(name, _)| !name.is_empty() && name.chars().all(|c| c.is_ascii_uppercase() || c == '_'))
}

fn is_placeholder(token: &str) -> bool {
    !token.is_empty() && token.chars().all(|c| c.is_ascii_uppercase() || c == '_')
}

#[test]
fn every_tvsyn_command_in_the_docs_is_accepted_by_the_parser() {
    let root = tvsyn_e2e::root();
    let (mut checked, mut skipped, mut refused) = (0, 0, Vec::new());
    for page in pages() {
        let text = std::fs::read_to_string(&page).unwrap();
        for (number, line) in code_lines(&text) {
            for invocation in invocations(&line) {
                let Some(args) = invocation else {
                    skipped += 1;
                    continue;
                };
                checked += 1;
                // `--help` is a request the parser answers, not a refusal.
                let asked = |e: &clap::Error| e.kind() == clap::error::ErrorKind::DisplayHelp;
                if let Err(e) =
                    Cli::try_parse_from(&args).map(drop).or_else(|e| if asked(&e) { Ok(()) } else { Err(e) })
                {
                    let page = page.strip_prefix(&root).unwrap().display();
                    let first = e.to_string().lines().next().unwrap_or("").to_string();
                    refused.push(format!("{page}:{number}: {}\n    {first}", args.join(" ")));
                }
            }
        }
    }
    assert!(refused.is_empty(), "{} of {checked} commands refused:\n{}", refused.len(), refused.join("\n"));
    println!("{checked} commands accepted, {skipped} with a <...> placeholder not checked");
    assert!(checked >= 20, "only {checked} commands found: is the extraction broken?");
}

/// `[text](target)` and `![alt](target)` outside code blocks: each relative target
/// (its `#anchor` aside) exists.
#[test]
fn every_relative_link_image_and_figure_in_the_docs_resolves() {
    let root = tvsyn_e2e::root();
    let (mut checked, mut missing) = (0, Vec::new());
    for page in pages() {
        let text = std::fs::read_to_string(&page).unwrap();
        let mut fenced = false;
        for (i, line) in text.lines().enumerate() {
            if line.trim_start().starts_with("```") {
                fenced = !fenced;
            }
            if fenced {
                continue;
            }
            for (at, _) in line.match_indices("](") {
                let rest = &line[at + 2..];
                let Some(end) = rest.find(')') else { continue };
                let target = rest[..end].split_whitespace().next().unwrap_or("");
                if target.is_empty()
                    || target.starts_with('#')
                    || target.contains("://")
                    || target.starts_with("mailto:")
                {
                    continue;
                }
                checked += 1;
                let file = target.split('#').next().unwrap();
                if !page.parent().unwrap().join(file).exists() {
                    missing.push(format!("{}:{}: {target}", page.strip_prefix(&root).unwrap().display(), i + 1));
                }
            }
            // A report names its figures in code spans: each must be beside it.
            let report = page.file_name().is_some_and(|n| n == "report.md");
            for figure in line.split('`').skip(1).step_by(2).filter(|span| report && span.starts_with("figures/")) {
                checked += 1;
                if !page.parent().unwrap().join(figure).exists() {
                    missing.push(format!("{}:{}: {figure}", page.strip_prefix(&root).unwrap().display(), i + 1));
                }
            }
        }
    }
    assert!(missing.is_empty(), "{} of {checked} links lead nowhere:\n{}", missing.len(), missing.join("\n"));
    println!("{checked} links, images and report figures resolve");
    assert!(checked >= 20, "only {checked} links found: is the extraction broken?");
}

/// The README stays a first page (at most 150 lines) and each page the guide's index lists
/// a page one reads through (at most 300).
#[test]
fn the_readme_and_every_guide_page_stay_short() {
    let root = tvsyn_e2e::root();
    let lines = |path: &Path| std::fs::read_to_string(path).unwrap().lines().count();
    assert!(lines(&root.join("README.md")) <= 150, "README.md: {} lines", lines(&root.join("README.md")));
    let index = std::fs::read_to_string(root.join("docs/README.md")).unwrap();
    let pages: Vec<&str> = index
        .lines()
        .take_while(|l| !l.starts_with("Reference:"))
        .flat_map(|l| l.split("](").skip(1).map(|rest| rest.split(')').next().unwrap()))
        .collect();
    assert!(pages.len() >= 10, "the guide's index lists {pages:?}");
    for page in pages {
        let n = lines(&root.join("docs").join(page));
        assert!(n <= 300, "docs/{page}: {n} lines");
    }
}
