//! Tidy checks of the workspace's invariants (see ARCHITECTURE.md), as
//! ordinary tests: dependency direction, no backend choice in libraries, crate
//! docs present, no stubs.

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

/// dhm-losses keeps its own copy of the reference hierarchy (it must not
/// depend on dhm-skin); the copies must agree.
#[test]
fn the_skeleton_copies_agree() {
    assert_eq!(
        dhm_losses::skeleton::dhm_parents(),
        dhm_skin::skeleton::REFERENCE_PARENTS
    );
    assert_eq!(
        dhm_model::files::REFERENCE_PARENTS,
        dhm_skin::skeleton::REFERENCE_PARENTS
    );
}
