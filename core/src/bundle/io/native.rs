//! Bundles and materials on disk (native only; the browser works from bytes).
//!
//! - A path ending in `.lamina` (bundle) or `.laminamat` (material) is a zip file;
//!   any other path is a folder. Reading a file of another name looks at its content
//!   (a zip, or for bundles a bare `manifest.json`-style rig file).
//! - Folders are read into a [`FileMap`] with the same limits as archives; symbolic links
//!   and non-regular files are refused.
//! - Writes are atomic: a zip is written to a temporary file in the destination's folder
//!   and renamed over the destination; a folder is written whole to a temporary sibling
//!   folder and renamed into place. An existing destination folder is replaced only if it
//!   is empty or holds the same kind of artefact (never an arbitrary folder). Nothing is
//!   written outside the destination's parent folder, which must exist.

use super::error::BundleError;
use super::paths::unsafe_reason;
use super::{
    check_bundle_files, check_bundle_zip, check_material_files, check_material_zip, detect_files,
    read_bundle_files, read_bundle_zip, read_material_files, read_material_zip, write_bundle_zip,
    write_material_zip, Artifact, FileMap, MANIFEST_FILE, MATERIAL_FILE, MAX_ENTRIES,
    MAX_ENTRY_BYTES, MAX_TOTAL_BYTES,
};
use crate::bundle::Bundle;
use crate::material::Material;
use std::fs;
use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

fn io_err(path: &Path, what: &str, e: std::io::Error) -> BundleError {
    BundleError::Io {
        file: path.display().to_string(),
        msg: format!("{what}: {e}"),
    }
}

fn has_ext(path: &Path, ext: &str) -> bool {
    path.extension().and_then(|e| e.to_str()) == Some(ext)
}

/// Reads a folder (recursively) into a file map. Paths are relative, `/`-separated.
pub fn read_dir_files(root: &Path) -> Result<FileMap, BundleError> {
    let mut files = FileMap::new();
    let mut total = 0u64;
    let mut count = 0usize;
    walk(root, root, "", &mut files, &mut total, &mut count)?;
    Ok(files)
}

fn walk(
    root: &Path,
    dir: &Path,
    rel: &str,
    files: &mut FileMap,
    total: &mut u64,
    count: &mut usize,
) -> Result<(), BundleError> {
    let label = || root.display().to_string();
    let mut entries = Vec::new();
    for e in fs::read_dir(dir).map_err(|e| io_err(dir, "cannot list the folder", e))? {
        entries.push(e.map_err(|e| io_err(dir, "cannot list the folder", e))?);
    }
    entries.sort_by_key(|e| e.file_name());
    for entry in entries {
        *count += 1;
        if *count > MAX_ENTRIES {
            return Err(BundleError::TooManyEntries {
                file: label(),
                count: *count,
                max: MAX_ENTRIES,
            });
        }
        let name = entry
            .file_name()
            .into_string()
            .map_err(|n| BundleError::UnsafePath {
                file: label(),
                field: "a file name".into(),
                path: n.to_string_lossy().into_owned(),
                reason: "it is not valid UTF-8".into(),
            })?;
        let path = if rel.is_empty() {
            name
        } else {
            format!("{rel}/{name}")
        };
        let kind = entry
            .file_type()
            .map_err(|e| io_err(&entry.path(), "cannot stat", e))?;
        if kind.is_symlink() {
            return Err(BundleError::Symlink {
                file: label(),
                entry: path,
            });
        }
        if let Some(reason) = unsafe_reason(&path, false) {
            return Err(BundleError::UnsafePath {
                file: label(),
                field: "a file name".into(),
                path,
                reason: reason.into(),
            });
        }
        if kind.is_dir() {
            // Depth is bounded: `unsafe_reason` refuses paths deeper than MAX_PATH_DEPTH.
            walk(root, &entry.path(), &path, files, total, count)?;
        } else if kind.is_file() {
            let full = entry.path();
            let len = entry
                .metadata()
                .map_err(|e| io_err(&full, "cannot stat", e))?
                .len();
            if len > MAX_ENTRY_BYTES {
                return Err(BundleError::TooLarge {
                    file: path,
                    what: "the file".into(),
                    bytes: len,
                    max: MAX_ENTRY_BYTES,
                });
            }
            let data = read_capped(&full, MAX_ENTRY_BYTES)?;
            *total = total.saturating_add(data.len() as u64);
            if *total > MAX_TOTAL_BYTES {
                return Err(BundleError::TooLarge {
                    file: label(),
                    what: "the sum of all files".into(),
                    bytes: *total,
                    max: MAX_TOTAL_BYTES,
                });
            }
            files.insert(path, data);
        } else {
            return Err(BundleError::Io {
                file: full_display(root, &path),
                msg: "not a regular file or folder".into(),
            });
        }
    }
    Ok(())
}

fn full_display(root: &Path, rel: &str) -> String {
    root.join(rel).display().to_string()
}

