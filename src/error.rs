//! Error kinds that decide the process exit code.
//!
//! Anything the user can fix (a bad file, key, flag or checkpoint) is an [`InputError`] and
//! exits with code 2; every other failure exits with code 1.
use std::fmt;

/// A problem with user input: a file, config key, flag value or checkpoint.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct InputError(pub String);

impl fmt::Display for InputError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for InputError {}

/// Builds an [`InputError`] wrapped in `anyhow::Error`.
pub fn input_error(msg: impl Into<String>) -> anyhow::Error {
    anyhow::Error::new(InputError(msg.into()))
}

/// Returns early with an [`InputError`] built from a format string.
#[macro_export]
macro_rules! bail_input {
    ($($arg:tt)*) => {
        return Err($crate::error::input_error(format!($($arg)*)))
    };
}

/// The exit code for an error: 2 for bad input, 1 otherwise.
pub fn exit_code(err: &anyhow::Error) -> i32 {
    if err.chain().any(|e| e.is::<InputError>()) {
        2
    } else {
        1
    }
}

/// Fails with an [`InputError`] when the folder an output file would go into does not exist.
pub fn check_output_folder(out: &std::path::Path) -> anyhow::Result<()> {
    match out.parent().filter(|d| !d.as_os_str().is_empty()) {
        Some(dir) if !dir.is_dir() => Err(input_error(format!(
            "{}: folder {} does not exist",
            out.display(),
            dir.display()
        ))),
        _ => Ok(()),
    }
}

/// ": the file system holding DIR is full", when the folder of `out` has less than 1 MiB
/// left for this user (the likely cause of a failed write whose own error does not say so,
/// such as rerun's "File-writer thread shut down prematurely"); else empty.
pub fn full_disk_note(out: &std::path::Path) -> String {
    let dir = out
        .parent()
        .filter(|d| !d.as_os_str().is_empty())
        .unwrap_or(std::path::Path::new("."));
    let Ok(c_dir) = std::ffi::CString::new(dir.as_os_str().as_encoded_bytes()) else {
        return String::new();
    };
    // SAFETY: statvfs only writes the struct it is given; the path is NUL-terminated.
    let mut st: libc::statvfs = unsafe { std::mem::zeroed() };
    if unsafe { libc::statvfs(c_dir.as_ptr(), &mut st) } != 0 {
        return String::new();
    }
    let free = st.f_bavail as u128 * st.f_frsize as u128;
    if free < 1 << 20 {
        format!(": the file system holding {} is full", dir.display())
    } else {
        String::new()
    }
}
