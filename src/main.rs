//! The `cmm-accuracy` binary: see `cmm-accuracy --help`.

use clap::Parser;

fn main() -> std::process::ExitCode {
    let cli = cmm_accuracy::cli::Cli::parse();
    match cmm_accuracy::cli::run(cli) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("error: {err}");
            std::process::ExitCode::FAILURE
        }
    }
}
