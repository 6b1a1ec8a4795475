//! The library's error type: every failure names the file, pose or bound that was wrong.

use std::path::PathBuf;

/// Everything the library can refuse, with enough context to act on it.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// An I/O failure on a named file.
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A file that exists but cannot be understood (truncated, wrong magic, bad header...).
    #[error("{path}: {reason}")]
    Format { path: PathBuf, reason: String },
    /// A volume whose geometry or values are unusable (zero spacing, NaN voxels, empty dims...).
    #[error("invalid volume{}: {reason}", source_suffix(.path))]
    InvalidVolume {
        path: Option<PathBuf>,
        reason: String,
    },
    /// A geometry / request parameter out of range (negative SAD, zero pixels, NaN pose...).
    #[error("invalid parameter `{name}`: {reason}")]
    InvalidParameter { name: &'static str, reason: String },
    /// A request over a configured limit (poses per request, pixels in all): the service
    /// answers 413.
    #[error("over the limit of `{name}`: {reason}")]
    OverLimit { name: &'static str, reason: String },
    /// A pose or detector a light field cannot serve (names the violated bound).
    #[error("outside the light field's projection space: {0}")]
    OutsideSpace(String),
    /// Rendering read outside the stored light field (a coverage bug; never expected).
    #[error("coverage failure: {0}")]
    Coverage(String),
    /// No usable GPU adapter, or the device refused a request.
    #[error("GPU: {0}")]
    Gpu(String),
    /// The GPU did not finish within the readback timeout (a hung or very slow device): the
    /// DRR service counts these apart and reports itself unhealthy until the device answers.
    #[error("GPU timeout: {0}")]
    GpuTimeout(String),
    /// A request that exceeds what the device can do (texture size, buffer size...).
    #[error("device limit: {0}")]
    DeviceLimit(String),
    /// Work stopped before its end: cancelled by its caller (Ctrl-C, a client gone) or past its
    /// deadline ([`crate::cancel::Cancel`]). Nothing half-done is kept.
    #[error("cancelled: {0}")]
    Cancelled(String),
}

fn source_suffix(path: &Option<PathBuf>) -> String {
    match path {
        Some(p) => format!(" ({})", p.display()),
        None => String::new(),
    }
}

impl Error {
    /// Shorthand for a [`Error::Format`] on `path`.
    pub fn format(path: impl Into<PathBuf>, reason: impl Into<String>) -> Self {
        Error::Format {
            path: path.into(),
            reason: reason.into(),
        }
    }
    /// Shorthand for an [`Error::Io`] on `path`.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io {
            path: path.into(),
            source,
        }
    }
    /// Shorthand for an [`Error::InvalidParameter`].
    pub fn param(name: &'static str, reason: impl Into<String>) -> Self {
        Error::InvalidParameter {
            name,
            reason: reason.into(),
        }
    }

    /// Refuses `value` of parameter `name` unless it is finite and > 0: "`{value} {unit}`: must
    /// be > 0" (no unit when `unit` is empty).
    pub fn positive<T>(name: &'static str, value: T, unit: &str) -> Result<()>
    where
        T: Into<f64> + Copy + std::fmt::Display,
    {
        let v: f64 = value.into();
        if v.is_finite() && v > 0.0 {
            return Ok(());
        }
        let unit = if unit.is_empty() {
            String::new()
        } else {
            format!(" {unit}")
        };
        Err(Error::param(name, format!("{value}{unit}: must be > 0")))
    }
}

pub type Result<T, E = Error> = std::result::Result<T, E>;
