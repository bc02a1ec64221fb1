//! The `gruppo` binary: parse flags, run, and turn errors into exit codes (2 for bad input,
//! 1 otherwise) with a one-line message.
use clap::Parser;

fn main() {
    // Like other Unix tools, end quietly when the reader of stdout goes away (`gruppo tasks |
    // head`); Rust ignores SIGPIPE by default, which turns that into a panic in println!.
    // SAFETY: restoring a default signal disposition before any thread starts.
    unsafe { libc::signal(libc::SIGPIPE, libc::SIG_DFL) };
    let cli = gruppo::cli::Cli::parse();
    match gruppo::cli::run(cli) {
        Ok(code) => std::process::exit(code),
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::exit(gruppo::error::exit_code(&e));
        }
    }
}
