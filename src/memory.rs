//! What memory the machine has left, and the one-line refusal of a run that would need more:
//! an allocation that fails aborts the process (Rust) or panics (libtorch), and one the
//! kernel grants beyond its means ends in the OOM killer.
use anyhow::Result;

use crate::error::input_error;

/// Bytes this process could still allocate: `MemAvailable` plus free swap, from
/// `/proc/meminfo`; `None` where that cannot be read (then nothing is refused).
pub fn available_bytes() -> Option<u64> {
    parse_meminfo(&std::fs::read_to_string("/proc/meminfo").ok()?)
}

/// `MemAvailable` + `SwapFree` of a `/proc/meminfo` text, in bytes.
pub fn parse_meminfo(text: &str) -> Option<u64> {
    let kib = |key: &str| {
        text.lines()
            .find_map(|l| l.strip_prefix(key)?.strip_prefix(':'))
            .and_then(|v| v.trim().strip_suffix("kB")?.trim().parse::<u64>().ok())
    };
    Some((kib("MemAvailable")? + kib("SwapFree").unwrap_or(0)) * 1024)
}

/// Refuses, as bad input, `what` needing `bytes` when more than `available` is free: "`what`
/// needs at least X GiB of memory, more than the Y GiB available; `fix`".
pub fn ensure_fits(what: &str, bytes: u64, available: Option<u64>, fix: &str) -> Result<()> {
    match available {
        Some(free) if bytes > free => Err(input_error(format!(
            "{what} needs at least {} of memory, more than the {} available; {fix}",
            gib(bytes),
            gib(free)
        ))),
        _ => Ok(()),
    }
}

/// Bytes as GiB with one decimal (from 1 EiB on, which only saturated sums reach: "1 EiB").
fn gib(bytes: u64) -> String {
    if bytes >= 1 << 60 {
        "1 EiB".to_string()
    } else {
        format!("{:.1} GiB", bytes as f64 / (1u64 << 30) as f64)
    }
}