/// Reads a file, refusing one larger than `max` bytes (checked while reading too).
fn read_capped(path: &Path, max: u64) -> Result<Vec<u8>, BundleError> {
    let file = fs::File::open(path).map_err(|e| io_err(path, "cannot open", e))?;
    let mut data = Vec::new();
    file.take(max + 1)
        .read_to_end(&mut data)
        .map_err(|e| io_err(path, "cannot read", e))?;
    if data.len() as u64 > max {
        return Err(BundleError::TooLarge {
            file: path.display().to_string(),
            what: "the file".into(),
            bytes: data.len() as u64,
            max,
        });
    }
    Ok(data)
}

static COUNTER: AtomicU64 = AtomicU64::new(0);

/// A name for a temporary sibling of `dest` (hidden, unique to this process and call).
fn temp_sibling(dest: &Path, tag: &str) -> Result<PathBuf, BundleError> {
    let name = dest
        .file_name()
        .and_then(|n| n.to_str())
        .ok_or_else(|| BundleError::Io {
            file: dest.display().to_string(),
            msg: "the destination has no usable file name".into(),
        })?;
    let n = COUNTER.fetch_add(1, Ordering::Relaxed);
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.subsec_nanos())
        .unwrap_or(0);
    Ok(parent_of(dest).join(format!(".{name}.{tag}-{}-{n}-{nanos}", std::process::id())))
}

fn parent_of(dest: &Path) -> PathBuf {
    match dest.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    }
}

fn check_parent(dest: &Path) -> Result<(), BundleError> {
    let parent = parent_of(dest);
    if parent.is_dir() {
        Ok(())
    } else {
        Err(BundleError::Io {
            file: dest.display().to_string(),
            msg: format!("the folder {} does not exist", parent.display()),
        })
    }
}

/// Writes bytes to `dest` atomically: a temporary file beside it, then a rename.
pub fn write_file_atomic(dest: &Path, bytes: &[u8]) -> Result<(), BundleError> {
    check_parent(dest)?;
    if dest.is_dir() {
        return Err(BundleError::Io {
            file: dest.display().to_string(),
            msg: "is a folder; refusing to replace it by a file".into(),
        });
    }
    let tmp = temp_sibling(dest, "tmp")?;
    let result = (|| {
        let mut f = fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(&tmp)
            .map_err(|e| io_err(&tmp, "cannot create", e))?;
        f.write_all(bytes)
            .map_err(|e| io_err(&tmp, "cannot write", e))?;
        f.sync_all().map_err(|e| io_err(&tmp, "cannot flush", e))?;
        fs::rename(&tmp, dest).map_err(|e| io_err(dest, "cannot rename into place", e))
    })();
    if result.is_err() {
        let _ = fs::remove_file(&tmp);
    }
    result
}

/// Writes a file map as the folder `dest` atomically: everything goes into a temporary
/// sibling folder, which is then renamed to `dest`. An existing `dest` is replaced only if
/// it is an empty folder or one holding `marker` at its root (the same kind of artefact).
pub fn write_dir_files(files: &FileMap, dest: &Path, marker: &str) -> Result<(), BundleError> {
    check_parent(dest)?;
    for path in files.keys() {
        if let Some(reason) = unsafe_reason(path, false) {
            return Err(BundleError::UnsafePath {
                file: dest.display().to_string(),
                field: "a file to write".into(),
                path: path.clone(),
                reason: reason.into(),
            });
        }
    }
    let existing = match fs::symlink_metadata(dest) {
        Ok(meta) => {
            let replaceable = meta.is_dir()
                && (dest.join(marker).is_file()
                    || fs::read_dir(dest)
                        .map(|mut d| d.next().is_none())
                        .unwrap_or(false));
            if !replaceable {
                return Err(BundleError::Io {
                    file: dest.display().to_string(),
                    msg: format!(
                        "exists and is not a folder holding {marker}; refusing to replace it"
                    ),
                });
            }
            true
        }
        Err(_) => false,
    };
    let tmp = temp_sibling(dest, "tmp")?;
    let result = (|| {
        fs::create_dir(&tmp).map_err(|e| io_err(&tmp, "cannot create", e))?;
        for (path, data) in files {
            let full = tmp.join(path);
            if let Some(dir) = full.parent() {
                fs::create_dir_all(dir).map_err(|e| io_err(dir, "cannot create", e))?;
            }
            let mut f = fs::OpenOptions::new()
                .write(true)
                .create_new(true)
                .open(&full)
                .map_err(|e| io_err(&full, "cannot create", e))?;
            f.write_all(data)
                .map_err(|e| io_err(&full, "cannot write", e))?;
            f.sync_all().map_err(|e| io_err(&full, "cannot flush", e))?;
        }
        if existing {
            let old = temp_sibling(dest, "old")?;
            fs::rename(dest, &old)
                .map_err(|e| io_err(dest, "cannot move the old copy aside", e))?;
            if let Err(e) = fs::rename(&tmp, dest) {
                let _ = fs::rename(&old, dest);
                return Err(io_err(dest, "cannot rename into place", e));
            }
            // The old copy was ours to replace; failing to delete it loses nothing.
            let _ = fs::remove_dir_all(&old);
            Ok(())
        } else {
            fs::rename(&tmp, dest).map_err(|e| io_err(dest, "cannot rename into place", e))
        }
    })();
    if result.is_err() {
        let _ = fs::remove_dir_all(&tmp);
    }
    result
}

