//! Repository checks run as tests (the rust-analyzer `tidy` pattern): the promises of
//! README.md, .ci/run and ARCHITECTURE.md are kept by the files themselves.

use std::path::{Path, PathBuf};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn read(path: &Path) -> String {
    std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// The shell commands in the README's fenced `sh` blocks.
fn readme_commands() -> Vec<String> {
    let readme = read(&root().join("README.md"));
    let mut out = Vec::new();
    let mut inside = false;
    for line in readme.lines() {
        if line.trim_start().starts_with("```") {
            inside = line.trim() == "```sh";
            continue;
        }
        if inside && !line.trim().is_empty() {
            out.push(line.trim().to_string());
        }
    }
    out
}

#[test]
fn ci_runs_exactly_the_readme_test_command() {
    let commands = readme_commands();
    let test_cmd = commands
        .iter()
        .find(|c| c.starts_with("cargo test"))
        .expect("README has a `cargo test` command");
    assert!(
        commands.iter().any(|c| c == "cargo xtask train-radar"),
        "README must give `cargo xtask train-radar` as the main job: {commands:?}"
    );
    let ci = read(&root().join(".ci/run"));
    let ci_commands: Vec<&str> = ci
        .lines()
        .map(str::trim)
        .filter(|l| l.starts_with("cargo "))
        .collect();
    assert_eq!(
        ci_commands,
        [test_cmd.as_str()],
        ".ci/run must run the README's test command"
    );
}

/// `[dependencies]` package names of a crate manifest (workspace-style `x.workspace = true`
/// or `x = ...` lines).
fn dependencies(manifest: &Path) -> Vec<String> {
    let text = read(manifest);
    let mut out = Vec::new();
    let mut section = String::new();
    for line in text.lines().map(str::trim) {
        if line.starts_with('[') {
            section = line.to_string();
            continue;
        }
        if section == "[dependencies]" && !line.starts_with('#') {
            if let Some(name) = line.split(['=', '.']).next() {
                let name = name.trim();
                if !name.is_empty() {
                    out.push(name.to_string());
                }
            }
        }
    }
    out
}

fn crates() -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(root().join("crates"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| root().join("crates").join(n).join("Cargo.toml").is_file())
        .collect();
    names.sort();
    names
}

#[test]
fn architecture_lists_every_crate() {
    let arch = read(&root().join("ARCHITECTURE.md"));
    for name in crates() {
        assert!(
            arch.contains(&format!("| `{name}` |")),
            "ARCHITECTURE.md has no row for crate `{name}`"
        );
    }
}

#[test]
fn dependency_rules_of_architecture_hold() {
    for name in crates() {
        let deps = dependencies(&root().join("crates").join(&name).join("Cargo.toml"));
        // Readers, preprocessing, simulator and retrieval never see candle.
        if ["datasets", "polar", "sim", "retrieval"].contains(&name.as_str()) {
            assert!(
                !deps.iter().any(|d| d.starts_with("candle")),
                "crate `{name}` must not depend on candle: {deps:?}"
            );
            assert!(
                !deps.iter().any(|d| d.starts_with("radarloc-")),
                "crate `{name}` must not depend on other project crates: {deps:?}"
            );
        }
        // Only xtask (and the umbrella) may depend on experiments; anyhow stays out of libraries.
        assert!(
            !deps.iter().any(|d| d == "radarloc-experiments"),
            "crate `{name}` must not depend on radarloc-experiments"
        );
        assert!(
            !deps.iter().any(|d| d == "anyhow"),
            "library crate `{name}` must use its thiserror enum, not anyhow: {deps:?}"
        );
    }
}

#[test]
fn generated_data_and_runs_are_ignored() {
    let ignore = read(&root().join(".gitignore"));
    for entry in ["/target", "/runs", "/data"] {
        assert!(
            ignore.lines().any(|l| l.trim() == entry),
            ".gitignore lacks {entry}"
        );
    }
}

/// The user-facing documents point only at files of the repository: the paper's facts live
/// in `docs/`, and the fixture folders are named by their lookup (`radarloc-fixtures`).
#[test]
fn docs_do_not_point_outside_the_repository() {
    let mut docs: Vec<PathBuf> = ["README.md", "ARCHITECTURE.md", "BENCHMARKS.md"]
        .iter()
        .map(|f| root().join(f))
        .collect();
    let mut in_docs: Vec<PathBuf> = std::fs::read_dir(root().join("docs"))
        .expect("docs/ exists")
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "md"))
        .collect();
    in_docs.sort();
    assert!(
        in_docs.iter().any(|p| p.ends_with("paper.md")),
        "docs/paper.md holds the paper's protocol and figures"
    );
    docs.extend(in_docs);
    for doc in docs {
        let text = read(&doc);
        for (i, line) in text.lines().enumerate() {
            assert!(
                !line.contains("../shared"),
                "{}:{}: points outside the repository: {line}",
                doc.display(),
                i + 1
            );
        }
    }
}
