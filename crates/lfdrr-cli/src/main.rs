//! The `lfdrr` command line: info, demo, render, register, bench, profile, space, plan, bake,
//! experiment, serve (see `lfdrr --help`). Creates the GPU device (library code only borrows it)
//! and turns library errors into messages.

mod cli;

use clap::Parser;

fn main() -> std::process::ExitCode {
    // Before any thread starts: keeps Mesa's XDG_RUNTIME_DIR complaint out of the output.
    lfdrr::gpu::context::quiet_headless_runtime_dir();
    let args = cli::Cli::parse();
    let filter = tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| {
        tracing_subscriber::EnvFilter::new(
            "lfdrr=info,lfdrr_service=info,wgpu_core=warn,wgpu_hal=error",
        )
    });
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_target(false)
        .init();
    match cli::run(args) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
