//! Errors of the hand-model files.
//!
//! Every error names the file that holds the offending data; parse errors and
//! most validation errors of a model read from disk also name the 1-based
//! line, so a message reads like
//! `hand_model/skinning_weight.txt:17: weight for b_r_index1 is NaN`.

use std::fmt;
use std::path::{Path, PathBuf};

/// An error reading, validating or writing a hand model in the reference
/// on-disk format (see [`crate::files`]).
#[derive(Debug, thiserror::Error)]
pub enum HandModelError {
    /// The file could not be opened, read, written or renamed.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file (or directory) the operation was about.
        path: PathBuf,
        /// The underlying I/O error.
        #[source]
        source: std::io::Error,
    },
    /// A line of the file does not follow the format.
    #[error("{}:{line}: {message}", path.display())]
    Parse {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// What is wrong, naming the field.
        message: String,
    },
    /// The data parses but breaks an invariant of the model (wrong skeleton,
    /// weights not summing to one, non-rigid matrix, ...).
    #[error("{}: {message}", Location { path, line: *line })]
    Invalid {
        /// The file that holds the offending data. For a model validated in
        /// memory (not read from disk) this is the bare file name, e.g.
        /// `skinning_weight.txt`.
        path: PathBuf,
        /// 1-based line of the offending data, when the model was read from
        /// disk and the problem belongs to one line.
        line: Option<usize>,
        /// What is wrong.
        message: String,
    },
}

impl HandModelError {
    /// The file the error is about.
    pub fn path(&self) -> &Path {
        match self {
            Self::Io { path, .. } | Self::Parse { path, .. } | Self::Invalid { path, .. } => path,
        }
    }

    /// The 1-based line the error is about, where there is one.
    pub fn line(&self) -> Option<usize> {
        match self {
            Self::Io { .. } => None,
            Self::Parse { line, .. } => Some(*line),
            Self::Invalid { line, .. } => *line,
        }
    }

    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self::Io {
            path: path.into(),
            source,
        }
    }

    pub(crate) fn parse(path: &Path, line: usize, message: impl Into<String>) -> Self {
        Self::Parse {
            path: path.to_path_buf(),
            line,
            message: message.into(),
        }
    }

    pub(crate) fn invalid(path: &Path, line: Option<usize>, message: impl Into<String>) -> Self {
        Self::Invalid {
            path: path.to_path_buf(),
            line,
            message: message.into(),
        }
    }
}

/// `path` or `path:line`, for messages.
struct Location<'a> {
    path: &'a Path,
    line: Option<usize>,
}

impl fmt::Display for Location<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.line {
            Some(line) => write!(f, "{}:{line}", self.path.display()),
            None => write!(f, "{}", self.path.display()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn messages_name_file_and_line() {
        let e = HandModelError::parse(
            Path::new("m/skinning_weight.txt"),
            17,
            "weight for b_r_index1 is NaN",
        );
        assert_eq!(
            e.to_string(),
            "m/skinning_weight.txt:17: weight for b_r_index1 is NaN"
        );
        assert_eq!(e.line(), Some(17));

        let e = HandModelError::invalid(Path::new("skeleton.txt"), None, "expected 22 joints");
        assert_eq!(e.to_string(), "skeleton.txt: expected 22 joints");
        let e = HandModelError::invalid(Path::new("skeleton.txt"), Some(3), "cycle");
        assert_eq!(e.to_string(), "skeleton.txt:3: cycle");
        assert_eq!(e.path(), Path::new("skeleton.txt"));

        let e = HandModelError::io(
            "m/hand.obj",
            std::io::Error::new(std::io::ErrorKind::NotFound, "not found"),
        );
        assert!(e.to_string().starts_with("m/hand.obj: "));
        assert_eq!(e.line(), None);
    }
}
