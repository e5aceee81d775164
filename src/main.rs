use std::process::ExitCode;

use clap::Parser;

fn main() -> ExitCode {
    // Paths and values end up in UTF-8 configs, logs and scripts: an argument that is not
    // UTF-8 is refused by position here, rather than reported later as a missing file.
    if let Some((i, a)) = std::env::args_os()
        .enumerate()
        .skip(1)
        .find(|(_, a)| a.to_str().is_none())
    {
        eprintln!(
            "error: argument {i} ({}) is not valid UTF-8; seqattack needs UTF-8 paths and values (rename the file)",
            a.to_string_lossy()
        );
        return ExitCode::from(2);
    }
    let cli = seqattack::cli::Cli::parse();
    match seqattack::cli::run(cli) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            // A run stopped by SIGINT/SIGTERM/SIGHUP (checkpointed where it trains) exits 130,
            // as documented, whichever command noticed the stop; other failures exit 2.
            if seqattack::interrupt::requested(&seqattack::interrupt::flag()) {
                ExitCode::from(130)
            } else {
                ExitCode::from(2)
            }
        }
    }
}
