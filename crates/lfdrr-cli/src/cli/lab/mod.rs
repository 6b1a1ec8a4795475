//! The lab commands: `bench` (speed against error), `profile` (where the time goes) and
//! `experiment` (view dependence, registration), which write reports rather than DRRs.

pub mod bench;
pub mod bench_poly;
pub mod experiment;
pub mod experiment_registration;
pub mod experiment_registration_report;
pub mod profile;

/// A report's first line: the command line that wrote it, when (UTC) and which build
/// (`lfdrr --version`), so that regenerating the report replaces every word of it.
pub fn written_by() -> String {
    let args: Vec<String> = std::env::args().skip(1).collect();
    format!(
        "Written by `lfdrr {}` on {} (lfdrr {})",
        args.join(" "),
        utc_now(),
        crate::cli::VERSION
    )
}

/// The current time as `YYYY-MM-DD HH:MM UTC`.
fn utc_now() -> String {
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

#[cfg(test)]
mod tests {
    #[test]
    fn a_report_names_its_command_date_and_build() {
        let w = super::written_by();
        assert!(w.starts_with("Written by `lfdrr "), "{w}");
        assert!(w.contains(" UTC (lfdrr "), "{w}");
        let date = w.split(" on ").nth(1).unwrap();
        let year: i32 = date[..4].parse().unwrap();
        assert!((2024..2200).contains(&year), "{w}");
        assert_eq!(&date[4..5], "-");
    }
}
