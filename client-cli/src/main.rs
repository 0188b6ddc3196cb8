//! `pendulab`: the command line of the pendulab remote lab (offline, and against a server).

use std::process::ExitCode;

use clap::Parser;

fn main() -> ExitCode {
    let cli = pendulab_cli::args::Cli::parse();
    match pendulab_cli::run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) if e.is_broken_pipe() => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("pendulab: error: {e}");
            ExitCode::from(e.exit_code())
        }
    }
}
