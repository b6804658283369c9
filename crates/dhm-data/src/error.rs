//! The one error type of this crate.

use std::path::{Path, PathBuf};

/// Every I/O or format error of the readers and writers.
///
/// Each variant names the file; text formats also name the 1-based line and
/// the field that was wrong.
#[derive(Debug, thiserror::Error)]
pub enum DataError {
    /// The operating system refused to read, write or list a path.
    #[error("{path}: {source}")]
    Io {
        /// The file or directory.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// A text file has a bad or missing value.
    #[error("{path}:{line}: field `{field}`: {message}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// 1-based line number (0 when the problem is the end of the file).
        line: usize,
        /// Which field was wrong.
        field: String,
        /// What was wrong.
        message: String,
    },
    /// A binary file is malformed at a byte offset.
    #[error("{path}: byte {offset}: {message}")]
    Binary {
        /// The file.
        path: PathBuf,
        /// Byte offset of the problem.
        offset: usize,
        /// What was wrong.
        message: String,
    },
    /// A value is well-formed but not acceptable (e.g. a NaN depth).
    #[error("{path}: field `{field}`: {message}")]
    Invalid {
        /// The file (or directory).
        path: PathBuf,
        /// Which field was wrong.
        field: String,
        /// What was wrong.
        message: String,
    },
}

impl DataError {
    pub(crate) fn io(path: &Path, source: std::io::Error) -> Self {
        Self::Io {
            path: path.to_path_buf(),
            source,
        }
    }

    pub(crate) fn parse(path: &Path, line: usize, field: &str, message: impl Into<String>) -> Self {
        Self::Parse {
            path: path.to_path_buf(),
            line,
            field: field.to_string(),
            message: message.into(),
        }
    }

    pub(crate) fn binary(path: &Path, offset: usize, message: impl Into<String>) -> Self {
        Self::Binary {
            path: path.to_path_buf(),
            offset,
            message: message.into(),
        }
    }

    pub(crate) fn invalid(path: &Path, field: &str, message: impl Into<String>) -> Self {
        Self::Invalid {
            path: path.to_path_buf(),
            field: field.to_string(),
            message: message.into(),
        }
    }
}

/// Reads a whole file, mapping the error to [`DataError::Io`].
pub(crate) fn read_bytes(path: &Path) -> Result<Vec<u8>, DataError> {
    std::fs::read(path).map_err(|e| DataError::io(path, e))
}

/// Reads a whole UTF-8 text file.
pub(crate) fn read_text(path: &Path) -> Result<String, DataError> {
    let bytes = read_bytes(path)?;
    String::from_utf8(bytes).map_err(|e| {
        let line = 1 + e.as_bytes()[..e.utf8_error().valid_up_to()]
            .iter()
            .filter(|&&b| b == b'\n')
            .count();
        DataError::parse(path, line, "text", "not valid UTF-8")
    })
}

/// Writes a whole file.
pub(crate) fn write_bytes(path: &Path, bytes: &[u8]) -> Result<(), DataError> {
    // Temp file + rename: a crash never leaves a half-written file.
    dhm_model::atomic::write_atomic(path, bytes).map_err(|e| DataError::io(path, e))
}

/// Parses one finite float of a text file.
pub(crate) fn parse_f64(
    path: &Path,
    line: usize,
    field: &str,
    token: Option<&str>,
) -> Result<f64, DataError> {
    let token = token.ok_or_else(|| DataError::parse(path, line, field, "missing value"))?;
    let value: f64 = token
        .parse()
        .map_err(|_| DataError::parse(path, line, field, format!("`{token}` is not a number")))?;
    if !value.is_finite() {
        return Err(DataError::parse(
            path,
            line,
            field,
            format!("`{token}` is not finite"),
        ));
    }
    Ok(value)
}
