//! The `gruppo` binary: parse flags, run, and turn errors into exit codes (2 for bad input,
//! 1 otherwise) with a one-line message.
use clap::Parser;

fn main() {
    let cli = gruppo::cli::Cli::parse();
    match gruppo::cli::run(cli) {
        Ok(code) => std::process::exit(code),
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::exit(gruppo::error::exit_code(&e));
        }
    }
}
