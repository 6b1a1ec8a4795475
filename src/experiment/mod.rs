//! The experiments behind the reports in `docs/results/`, as library functions: the CLI's
//! `lfdrr experiment` and Python's `lfdrr.experiments` both call [`registration::run`] and
//! [`view_dependence::run`] with a [`registration::Config`] or [`view_dependence::Config`]
//! (the options, checked here once) and [`Hooks`] (where their progress lines go, a bake's
//! progress callback, and a token that stops them).

pub mod registration;
pub mod view_dependence;

use std::sync::Arc;

use crate::cancel::Cancel;
use crate::lightfield::bake::Progress;

/// How an experiment reports and stops: its progress lines (one per step: a bake, a method's
/// registrations), a bake's progress callback, and a token checked between registrations and
/// bake blocks.
#[derive(Clone)]
pub struct Hooks {
    pub log: Arc<dyn Fn(&str) + Send + Sync>,
    pub progress: Progress,
    pub cancel: Cancel,
}

impl Default for Hooks {
    /// Progress lines to the `tracing` log at INFO, no bake callback, never cancelled.
    fn default() -> Self {
        Hooks {
            log: Arc::new(|line| tracing::info!("{line}")),
            progress: Progress::default(),
            cancel: Cancel::default(),
        }
    }
}

impl Hooks {
    /// Tells the caller one progress line.
    pub fn say(&self, line: impl AsRef<str>) {
        (self.log)(line.as_ref())
    }
}

/// A comma-separated option, each item parsed by `parse`.
pub(crate) fn list<T>(
    s: &str,
    parse: impl FnMut(&str) -> crate::Result<T>,
) -> crate::Result<Vec<T>> {
    s.split(',').map(str::trim).map(parse).collect()
}

/// Deserializes an option from its text by `FromStr` (the words the CLI takes).
pub(crate) fn parsed<'de, D, T>(d: D) -> Result<T, D::Error>
where
    D: serde::Deserializer<'de>,
    T: std::str::FromStr,
    T::Err: std::fmt::Display,
{
    let s = <String as serde::Deserialize>::deserialize(d)?;
    s.parse().map_err(serde::de::Error::custom)
}

/// A report's first line: `command` wrote it, now (UTC), with this build of the library.
pub fn written_by(command: &str) -> String {
    format!(
        "Written by `{command}` on {} (lfdrr {})",
        utc_now(),
        env!("CARGO_PKG_VERSION")
    )
}

/// The current time as `YYYY-MM-DD HH:MM UTC`.
pub fn utc_now() -> String {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    let (days, rem) = ((secs / 86_400) as i64, secs % 86_400);
    // Days since 1970-01-01 to a civil date (H. Hinnant's algorithm).
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    format!(
        "{year:04}-{month:02}-{day:02} {:02}:{:02} UTC",
        rem / 3600,
        rem % 3600 / 60
    )
}

/// Writes a report's Markdown `md` to `out` and its `csv` to `csv_path`, each whole or not at
/// all, creating their folders.
pub fn write_report(
    out: &std::path::Path,
    md: &str,
    csv_path: &std::path::Path,
    csv: &str,
) -> crate::Result<()> {
    for p in [out, csv_path] {
        if let Some(dir) = p.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(|e| crate::Error::io(dir, e))?;
        }
    }
    crate::output::write_atomic(out, md.as_bytes())?;
    crate::output::write_atomic(csv_path, csv.as_bytes())
}
