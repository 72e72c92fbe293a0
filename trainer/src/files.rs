//! Writing output files so that a reader never sees half of one: write a temporary file in the
//! same directory (`tempfile`, which picks a name no other writer has), flush it to disk, rename
//! it over the final name. On failure the temporary file is removed and the final name is left
//! as it was.

use std::io::Write;
use std::path::Path;

use anyhow::Context;
use tempfile::NamedTempFile;

/// A new temporary file beside `path` (`.NAME.XXXXXX`), for [`persist`].
pub fn temporary_beside(path: &Path) -> std::io::Result<NamedTempFile> {
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "output".into());
    tempfile::Builder::new()
        .prefix(&format!(".{name}."))
        .tempfile_in(dir)
}

/// Flush the finished temporary file `tmp` to disk and rename it to `path`.
pub fn persist(tmp: NamedTempFile, path: &Path) -> std::io::Result<()> {
    tmp.as_file().sync_all()?;
    tmp.persist(path).map(drop).map_err(|e| e.error)
}

/// Write `bytes` to `path` atomically (see the module documentation).
pub fn write_atomic_io(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let mut tmp = temporary_beside(path)?;
    tmp.write_all(bytes)?;
    persist(tmp, path)
}

/// [`write_atomic_io`] with the file named in its error.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> anyhow::Result<()> {
    write_atomic_io(path, bytes).with_context(|| format!("writing {}", path.display()))
}
