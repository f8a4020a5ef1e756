//! Zip archives (`.lamina`, `.laminamat`) to and from a [`FileMap`], from bytes.
//!
//! Reading treats the archive as hostile: the entry count, each entry's declared size and
//! the declared total are checked against the limits before anything is inflated, and
//! each entry is inflated through a reader capped at its declared size plus one byte, so
//! an entry that lies about its size (a zip bomb) is caught without inflating it further.
//! Entry names must be safe relative paths ([`super::paths`]); symbolic links are refused.

use super::error::{first_error, BundleError, Problems, Stop};
use super::paths::unsafe_reason;
use super::{FileMap, MAX_ENTRIES, MAX_ENTRY_BYTES, MAX_TOTAL_BYTES};
use std::io::{Cursor, Read, Write};

/// Reads every file entry of a zip archive into a file map. `label` names the archive in
/// errors (e.g. "bundle archive").
pub(crate) fn unzip(bytes: &[u8], label: &str, p: &mut Problems) -> Result<FileMap, Stop> {
    let file = || label.to_string();
    if bytes.len() as u64 > MAX_TOTAL_BYTES {
        return Err(p.fatal(BundleError::TooLarge {
            file: file(),
            what: "the archive".into(),
            bytes: bytes.len() as u64,
            max: MAX_TOTAL_BYTES,
        }));
    }
    let mut archive = zip::ZipArchive::new(Cursor::new(bytes)).map_err(|e| {
        p.fatal(BundleError::Zip {
            file: file(),
            msg: e.to_string(),
        })
    })?;
    let count = archive.len();
    if count > MAX_ENTRIES {
        return Err(p.fatal(BundleError::TooManyEntries {
            file: file(),
            count,
            max: MAX_ENTRIES,
        }));
    }

    // Pass 1: names, kinds and declared sizes, nothing inflated.
    let mark = p.len();
    let mut wanted: Vec<(usize, String, u64)> = Vec::new();
    let mut seen = std::collections::BTreeSet::new();
    let mut declared_total: u64 = 0;
    for i in 0..count {
        let entry = match archive.by_index_raw(i) {
            Ok(e) => e,
            Err(e) => {
                p.report(BundleError::Zip {
                    file: file(),
                    msg: format!("entry #{i}: {e}"),
                })?;
                continue;
            }
        };
        let name = match entry.name() {
            Ok(n) => n.to_string(),
            Err(e) => {
                p.report(BundleError::Zip {
                    file: file(),
                    msg: format!("entry #{i} has an unreadable name: {e}"),
                })?;
                continue;
            }
        };
        if entry.is_symlink() {
            p.report(BundleError::Symlink {
                file: file(),
                entry: name,
            })?;
            continue;
        }
        let is_dir = entry.is_dir();
        if let Some(reason) = unsafe_reason(&name, is_dir) {
            p.report(BundleError::UnsafePath {
                file: file(),
                field: "a zip entry name".into(),
                path: name,
                reason: reason.into(),
            })?;
            continue;
        }
        if is_dir {
            continue;
        }
        if entry.encrypted() {
            p.report(BundleError::Zip {
                file: file(),
                msg: format!("entry \"{name}\" is encrypted, which is not supported"),
            })?;
            continue;
        }
        let size = entry.size();
        if size > MAX_ENTRY_BYTES {
            p.report(BundleError::TooLarge {
                file: file(),
                what: format!("entry \"{name}\" (declared size)"),
                bytes: size,
                max: MAX_ENTRY_BYTES,
            })?;
            continue;
        }
        if !seen.insert(name.clone()) {
            p.report(BundleError::DuplicateEntry {
                file: file(),
                entry: name,
            })?;
            continue;
        }
        declared_total = declared_total.saturating_add(size);
        wanted.push((i, name, size));
    }
    if declared_total > MAX_TOTAL_BYTES {
        return Err(p.fatal(BundleError::TooLarge {
            file: file(),
            what: "the sum of the entries' declared sizes".into(),
            bytes: declared_total,
            max: MAX_TOTAL_BYTES,
        }));
    }
    p.stop_if_new(mark)?;

    // Pass 2: inflate, each capped at its declared size.
    let mut files = FileMap::new();
    for (i, name, size) in wanted {
        let entry = match archive.by_index(i) {
            Ok(e) => e,
            Err(e) => {
                p.report(BundleError::Zip {
                    file: file(),
                    msg: format!("entry \"{name}\": {e}"),
                })?;
                continue;
            }
        };
        // Capacity bounded independently of the (checked but untrusted) declared size.
        let mut data = Vec::with_capacity(size.min(1 << 26) as usize);
        let read = entry.take(size.saturating_add(1)).read_to_end(&mut data);
        if let Err(e) = read {
            p.report(BundleError::Zip {
                file: file(),
                msg: format!("entry \"{name}\" is corrupt: {e}"),
            })?;
            continue;
        }
        let actual = data.len() as u64;
        if actual != size {
            p.report(BundleError::SizeMismatch {
                file: file(),
                entry: name,
                declared: size,
                actual: if actual > size {
                    format!("more than {size} bytes")
                } else {
                    format!("{actual} bytes")
                },
            })?;
            continue;
        }
        files.insert(name, data);
    }
    Ok(files)
}

