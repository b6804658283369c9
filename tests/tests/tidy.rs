//! Tidy checks of the workspace's invariants (see ARCHITECTURE.md), as
//! ordinary tests: dependency direction, no backend choice in libraries, crate
//! docs present, no stubs, no work-log words or issue numbers in docs and code.

use std::path::{Path, PathBuf};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn manifest(krate: &str) -> String {
    std::fs::read_to_string(root().join("crates").join(krate).join("Cargo.toml")).unwrap()
}

/// `dhm-*` crates named in the `[dependencies]` table of a manifest.
fn dhm_dependencies(krate: &str) -> Vec<String> {
    let text = manifest(krate);
    let mut in_deps = false;
    let mut out = Vec::new();
    for line in text.lines() {
        let line = line.trim();
        if line.starts_with('[') {
            in_deps = line == "[dependencies]";
            continue;
        }
        if in_deps && line.starts_with("dhm-") {
            out.push(line.split(['.', ' ', '=']).next().unwrap().to_string());
        }
    }
    out
}

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for entry in std::fs::read_dir(dir).unwrap() {
        let p = entry.unwrap().path();
        if p.is_dir() {
            rust_files(&p, out);
        } else if p.extension().is_some_and(|e| e == "rs") {
            out.push(p);
        }
    }
}

#[test]
fn dependencies_point_down_only() {
    let allowed: &[(&str, &[&str])] = &[
        ("dhm-skin", &[]),
        ("dhm-raster", &[]),
        ("dhm-losses", &[]),
        ("dhm-model", &["dhm-skin"]),
        ("dhm-data", &["dhm-skin", "dhm-model", "dhm-raster"]),
        (
            "dhm-train",
            &[
                "dhm-skin",
                "dhm-model",
                "dhm-raster",
                "dhm-losses",
                "dhm-data",
            ],
        ),
    ];
    for (krate, ok) in allowed {
        for dep in dhm_dependencies(krate) {
            assert!(
                ok.contains(&dep.as_str()),
                "{krate} must not depend on {dep} (see ARCHITECTURE.md invariants)"
            );
        }
    }
}

#[test]
fn library_crates_pick_no_backend() {
    for krate in [
        "dhm-skin",
        "dhm-model",
        "dhm-raster",
        "dhm-losses",
        "dhm-data",
    ] {
        let text = manifest(krate);
        let deps = text.split("[dev-dependencies]").next().unwrap();
        for backend in ["\"flex\"", "\"wgpu\"", "\"ndarray\"", "\"cpu\"", "\"cuda\""] {
            assert!(
                !deps.contains(backend),
                "{krate} enables backend {backend} outside dev-dependencies"
            );
        }
        let mut files = Vec::new();
        rust_files(&root().join("crates").join(krate).join("src"), &mut files);
        for f in files {
            let src = std::fs::read_to_string(&f).unwrap();
            assert!(
                !src.contains("feature = \"wgpu\""),
                "{}: backend cfg in a library crate",
                f.display()
            );
        }
    }
}

#[test]
fn every_crate_opens_with_a_doc_paragraph_and_has_no_stubs() {
    let mut files = Vec::new();
    for krate in [
        "dhm-skin",
        "dhm-model",
        "dhm-raster",
        "dhm-losses",
        "dhm-data",
        "dhm-train",
    ] {
        let lib = root().join("crates").join(krate).join("src/lib.rs");
        let src = std::fs::read_to_string(&lib).unwrap();
        assert!(
            src.trim_start().starts_with("//!"),
            "{} must open with a //! paragraph",
            lib.display()
        );
        rust_files(&root().join("crates").join(krate).join("src"), &mut files);
    }
    rust_files(&root().join("xtask/src"), &mut files);
    for f in files {
        let src = std::fs::read_to_string(&f).unwrap();
        for stub in [concat!("todo", "!("), concat!("unimplemented", "!(")] {
            assert!(
                !src.contains(stub),
                "{}: contains a stub ({stub})",
                f.display()
            );
        }
    }
}

