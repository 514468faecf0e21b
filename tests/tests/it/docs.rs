//! Every reference the code makes to a section of the project's documents
//! (`docs/design.md, "Speed"`, `docs/record.md#topics`, the README's
//! "Progress as JSON") names a heading that exists.

use std::path::{Path, PathBuf};

/// The documents the code refers to, by the words that name them.
const DOCUMENTS: [(&str, &str); 5] = [
    ("docs/design.md", "docs/design.md"),
    ("docs/record.md", "docs/record.md"),
    ("ARCHITECTURE.md", "ARCHITECTURE.md"),
    ("README.md", "README.md"),
    ("README's", "README.md"),
];

fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("the workspace")
        .to_owned()
}

/// The project's own source files: Rust, TOML and scripts.
fn sources(dir: &Path, out: &mut Vec<PathBuf>) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for entry in entries.flatten() {
        let path = entry.path();
        let name = entry.file_name().to_string_lossy().into_owned();
        if path.is_dir() {
            if !["target", ".git", "artifacts", "corpus"].contains(&name.as_str()) {
                sources(&path, out);
            }
        } else if name.ends_with(".rs") || name.ends_with(".toml") || name.ends_with(".sh") {
            out.push(path);
        }
    }
}

/// A heading's words: `#`s, backticks and spaces around taken off.
fn headings(markdown: &str) -> Vec<String> {
    markdown
        .lines()
        .filter(|l| l.starts_with('#'))
        .map(|l| l.trim_start_matches('#').replace('`', "").trim().to_owned())
        .collect()
}

/// GitHub's anchor of a heading.
fn slug(heading: &str) -> String {
    heading
        .to_lowercase()
        .chars()
        .filter(|c| c.is_alphanumeric() || *c == ' ' || *c == '-' || *c == '_')
        .map(|c| if c == ' ' { '-' } else { c })
        .collect()
}

/// The quoted section after a document's name (`, "X"`, ` ("X"`), its
/// words joined across comment lines; or the anchor of `#x`.
fn section_after(rest: &str) -> Option<(String, bool)> {
    if let Some(anchor) = rest.strip_prefix('#') {
        let anchor: String = anchor
            .chars()
            .take_while(|c| c.is_ascii_alphanumeric() || *c == '-' || *c == '_')
            .collect();
        return (!anchor.is_empty()).then_some((anchor, true));
    }
    // The name right before a quote closes a string that holds it.
    if !rest.starts_with([',', ' ', '(']) {
        return None;
    }
    let rest = rest
        .strip_prefix(',')
        .unwrap_or(rest)
        .trim_start_matches(' ');
    let rest = rest.strip_prefix('(').unwrap_or(rest);
    let quoted = rest
        .strip_prefix('"')
        .or_else(|| rest.strip_prefix("\\\""))?;
    let mut words = String::new();
    let mut lines = quoted.split('\n');
    for (n, line) in lines.by_ref().enumerate() {
        let line = if n == 0 {
            line
        } else {
            line.trim_start()
                .trim_start_matches("//!")
                .trim_start_matches("///")
                .trim_start_matches("//")
                .trim_start_matches('#')
                .trim_start()
        };
        if let Some(end) = line.find('"') {
            let end = if line[..end].ends_with('\\') {
                end - 1
            } else {
                end
            };
            words.push_str(&line[..end]);
            return Some((words.replace('`', ""), false));
        }
        if n > 2 {
            return None;
        }
        words.push_str(line);
        words.push(' ');
    }
    None
}

#[test]
fn every_section_the_code_names_is_a_heading_of_its_document() {
    let root = workspace();
    let mut files = Vec::new();
    sources(&root, &mut files);
    let mut checked = 0;
    let mut broken = Vec::new();
    for file in &files {
        let Ok(text) = std::fs::read_to_string(file) else {
            continue;
        };
        for (name, document) in DOCUMENTS {
            for (at, _) in text.match_indices(name) {
                let Some((section, anchor)) = section_after(&text[at + name.len()..]) else {
                    continue;
                };
                let markdown = std::fs::read_to_string(root.join(document))
                    .unwrap_or_else(|e| panic!("{document}: {e}"));
                let found = headings(&markdown).iter().any(|h| {
                    if anchor {
                        slug(h) == section
                    } else {
                        h.strip_prefix(section.as_str())
                            .is_some_and(|after| !after.starts_with(|c: char| c.is_alphanumeric()))
                    }
                });
                checked += 1;
                if !found {
                    let line = text[..at].matches('\n').count() + 1;
                    broken.push(format!(
                        "{}:{line}: {document} has no section {section:?}",
                        file.strip_prefix(&root).unwrap_or(file).display()
                    ));
                }
            }
        }
    }
    assert!(broken.is_empty(), "{}", broken.join("\n"));
    // The references this file was written for are among those checked.
    assert!(checked >= 15, "only {checked} references found");
}

#[test]
fn the_checker_reads_references_as_they_are_written() {
    assert_eq!(
        section_after(r#", "Speed")."#),
        Some(("Speed".to_owned(), false))
    );
    assert_eq!(
        section_after(" (\"Genetic algorithm\", section 2)"),
        Some(("Genetic algorithm".to_owned(), false))
    );
    assert_eq!(
        section_after(", \"Speed and\n//! what it costs\")"),
        Some(("Speed and what it costs".to_owned(), false))
    );
    assert_eq!(
        section_after("#topics and"),
        Some(("topics".to_owned(), true))
    );
    assert_eq!(section_after(" is the design"), None);
    // A string that holds a document's name is no reference.
    assert_eq!(section_after(r#"", "docs/record.md"),"#), None);
    assert_eq!(section_after(r#"")).expect("x")"#), None);
    assert_eq!(slug("Tests and benchmarks"), "tests-and-benchmarks");
    assert_eq!(
        slug("`/run`: `nonaped.v1.Run`".replace('`', "").as_str()),
        "run-nonapedv1run"
    );
}