/// Checks that a file map is within the limits and that all its paths are safe.
pub(crate) fn check_file_map(files: &FileMap, label: &str, p: &mut Problems) -> Result<(), Stop> {
    if files.len() > MAX_ENTRIES {
        return Err(p.fatal(BundleError::TooManyEntries {
            file: label.into(),
            count: files.len(),
            max: MAX_ENTRIES,
        }));
    }
    let mut total: u64 = 0;
    for (path, data) in files {
        if let Some(reason) = unsafe_reason(path, false) {
            p.report(BundleError::UnsafePath {
                file: label.into(),
                field: "a file path".into(),
                path: path.clone(),
                reason: reason.into(),
            })?;
        }
        let n = data.len() as u64;
        if n > MAX_ENTRY_BYTES {
            p.report(BundleError::TooLarge {
                file: path.clone(),
                what: "the file".into(),
                bytes: n,
                max: MAX_ENTRY_BYTES,
            })?;
        }
        total = total.saturating_add(n);
    }
    if total > MAX_TOTAL_BYTES {
        p.report(BundleError::TooLarge {
            file: label.into(),
            what: "the sum of all files".into(),
            bytes: total,
            max: MAX_TOTAL_BYTES,
        })?;
    }
    Ok(())
}

/// Writes a file map as a zip archive. JSON and other files are deflated; EXR and PNG,
/// already compressed, are stored. Timestamps are fixed (1980-01-01) so the same content
/// gives the same bytes.
pub(crate) fn zip_files(files: &FileMap, label: &str) -> Result<Vec<u8>, BundleError> {
    first_error(Problems::first().run(|p| check_file_map(files, label, p)))?;
    let zip_err = |e: &dyn std::fmt::Display| BundleError::Zip {
        file: label.into(),
        msg: format!("while writing: {e}"),
    };
    let mut w = zip::ZipWriter::new(Cursor::new(Vec::new()));
    for (path, data) in files {
        let stored = path.ends_with(".exr") || path.ends_with(".png");
        let method = if stored {
            zip::CompressionMethod::Stored
        } else {
            zip::CompressionMethod::Deflated
        };
        let options = zip::write::SimpleFileOptions::default()
            .compression_method(method)
            .last_modified_time(zip::DateTime::default())
            .unix_permissions(0o644);
        w.start_file(path.as_str(), options)
            .map_err(|e| zip_err(&e))?;
        w.write_all(data).map_err(|e| zip_err(&e))?;
    }
    let out = w.finish().map_err(|e| zip_err(&e))?;
    Ok(out.into_inner())
}
