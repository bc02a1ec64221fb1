//! What memory the machine has left, and the one-line refusal of a run that would need more:
//! an allocation that fails aborts the process (Rust) or panics (libtorch), and one the
//! kernel grants beyond its means ends in the OOM killer.
use std::path::Path;

use anyhow::Result;

use crate::error::input_error;

/// Bytes this process could still allocate: `MemAvailable` plus free swap, from
/// `/proc/meminfo`, or less where a memory cgroup (a container's `--memory`, a systemd
/// slice) leaves less; `None` where `/proc/meminfo` cannot be read (then nothing is refused).
pub fn available_bytes() -> Option<u64> {
    let meminfo = std::fs::read_to_string("/proc/meminfo").ok()?;
    let host = parse_meminfo(&meminfo)?;
    let read = |p: &Path| std::fs::read_to_string(p).ok();
    let cgroup = match (
        read(Path::new("/proc/self/mountinfo")),
        read(Path::new("/proc/self/cgroup")),
    ) {
        (Some(mounts), Some(groups)) => cgroup_headroom(&mounts, &groups, read),
        _ => None,
    };
    // A cgroup's pages may also go to swap, up to what the machine has free.
    let swap = meminfo_kib(&meminfo, "SwapFree").unwrap_or(0) * 1024;
    Some(cgroup.map_or(host, |c| c.saturating_add(swap).min(host)))
}

/// The RAM this process's memory cgroups still allow: the least, over its cgroup and each
/// ancestor that sets a limit, of that limit less the usage, the page cache not counted as
/// used (the kernel reclaims it before it kills). Cgroup v2 (`memory.max`, `memory.current`,
/// `file` in `memory.stat`) and v1 (`memory.limit_in_bytes`, `memory.usage_in_bytes`,
/// `total_cache` in `memory.stat`) are read
/// through `read`, at the paths that `mountinfo` (of `/proc/self/mountinfo`) and `cgroup`
/// (of `/proc/self/cgroup`) give; `None` where no level sets a limit.
pub fn cgroup_headroom(
    mountinfo: &str,
    cgroup: &str,
    read: impl Fn(&Path) -> Option<String>,
) -> Option<u64> {
    // v1 writes "no limit" as a page-rounded i64::MAX; anything from 2^62 on is none.
    const UNLIMITED: u64 = 1 << 62;
    let mut least: Option<u64> = None;
    for line in mountinfo.lines() {
        let Some((mount, fs)) = line.split_once(" - ") else {
            continue;
        };
        let (mut m, mut f) = (mount.split(' '), fs.split(' '));
        let (root, point) = (m.nth(3), m.next());
        let (fstype, options) = (f.next(), f.nth(1).unwrap_or(""));
        let (Some(root), Some(point)) = (root, point) else {
            continue;
        };
        let (files, own) = match fstype {
            Some("cgroup2") => (
                ("memory.max", "memory.current", "file"),
                own_cgroup(cgroup, None),
            ),
            Some("cgroup") if options.split(',').any(|o| o == "memory") => (
                (
                    "memory.limit_in_bytes",
                    "memory.usage_in_bytes",
                    "total_cache",
                ),
                own_cgroup(cgroup, Some("memory")),
            ),
            _ => continue,
        };
        // The path below the mount's root: a container sees its own cgroup as the root.
        let below = own
            .and_then(|p| p.strip_prefix(root.trim_end_matches('/')))
            .filter(|b| b.is_empty() || b.starts_with('/'));
        let Some(below) = below else {
            continue;
        };
        let mut dir = Path::new(point).join(below.trim_start_matches('/'));
        loop {
            let number = |name: &str| read(&dir.join(name))?.trim().parse::<u64>().ok();
            if let (Some(limit), Some(used)) = (number(files.0), number(files.1)) {
                if limit < UNLIMITED {
                    let cache = read(&dir.join("memory.stat")).and_then(|stat| {
                        stat.lines()
                            .find_map(|l| l.strip_prefix(files.2)?.strip_prefix(' '))
                            .and_then(|v| v.trim().parse::<u64>().ok())
                    });
                    let left = limit.saturating_sub(used.saturating_sub(cache.unwrap_or(0)));
                    least = Some(least.map_or(left, |l| l.min(left)));
                }
            }
            if dir == Path::new(point) || !dir.pop() {
                break;
            }
        }
    }
    least
}

/// This process's cgroup path in `/proc/self/cgroup`: the v2 line (`0::PATH`) for `None`,
/// else the v1 line whose controllers include `controller`.
fn own_cgroup<'a>(cgroup: &'a str, controller: Option<&str>) -> Option<&'a str> {
    cgroup.lines().find_map(|l| {
        let mut parts = l.splitn(3, ':');
        let (id, controllers, path) = (parts.next()?, parts.next()?, parts.next()?);
        let wanted = match controller {
            None => id == "0" && controllers.is_empty(),
            Some(c) => controllers.split(',').any(|x| x == c),
        };
        wanted.then_some(path)
    })
}

/// `MemAvailable` + `SwapFree` of a `/proc/meminfo` text, in bytes.
pub fn parse_meminfo(text: &str) -> Option<u64> {
    Some((meminfo_kib(text, "MemAvailable")? + meminfo_kib(text, "SwapFree").unwrap_or(0)) * 1024)
}

/// One `KEY: N kB` value of a `/proc/meminfo` text, in KiB.
fn meminfo_kib(text: &str, key: &str) -> Option<u64> {
    text.lines()
        .find_map(|l| l.strip_prefix(key)?.strip_prefix(':'))
        .and_then(|v| v.trim().strip_suffix("kB")?.trim().parse::<u64>().ok())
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