/// The math crates do no file I/O outside their tests, and every file
/// write of the workspace goes through `dhm_model::atomic::write_atomic`.
#[test]
fn math_crates_do_no_file_io_and_writes_are_atomic() {
    let library_lines = |f: &Path| -> Vec<(usize, String)> {
        let src = std::fs::read_to_string(f).unwrap();
        let name = f.file_name().unwrap().to_string_lossy().into_owned();
        if name == "tests.rs"
            || name == "test_util.rs"
            || f.components().any(|c| c.as_os_str() == "tests")
        {
            return Vec::new();
        }
        src.lines()
            .take_while(|l| !l.trim_start().starts_with("#[cfg(test)]"))
            .enumerate()
            .map(|(i, l)| (i + 1, l.to_string()))
            .collect()
    };
    for krate in ["dhm-skin", "dhm-raster", "dhm-losses"] {
        let mut files = Vec::new();
        rust_files(&root().join("crates").join(krate).join("src"), &mut files);
        for f in &files {
            for (n, l) in library_lines(f) {
                assert!(
                    !l.contains("std::fs") && !l.contains("File::"),
                    "{}:{n}: {krate} does no file I/O (ARCHITECTURE.md): {l}",
                    f.display()
                );
            }
        }
    }
    let mut files = Vec::new();
    for krate in ["dhm-model", "dhm-data", "dhm-train"] {
        rust_files(&root().join("crates").join(krate).join("src"), &mut files);
    }
    rust_files(&root().join("xtask/src"), &mut files);
    for f in &files {
        if f.ends_with("dhm-model/src/atomic.rs") {
            continue;
        }
        for (n, l) in library_lines(f) {
            for call in ["fs::write(", "File::create(", "OpenOptions::new("] {
                assert!(
                    !l.contains(call),
                    "{}:{n}: writes a file without dhm_model::atomic::write_atomic: {l}",
                    f.display()
                );
            }
        }
    }
}

/// The command modules of dhm-train do not import each other
/// (ARCHITECTURE.md): what two commands share has a module of its own.
#[test]
fn command_modules_do_not_import_each_other() {
    let dir = root().join("crates/dhm-train/src");
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        let name = path.file_name().unwrap().to_string_lossy().into_owned();
        if !name.ends_with("_cmd.rs") {
            continue;
        }
        let src = std::fs::read_to_string(&path).unwrap();
        for (n, line) in src.lines().enumerate() {
            if let Some(at) = line.find("crate::") {
                let rest = &line[at + "crate::".len()..];
                let module: String = rest
                    .chars()
                    .take_while(|c| c.is_alphanumeric() || *c == '_')
                    .collect();
                assert!(
                    !module.ends_with("_cmd"),
                    "{name}:{}: imports the command module {module}",
                    n + 1
                );
            }
        }
    }
}

/// Tests make their scratch directories with `tempfile` (unique, removed on
/// drop); the system temp folder is named only where a command needs a
/// fallback location of its own.
#[test]
fn scratch_directories_come_from_tempfile() {
    let allowed = [
        "crates/dhm-model/src/bundled.rs",
        "xtask/src/ci.rs",
        "xtask/src/device_kit.rs",
    ];
    let mut files = Vec::new();
    for dir in ["crates", "tests", "xtask"] {
        rust_files(&root().join(dir), &mut files);
    }
    let needle = concat!("env::", "temp_dir()");
    for f in files {
        let rel = f
            .strip_prefix(root())
            .unwrap()
            .to_string_lossy()
            .replace('\\', "/");
        if rel.contains("/target/") {
            continue;
        }
        let src = std::fs::read_to_string(&f).unwrap();
        let count = src.matches(needle).count();
        if allowed.contains(&rel.as_str()) {
            assert!(count <= 1, "{rel}: {count} uses of the system temp folder");
        } else {
            assert_eq!(count, 0, "{rel}: use tempfile for scratch directories");
        }
    }
}

