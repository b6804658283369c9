//! Helpers shared by the hand-model file tests: line edits of written files.

#![allow(dead_code)]

use std::path::Path;

use dhm_model::HandModelError;

pub fn read_text(dir: &Path, file: &str) -> String {
    std::fs::read_to_string(dir.join(file)).unwrap()
}

pub fn write_text(dir: &Path, file: &str, text: &str) {
    std::fs::write(dir.join(file), text).unwrap();
}

/// 1-based number of the first line starting with `prefix`.
pub fn line_starting_with(dir: &Path, file: &str, prefix: &str) -> usize {
    read_text(dir, file)
        .lines()
        .position(|l| l.starts_with(prefix))
        .unwrap_or_else(|| panic!("no line of {file} starts with {prefix:?}"))
        + 1
}

/// Replace 1-based line `line` of `file` by `f(old line)`.
pub fn edit_line(dir: &Path, file: &str, line: usize, f: impl FnOnce(&str) -> String) {
    let text = read_text(dir, file);
    let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
    lines[line - 1] = f(&lines[line - 1]);
    write_text(dir, file, &(lines.join("\n") + "\n"));
}

/// Replace whitespace-separated field `k` (0-based) of a line.
pub fn replace_field(line: &str, k: usize, value: &str) -> String {
    let mut fields: Vec<&str> = line.split_whitespace().collect();
    fields[k] = value;
    fields.join(" ")
}

/// Asserts the error is about `file` (path ends with it), at `line`, and
/// its message contains `needle`.
pub fn assert_error(e: &HandModelError, file: &str, line: Option<usize>, needle: &str) {
    assert!(
        e.path().ends_with(file),
        "error should name {file}, got {e}"
    );
    assert_eq!(e.line(), line, "wrong line in {e}");
    let text = e.to_string();
    assert!(text.contains(needle), "{text:?} should contain {needle:?}");
    if let Some(line) = line {
        assert!(
            text.contains(&format!("{file}:{line}: ")),
            "{text:?} should start with {file}:{line}"
        );
    }
}
