//! Output files written whole. Each is written to a hidden partial file beside its target and
//! renamed over the target only once complete. So a failure midway (a full disk, a crash in
//! the writer), or a SIGINT or SIGTERM with [`clean_up_on_signals`], leaves any file already at
//! the target as it was, and no partial file behind.
use std::path::{Path, PathBuf};
use std::sync::{Mutex, MutexGuard};

use anyhow::{Context, Result};

/// The partial files now being written, for the signal thread to remove.
static LIVE: Mutex<Vec<PathBuf>> = Mutex::new(Vec::new());

fn live() -> MutexGuard<'static, Vec<PathBuf>> {
    // A panic elsewhere cannot leave the list half-changed: each change is one push or remove.
    LIVE.lock().unwrap_or_else(|e| e.into_inner())
}

/// A partial file for one target: removed when dropped, unless [`Partial::commit`] has moved
/// it over the target.
#[derive(Debug)]
pub struct Partial {
    target: PathBuf,
    partial: PathBuf,
}

impl Partial {
    /// Reserves `.partial-PID-NAME` in the target's folder: the process id keeps two
    /// processes writing one target apart, and the name keeps the target's extension, which
    /// some writers (plotters, for one) read to choose the format.
    pub fn new(target: &Path) -> Self {
        let name = target
            .file_name()
            .map_or("out".into(), |f| f.to_string_lossy());
        let partial = target.with_file_name(format!(".partial-{}-{name}", std::process::id()));
        live().push(partial.clone());
        Self {
            target: target.to_path_buf(),
            partial,
        }
    }

    /// The file to write.
    pub fn path(&self) -> &Path {
        &self.partial
    }

    /// Moves the written file over the target.
    pub fn commit(self) -> Result<()> {
        let mut live = live();
        // Under the lock, so that a signal either removes the partial file before this rename
        // or finds it already renamed.
        std::fs::rename(&self.partial, &self.target).with_context(|| {
            format!(
                "{}: moving the finished file into place",
                self.target.display()
            )
        })?;
        live.retain(|p| p != &self.partial);
        drop(live);
        std::mem::forget(self);
        Ok(())
    }
}

impl Drop for Partial {
    fn drop(&mut self) {
        let mut live = live();
        let _ = std::fs::remove_file(&self.partial);
        live.retain(|p| p != &self.partial);
    }
}

/// Writes `bytes` to `target` whole (see the module's doc); errors name the target.
pub fn write_whole(target: &Path, bytes: &[u8]) -> Result<()> {
    let partial = Partial::new(target);
    std::fs::write(partial.path(), bytes).with_context(|| {
        format!(
            "writing {}{}",
            target.display(),
            crate::error::full_disk_note(target)
        )
    })?;
    partial.commit()
}

/// Makes a SIGINT or SIGTERM remove every partial file being written, then end the process
/// with 130 or 143, as the shell reports a process killed by that signal. For the commands
/// that do not handle these signals themselves (all but `train`).
pub fn clean_up_on_signals() -> Result<()> {
    use signal_hook::consts::{SIGINT, SIGTERM};
    let mut signals = signal_hook::iterator::Signals::new([SIGINT, SIGTERM])
        .context("installing the SIGINT and SIGTERM handlers")?;
    std::thread::spawn(move || {
        if let Some(sig) = signals.forever().next() {
            let live = live();
            for p in live.iter() {
                let _ = std::fs::remove_file(p);
            }
            // `_exit` with the lock held: no rename can follow, and no destructor of MuJoCo's,
            // libtorch's or rerun's runs beside the main thread's work.
            signal_hook::low_level::exit(128 + sig);
        }
    });
    Ok(())
}