/// dhm-losses keeps its own copy of the reference hierarchy (it must not
/// depend on dhm-skin); the copies must agree.
#[test]
fn the_skeleton_copies_agree() {
    assert_eq!(
        dhm_losses::skeleton::dhm_parents(),
        dhm_skin::REFERENCE_PARENTS
    );
}

/// Files under `dir` (recursively, build output skipped) whose name ends in
/// `.{ext}`.
/// The modules a file declares `pub`, and the first path segment of each
/// of its `pub use` items (multi-line `pub use` blocks included).
fn public_modules_and_reexports(text: &str) -> (Vec<String>, Vec<String>) {
    let (mut modules, mut reexports) = (Vec::new(), Vec::new());
    for line in text.lines() {
        let line = line.trim();
        if let Some(rest) = line.strip_prefix("pub mod ") {
            modules.push(rest.trim_end_matches([';', ' ', '{']).to_string());
        } else if let Some(rest) = line.strip_prefix("pub use ") {
            let first = rest.split("::").next().unwrap_or("").trim();
            reexports.push(first.trim_end_matches(';').to_string());
        }
    }
    (modules, reexports)
}

#[test]
fn every_public_item_has_one_path() {
    // A module is either public (its items are reached through it) or
    // private and re-exported by its parent, never both; and no crate
    // re-exports another crate's items.
    let mut files = Vec::new();
    rust_files(&root().join("crates"), &mut files);
    let mut checked = 0;
    for f in &files {
        let text = std::fs::read_to_string(f).unwrap();
        let (modules, reexports) = public_modules_and_reexports(&text);
        for r in &reexports {
            assert!(
                !modules.contains(r),
                "{}: `pub mod {r}` is also re-exported (`pub use {r}::...`): two paths to one item",
                f.display()
            );
            assert!(
                !(r.starts_with("dhm_")
                    || r == "burn"
                    || r == "glam"
                    || r == "crate"
                    || r == "super"),
                "{}: `pub use {r}::...` gives another module's items a second path",
                f.display()
            );
        }
        checked += reexports.len();
    }
    assert!(
        checked > 30,
        "only {checked} re-exports found: is the scan broken?"
    );
    let (m, r) = public_modules_and_reexports(
        "pub mod a;\nmod b;\npub use b::X;\npub use a::{\n    Y,\n};\n",
    );
    assert_eq!(
        (m, r),
        (
            vec!["a".to_string()],
            vec!["b".to_string(), "a".to_string()]
        )
    );
}

fn files_with_extension(dir: &Path, ext: &str, out: &mut Vec<PathBuf>) {
    for entry in std::fs::read_dir(dir).unwrap() {
        let p = entry.unwrap().path();
        if p.is_dir() {
            if p.file_name().is_some_and(|n| n != "target") {
                files_with_extension(&p, ext, out);
            }
        } else if p.extension().is_some_and(|e| e == ext) {
            out.push(p);
        }
    }
}

/// Whether `line` holds `word` (lower-case ASCII), or its plural in `s`, as a
/// word of its own, ignoring case.
fn has_word(line: &str, word: &str) -> bool {
    let lower = line.to_ascii_lowercase();
    let b = lower.as_bytes();
    let is_word = |c: u8| c.is_ascii_alphanumeric() || c == b'_';
    let mut from = 0;
    while let Some(i) = lower[from..].find(word) {
        let start = from + i;
        let mut end = start + word.len();
        if b.get(end) == Some(&b's') {
            end += 1;
        }
        let before = start == 0 || !is_word(b[start - 1]);
        let after = end == b.len() || !is_word(b[end]);
        if before && after {
            return true;
        }
        from = start + 1;
    }
    false
}

