//! The capture folder: what `lamina capture` writes as it goes and `lamina process` reads.
//!
//! ```text
//! <capture folder>/
//!   rig.json                          the rig the capture was started with
//!   raw/<camera>_<light>/NN_<t>us.pgm  one raw frame (PGM, 16-bit BE above 8 bits)
//!   raw/<camera>_<light>/series.json   the series' metadata, written LAST
//!   raw/<camera>.dark/…                a dark frame (all lights off): the black level
//!   masks/<camera>.png                 foreground masks (`lamina mask`, editable)
//! ```
//!
//! Every file is written atomically (a temporary file in the same folder, then a rename),
//! so a crash, a full disk or Ctrl-C leaves either the old state or the new, never half a
//! file. A series counts as captured only once its `series.json` exists: a rerun redoes
//! an unfinished series from its first exposure (the light may have been off meanwhile)
//! and skips finished ones. The raw folder has the same layout as a bundle's `raw/`.

use super::camera::DeviceInfo;
use anyhow::{anyhow, Context, Result};
use lamina_core::raw::{pgm, CfaPattern, RawMosaic};
use serde::{Deserialize, Serialize};
use std::io::Write;
use std::path::{Path, PathBuf};

/// File writes, behind a trait so tests can make the disk fill up.
pub trait Storage {
    fn write_atomic(&self, path: &Path, bytes: &[u8]) -> std::io::Result<()>;
}

/// The real file system.
pub struct Disk;

impl Storage for Disk {
    fn write_atomic(&self, path: &Path, bytes: &[u8]) -> std::io::Result<()> {
        write_atomic(path, bytes)
    }
}

/// Temporary files start with this, so a later run can clear leftovers of a crash.
pub const TMP_PREFIX: &str = ".lamina-tmp-";

/// Writes `bytes` to a temporary file beside `path`, syncs it, then renames it over `path`.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let dir = path.parent().unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir)?;
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().to_string())
        .unwrap_or_default();
    let tmp = dir.join(format!("{TMP_PREFIX}{}-{name}", std::process::id()));
    let result = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

/// An I/O error as one clear line, calling a full disk a full disk.
pub fn describe_write_error(path: &Path, e: &std::io::Error) -> anyhow::Error {
    if e.kind() == std::io::ErrorKind::StorageFull || e.raw_os_error() == Some(28) {
        anyhow!(
            "disk full writing {}: free some space, then rerun the same command to resume",
            path.display()
        )
    } else {
        anyhow!("cannot write {}: {e}", path.display())
    }
}

/// One frame of a series.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FrameMeta {
    /// File name in the series folder.
    pub file: String,
    /// The exposure the camera reported, µs.
    pub exposure_us: f64,
    pub requested_exposure_us: f64,
    pub saturated_pixels: usize,
    pub max_dn: u16,
    pub timestamp_ns: u64,
}

/// `series.json`: one (camera, light) exposure series.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SeriesMeta {
    pub camera: String,
    pub light: String,
    pub led_channel: Option<u32>,
    pub device: DeviceInfo,
    /// The pixel format frames arrived in (PFNC name); the files hold unpacked samples.
    pub pixel_format: String,
    pub pattern: CfaPattern,
    pub bits: u8,
    pub width: usize,
    pub height: usize,
    /// The saturation threshold used to end the series, DN.
    pub saturation_dn: f32,
    pub frames: Vec<FrameMeta>,
    /// `unsaturated`, `min_exposure` or `max_frames`.
    pub stop_reason: String,
    /// UTC, RFC 3339.
    pub captured_at: String,
}

/// Folder name of a camera's dark frame, `<camera>.dark` (the `.` keeps it apart from
/// the `<camera>_<light>` series).
pub fn dark_name(camera: &str) -> String {
    format!("{camera}.dark")
}

pub fn series_dir(root: &Path, pair: &str) -> PathBuf {
    root.join("raw").join(pair)
}

