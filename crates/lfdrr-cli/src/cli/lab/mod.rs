//! The lab commands: `bench` (speed against error), `profile` (where the time goes) and
//! `experiment` (view dependence, registration), which write reports rather than DRRs.

pub mod bench;
pub mod bench_poly;
pub mod experiment;
pub mod profile;

/// A report's first line: the command line that wrote it, when (UTC) and which build
/// (`lfdrr --version`), so that regenerating the report replaces every word of it.
pub fn written_by() -> String {
    let args: Vec<String> = std::env::args().skip(1).collect();
    format!(
        "Written by `lfdrr {}` on {} (lfdrr {})",
        args.join(" "),
        lfdrr::experiment::utc_now(),
        crate::cli::VERSION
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
