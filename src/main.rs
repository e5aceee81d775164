use std::process::ExitCode;

use clap::Parser;

fn main() -> ExitCode {
    let cli = seqattack::cli::Cli::parse();
    match seqattack::cli::run(cli) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}