pub fn series_json(root: &Path, pair: &str) -> PathBuf {
    series_dir(root, pair).join("series.json")
}

/// Reads a finished series' metadata; `Ok(None)` if it is not finished.
pub fn read_series(root: &Path, pair: &str) -> Result<Option<SeriesMeta>> {
    let p = series_json(root, pair);
    match std::fs::read(&p) {
        Ok(bytes) => {
            let meta: SeriesMeta = serde_json::from_slice(&bytes)
                .with_context(|| format!("{}: malformed series metadata", p.display()))?;
            Ok(Some(meta))
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(e) => Err(anyhow!("{}: {e}", p.display())),
    }
}

/// Reads every frame of a finished series.
pub fn read_frames(root: &Path, pair: &str, meta: &SeriesMeta) -> Result<Vec<(RawMosaic, f64)>> {
    let dir = series_dir(root, pair);
    meta.frames
        .iter()
        .map(|f| {
            let p = dir.join(&f.file);
            let bytes = std::fs::read(&p).with_context(|| format!("{}", p.display()))?;
            let m = pgm::decode_pgm(&bytes, meta.pattern)
                .with_context(|| format!("{}", p.display()))?;
            if m.width != meta.width || m.height != meta.height {
                return Err(anyhow!(
                    "{}: {}x{} frame in a {}x{} series",
                    p.display(),
                    m.width,
                    m.height,
                    meta.width,
                    meta.height
                ));
            }
            // The PGM's maxval gives the container depth; the series knows the sensor's.
            let m = RawMosaic {
                bits: meta.bits,
                ..m
            };
            Ok((m, f.exposure_us))
        })
        .collect()
}

/// Removes what an unfinished series left behind (frames without `series.json`,
/// temporary files of a crash), so its rerun starts clean.
pub fn clear_unfinished(root: &Path, pair: &str) -> Result<()> {
    let dir = series_dir(root, pair);
    if dir.exists() && !series_json(root, pair).exists() {
        std::fs::remove_dir_all(&dir)
            .with_context(|| format!("cannot clear the unfinished series {}", dir.display()))?;
    }
    Ok(())
}

/// Frame file name: index and exposure, e.g. `03_250000us.pgm`.
pub fn frame_file(index: usize, exposure_us: f64) -> String {
    format!("{index:02}_{}us.pgm", exposure_us.round() as u64)
}

/// Now as RFC 3339 UTC (`2026-12-13T21:47:39Z`), from the system clock.
pub fn now_rfc3339() -> String {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs() as i64)
        .unwrap_or(0);
    let (days, rem) = (secs.div_euclid(86_400), secs.rem_euclid(86_400));
    // Howard Hinnant's civil-from-days.
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!(
        "{y:04}-{m:02}-{d:02}T{:02}:{:02}:{:02}Z",
        rem / 3600,
        (rem / 60) % 60,
        rem % 60
    )
}

#[cfg(test)]
pub use tests::tempdir;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn atomic_write_replaces_and_leaves_no_temp() {
        let dir = tempdir("atomic");
        let p = dir.join("a/b.txt");
        write_atomic(&p, b"one").unwrap();
        write_atomic(&p, b"two").unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), b"two");
        let names: Vec<_> = std::fs::read_dir(dir.join("a")).unwrap().collect();
        assert_eq!(names.len(), 1);
        // /dev/full: writes fail with ENOSPC — named as a full disk.
        let e = std::io::Error::from_raw_os_error(28);
        assert!(describe_write_error(&p, &e)
            .to_string()
            .starts_with("disk full writing"));
    }

    #[test]
    fn rfc3339_shape() {
        let s = now_rfc3339();
        assert_eq!(s.len(), 20, "{s}");
        assert!(s.starts_with("20") && s.ends_with('Z'));
    }

    /// A fresh empty folder under the system temp dir for one test.
    pub fn tempdir(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("lamina-test-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }
}
