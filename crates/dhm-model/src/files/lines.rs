//! Text-line reading and number formatting shared by the file parsers and
//! writers.

#[allow(unused_imports)]
use super::*;

// ---------------------------------------------------------------------------
// Parsing

pub(super) fn read_bytes(path: &Path) -> Result<Vec<u8>, HandModelError> {
    std::fs::read(path).map_err(|e| HandModelError::io(path, e))
}

/// Calls `f(line_number, tokens)` for every non-blank, non-comment line.
pub(super) fn for_each_data_line(
    path: &Path,
    bytes: &[u8],
    mut f: impl FnMut(usize, &[&str]) -> Result<(), HandModelError>,
) -> Result<(), HandModelError> {
    let bytes = bytes.strip_prefix(b"\xEF\xBB\xBF").unwrap_or(bytes);
    let mut tokens: Vec<&str> = Vec::new();
    for (i, raw) in bytes.split(|&b| b == b'\n').enumerate() {
        let line_no = i + 1;
        let text = std::str::from_utf8(raw)
            .map_err(|_| HandModelError::parse(path, line_no, "line is not valid UTF-8"))?;
        let text = text.trim();
        if text.is_empty() || text.starts_with('#') {
            continue;
        }
        tokens.clear();
        tokens.extend(text.split_ascii_whitespace());
        f(line_no, &tokens)?;
    }
    Ok(())
}

/// A finite float, or an error naming `what` (e.g. "weight for b_r_index1").
pub(super) fn parse_finite(
    path: &Path,
    line: usize,
    token: &str,
    what: &dyn Fn() -> String,
) -> Result<f64, HandModelError> {
    match token.parse::<f64>() {
        Ok(x) if x.is_finite() => Ok(x),
        Ok(x) => Err(HandModelError::parse(
            path,
            line,
            format!("{} is {}", what(), describe_non_finite(x)),
        )),
        Err(_) => Err(HandModelError::parse(
            path,
            line,
            format!("{}: `{}` is not a number", what(), clip(token)),
        )),
    }
}

/// A token shortened for messages (garbage can be long).
pub(super) fn clip(token: &str) -> String {
    const MAX: usize = 40;
    if token.chars().count() <= MAX {
        token.to_string()
    } else {
        format!("{}...", token.chars().take(MAX).collect::<String>())
    }
}

/// Shortest decimal that parses back to `x` exactly; exponent form for very
/// small or large magnitudes.
pub(super) fn format_f64(x: f64) -> String {
    let a = x.abs();
    if a != 0.0 && !(1e-5..1e15).contains(&a) {
        format!("{x:e}")
    } else {
        format!("{x}")
    }
}
