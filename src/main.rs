//! The `gruppo` binary: parse flags, run, and turn errors into exit codes (2 for bad input,
//! 1 otherwise) with a one-line message.
use clap::Parser;

fn main() {
    // Like other Unix tools, end quietly when the reader of stdout goes away (`gruppo tasks |
    // head`); Rust ignores SIGPIPE by default, which turns that into a panic in println!.
    // SAFETY: restoring a default signal disposition before any thread starts.
    unsafe { libc::signal(libc::SIGPIPE, libc::SIG_DFL) };
    let cli = gruppo::cli::Cli::try_parse().unwrap_or_else(|e| {
        use clap::error::ErrorKind;
        if matches!(e.kind(), ErrorKind::DisplayHelp | ErrorKind::DisplayVersion)
            || matches!(
                e.kind(),
                ErrorKind::DisplayHelpOnMissingArgumentOrSubcommand
            )
        {
            e.exit();
        }
        // One line, as for every other error: clap's own spreads its tips and a usage hint
        // over several.
        let text = e.render().to_string();
        let mut line = text
            .lines()
            .next()
            .unwrap_or("error: bad arguments")
            .to_string();
        // "required arguments were not provided:" lists them on the indented lines below.
        if line.ends_with(':') {
            let items: Vec<&str> = text
                .lines()
                .skip(1)
                .take_while(|l| l.starts_with("  "))
                .map(str::trim)
                .collect();
            line += &format!(" {}", items.join(", "));
        }
        for tip in text.lines().filter_map(|l| l.trim().strip_prefix("tip: ")) {
            line += &format!("; {tip}");
        }
        eprintln!("{line} (see --help)");
        std::process::exit(2);
    });
    gruppo::rrd::report_rerun_problems();
    match gruppo::cli::run(cli) {
        Ok(code) => std::process::exit(code),
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::exit(gruppo::error::exit_code(&e));
        }
    }
}