/// What a path holds, read from disk.
enum Source {
    Zip(Vec<u8>),
    Files(FileMap),
}

fn read_source(path: &Path, bare_manifest_ok: bool) -> Result<Source, BundleError> {
    let meta = fs::metadata(path).map_err(|e| io_err(path, "cannot open", e))?;
    if meta.is_dir() {
        return Ok(Source::Files(read_dir_files(path)?));
    }
    let bytes = read_capped(path, MAX_TOTAL_BYTES)?;
    if bytes.starts_with(b"PK") {
        return Ok(Source::Zip(bytes));
    }
    let first = bytes.iter().find(|b| !b.is_ascii_whitespace());
    if bare_manifest_ok && first == Some(&b'{') {
        let mut files = FileMap::new();
        files.insert(MANIFEST_FILE.into(), bytes);
        return Ok(Source::Files(files));
    }
    Err(BundleError::NotRecognized {
        file: path.display().to_string(),
        reason: "neither a folder nor a zip archive".into(),
    })
}

fn with_path(path: &Path, mut problems: Vec<BundleError>) -> Vec<BundleError> {
    if problems.is_empty() {
        problems.push(BundleError::NotRecognized {
            file: path.display().to_string(),
            reason: "check failed without naming a problem".into(),
        });
    }
    problems
}

/// Reads a bundle from a folder, a `.lamina` zip, or a bare manifest (a rig file).
pub fn read_bundle_path(path: &Path) -> Result<Bundle, BundleError> {
    match read_source(path, true)? {
        Source::Zip(bytes) => read_bundle_zip(&bytes),
        Source::Files(files) => read_bundle_files(&files),
    }
}

/// Checks a bundle on disk, returning it, or every problem found.
pub fn check_bundle_path(path: &Path) -> Result<Bundle, Vec<BundleError>> {
    match read_source(path, true) {
        Err(e) => Err(vec![e]),
        Ok(Source::Zip(bytes)) => check_bundle_zip(&bytes).map_err(|v| with_path(path, v)),
        Ok(Source::Files(files)) => check_bundle_files(&files).map_err(|v| with_path(path, v)),
    }
}

/// Writes a bundle (after checking it): a `.lamina` zip if `path` ends so, else a folder.
pub fn write_bundle_path(bundle: &Bundle, path: &Path) -> Result<(), BundleError> {
    if has_ext(path, "lamina") {
        write_file_atomic(path, &write_bundle_zip(bundle)?)
    } else {
        write_dir_files(&super::bundle_to_files(bundle)?, path, MANIFEST_FILE)
    }
}

/// Reads a material from a folder or a `.laminamat` zip.
pub fn read_material_path(path: &Path) -> Result<Material, BundleError> {
    match read_source(path, false)? {
        Source::Zip(bytes) => read_material_zip(&bytes),
        Source::Files(files) => read_material_files(&files),
    }
}

/// Checks a material on disk, returning it, or every problem found.
pub fn check_material_path(path: &Path) -> Result<Material, Vec<BundleError>> {
    match read_source(path, false) {
        Err(e) => Err(vec![e]),
        Ok(Source::Zip(bytes)) => check_material_zip(&bytes).map_err(|v| with_path(path, v)),
        Ok(Source::Files(files)) => check_material_files(&files).map_err(|v| with_path(path, v)),
    }
}

/// Writes a material (after checking it): a `.laminamat` zip if `path` ends so, else a
/// folder.
pub fn write_material_path(material: &Material, path: &Path) -> Result<(), BundleError> {
    if has_ext(path, "laminamat") {
        write_file_atomic(path, &write_material_zip(material)?)
    } else {
        write_dir_files(&super::material_to_files(material)?, path, MATERIAL_FILE)
    }
}

/// Whether a path on disk is a bundle or a material: by extension (`.lamina`,
/// `.laminamat`), else by the file at its root (a folder's, or a zip's entries), else a
/// bare JSON file is taken for a bundle manifest (a rig).
pub fn detect_path(path: &Path) -> Result<Artifact, BundleError> {
    if has_ext(path, "lamina") {
        return Ok(Artifact::Bundle);
    }
    if has_ext(path, "laminamat") {
        return Ok(Artifact::Material);
    }
    let files = match read_source(path, true)? {
        Source::Files(files) => files,
        Source::Zip(bytes) => super::zip_to_files(&bytes)?,
    };
    detect_files(&files).ok_or_else(|| BundleError::NotRecognized {
        file: path.display().to_string(),
        reason: format!("neither a bundle ({MANIFEST_FILE}) nor a material ({MATERIAL_FILE})"),
    })
}