/// Whether `line` refers to an issue by number: a `#` and a digit after a
/// space or an opening parenthesis, or the word "issue" (or "issues") and
/// then a space and a digit. Rust attributes (`#[`) and markdown headings
/// (`# `) are not followed by a digit.
fn has_issue_number(line: &str) -> bool {
    let b = line.as_bytes();
    let hash = b
        .windows(3)
        .any(|w| matches!(w[0], b' ' | b'(') && w[1] == b'#' && w[2].is_ascii_digit());
    let lower = line.to_ascii_lowercase();
    let word = lower.match_indices("issue").any(|(i, _)| {
        let rest = lower[i + "issue".len()..].trim_start_matches('s');
        let before = i == 0 || !lower.as_bytes()[i - 1].is_ascii_alphanumeric();
        before
            && rest.starts_with(' ')
            && rest[1..].starts_with(|c: char| c.is_ascii_digit() || c == '#')
    });
    hash || word
}

/// The docs and the code say what is, not when or in which round of work it
/// came to be: the README, ARCHITECTURE.md, every markdown file under
/// `docs/` and every Rust file under `crates/`, `tests/` and `xtask/` are
/// free of the word below (a word of its own, any case) and of issue
/// numbers. Findings go to `docs/experiments.md`, speed to
/// `docs/benchmarks.md`, stated as findings.
#[test]
fn docs_and_code_carry_no_work_log_words_or_issue_numbers() {
    // Spelled in two pieces so that this file passes its own check.
    let work_log_word = concat!("sess", "ion");
    // Exact line fragments that may use the word (e.g. an external API's
    // name), each with a comment saying why. None is needed today.
    let allowed: &[&str] = &[];
    let root = root();
    let mut files = vec![root.join("README.md"), root.join("ARCHITECTURE.md")];
    files_with_extension(&root.join("docs"), "md", &mut files);
    for dir in ["crates", "tests", "xtask"] {
        files_with_extension(&root.join(dir), "rs", &mut files);
    }
    let mut hits = Vec::new();
    for f in &files {
        let text = std::fs::read_to_string(f).unwrap();
        let name = f.strip_prefix(&root).unwrap_or(f).display().to_string();
        for (n, line) in text.lines().enumerate() {
            if allowed.iter().any(|a| line.contains(a)) {
                continue;
            }
            if has_word(line, work_log_word) {
                hits.push(format!(
                    "{name}:{}: the word `{work_log_word}`: {line}",
                    n + 1
                ));
            }
            if has_issue_number(line) {
                hits.push(format!("{name}:{}: an issue number: {line}", n + 1));
            }
        }
    }
    assert!(
        hits.is_empty(),
        "state findings, not the history of the work:\n{}",
        hits.join("\n")
    );
}

#[test]
fn the_work_log_scan_finds_what_it_should() {
    // Built from pieces so that this file passes the scan above.
    let word = concat!("sess", "ion");
    let capital = concat!("Sess", "ion");
    for hit in [
        format!("In {capital} 5 we"),
        format!("{word}s 6, 7"),
        format!("({word}-10 runs)"),
        format!("this {word}'s build"),
    ] {
        assert!(has_word(&hit, word), "{hit}");
    }
    for miss in ["obsessional", "a_session_id", "lease of the device"] {
        assert!(!has_word(miss, word), "{miss}");
    }
    let h = '#';
    for hit in [
        format!("see issue {h}12"),
        format!("fixed ({h}3)"),
        format!("issue {}", 5),
        format!("Issues {} and 6", 2),
    ] {
        assert!(has_issue_number(&hit), "{hit}");
    }
    for miss in [
        "#[derive(Debug)]",
        "## Heading",
        "# 1. numbered heading",
        "colour \"#1f77b4\"",
        "r#\"raw\"#",
        "the issue's target",
        "issue tracker",
    ] {
        assert!(!has_issue_number(miss), "{miss}");
    }
}
