//! Reading, checking and writing capture bundles and fitted materials (`bundle.md`).
//!
//! Everything here works from bytes or from a [`FileMap`] (path → bytes), because the
//! browser has no file system; [`native`] (not in wasm) adds folders and files on disk.
//!
//! | | bundle (`.lamina`) | material (`.laminamat`) |
//! |---|---|---|
//! | zip bytes → value | [`read_bundle_zip`] | [`read_material_zip`] |
//! | file map → value | [`read_bundle_files`] | [`read_material_files`] |
//! | every problem | [`check_bundle_zip`], [`check_bundle_files`] | [`check_material_zip`], [`check_material_files`] |
//! | value → zip bytes | [`write_bundle_zip`] | [`write_material_zip`] |
//! | value → file map | [`bundle_to_files`] | [`material_to_files`] |
//! | path (native) | [`read_bundle_path`], [`write_bundle_path`], [`check_bundle_path`] | [`read_material_path`], [`write_material_path`], [`check_material_path`] |
//!
//! Bundles are untrusted input: until checked, every byte is hostile. The `read_*`
//! functions stop at the first problem; the `check_*` functions run the same checks but
//! collect every problem (for `lamina validate`), and return the value only when there
//! is none. Each problem is one [`BundleError`] naming the file and the field. Writers
//! run the same checks first, so whatever they write reads back, bit-identically (images
//! are written as float EXR, lossless).
//!
//! Limits (constants below) bound what a hostile archive can make us allocate: entry
//! count, bytes per entry and in total (declared sizes are checked before inflating,
//! actual sizes while inflating), JSON size, and image dimensions
//! ([`crate::imageio::MAX_IMAGE_DIM`], [`crate::imageio::MAX_IMAGE_PIXELS`]).

mod archive;
mod bundle_rw;
mod checks;
mod error;
mod material_rw;
#[cfg(not(target_arch = "wasm32"))]
pub mod native;
mod paths;
mod schema;

pub use bundle_rw::{MANIFEST_FILE, RAW_DIR};
pub use error::BundleError;
pub use material_rw::{HEIGHT_FILE, MASK_FILE, MATERIAL_FILE};
#[cfg(not(target_arch = "wasm32"))]
pub use native::{
    check_bundle_path, check_material_path, detect_path, read_bundle_path, read_material_path,
    write_bundle_path, write_material_path,
};
pub use paths::{MAX_PATH_BYTES, MAX_PATH_DEPTH};

use crate::bundle::{Bundle, Manifest};
use crate::material::Material;
use error::{first_error, Problems};

/// The files of a bundle or material: path relative to its root (`/`-separated) → bytes.
pub type FileMap = std::collections::BTreeMap<String, Vec<u8>>;

/// Most entries (files and folders) in an archive or folder.
pub const MAX_ENTRIES: usize = 10_000;
/// Most bytes of one file (declared and actual, after inflating): 1 GiB.
pub const MAX_ENTRY_BYTES: u64 = 1 << 30;
/// Most bytes of all files together (declared and actual), and of an archive: 2 GiB.
/// (A wasm32 page has at most 4 GiB of memory.)
pub const MAX_TOTAL_BYTES: u64 = 1 << 31;
/// Most bytes of `manifest.json` or `material.json`: 16 MiB.
pub const MAX_JSON_BYTES: u64 = 16 << 20;

/// A light's `axis` is a unit vector when `| |axis| − 1 | <=` this.
pub const AXIS_TOLERANCE: f64 = 1e-3;
/// `world_to_camera` is rigid when every entry of `R·Rᵀ − I` is within this (and
/// `det R > 0`, bottom row `[0, 0, 0, 1]`).
pub const RIGID_TOLERANCE: f64 = 1e-4;

/// Largest GGX alpha accepted for `roughness_front` / `roughness_back` (they must be > 0).
pub const MAX_ROUGHNESS: f64 = crate::bsdf::basic::MAX_ROUGHNESS;
/// Smallest `ior` (1 = index-matched interfaces, `model.md`).
pub const MIN_IOR: f64 = 1.0;
/// Largest `ior` (natural dielectrics stay below ~2.5).
pub const MAX_IOR: f64 = 3.0;
/// Largest optical thickness `τ = σt·d` of a layer (`thickness_*`, which must be > 0).
pub const MAX_OPTICAL_THICKNESS: f32 = 1.0e4;
/// Largest |height| in mm of a material's height map.
pub const MAX_HEIGHT_MM: f32 = 1000.0;

/// Which of the two artefacts a set of files is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Artifact {
    /// A capture bundle (`manifest.json` at the root).
    Bundle,
    /// A fitted material (`material.json` at the root).
    Material,
}

/// Which artefact these files are, by the file at their root; `None` if neither.
pub fn detect_files(files: &FileMap) -> Option<Artifact> {
    if files.contains_key(MANIFEST_FILE) {
        Some(Artifact::Bundle)
    } else if files.contains_key(MATERIAL_FILE) {
        Some(Artifact::Material)
    } else {
        None
    }
}

const BUNDLE_ARCHIVE: &str = "bundle archive";
const MATERIAL_ARCHIVE: &str = "material archive";

/// The path of a capture's image by the layout of `bundle.md`: `images/<camera>_<light>.exr`.
pub fn default_image_path(camera: &str, light: &str) -> String {
    format!("images/{camera}_{light}.exr")
}

/// The path of a camera's mask by the layout of `bundle.md`: `masks/<camera>.png`.
pub fn default_mask_path(camera: &str) -> String {
    format!("masks/{camera}.png")
}

/// Parses and checks a manifest on its own (a rig file is a manifest without captures).
pub fn parse_manifest(bytes: &[u8]) -> Result<Manifest, BundleError> {
    first_error(Problems::first().run(|p| bundle_rw::parse_manifest(bytes, p)))
}

/// Reads a bundle from its files, failing with the first problem.
pub fn read_bundle_files(files: &FileMap) -> Result<Bundle, BundleError> {
    first_error(Problems::first().run(|p| bundle_rw::load_bundle(files, p)))
}

/// Checks a bundle's files, returning the bundle, or every problem found.
pub fn check_bundle_files(files: &FileMap) -> Result<Bundle, Vec<BundleError>> {
    Problems::collect().run(|p| bundle_rw::load_bundle(files, p))
}

/// Reads a `.lamina` zip from its bytes, failing with the first problem.
pub fn read_bundle_zip(bytes: &[u8]) -> Result<Bundle, BundleError> {
    first_error(check_zip_with(
        Problems::first(),
        bytes,
        BUNDLE_ARCHIVE,
        bundle_rw::load_bundle,
    ))
}

/// Checks a `.lamina` zip, returning the bundle, or every problem found.
pub fn check_bundle_zip(bytes: &[u8]) -> Result<Bundle, Vec<BundleError>> {
    check_zip_with(
        Problems::collect(),
        bytes,
        BUNDLE_ARCHIVE,
        bundle_rw::load_bundle,
    )
}

/// The files of a bundle (after checking it): `manifest.json`, the images as float EXR,
/// the masks as PNG, the raw files.
pub fn bundle_to_files(bundle: &Bundle) -> Result<FileMap, BundleError> {
    first_error(Problems::first().run(|p| bundle_rw::check_bundle(bundle, p)))?;
    bundle_rw::bundle_files(bundle)
}

/// A bundle (after checking it) as `.lamina` zip bytes.
pub fn write_bundle_zip(bundle: &Bundle) -> Result<Vec<u8>, BundleError> {
    archive::zip_files(&bundle_to_files(bundle)?, BUNDLE_ARCHIVE)
}

/// Reads a material from its files, failing with the first problem.
pub fn read_material_files(files: &FileMap) -> Result<Material, BundleError> {
    first_error(Problems::first().run(|p| material_rw::load_material(files, p)))
}

/// Checks a material's files, returning the material, or every problem found.
pub fn check_material_files(files: &FileMap) -> Result<Material, Vec<BundleError>> {
    Problems::collect().run(|p| material_rw::load_material(files, p))
}

/// Reads a `.laminamat` zip from its bytes, failing with the first problem.
pub fn read_material_zip(bytes: &[u8]) -> Result<Material, BundleError> {
    first_error(check_zip_with(
        Problems::first(),
        bytes,
        MATERIAL_ARCHIVE,
        material_rw::load_material,
    ))
}

/// Checks a `.laminamat` zip, returning the material, or every problem found.
pub fn check_material_zip(bytes: &[u8]) -> Result<Material, Vec<BundleError>> {
    check_zip_with(
        Problems::collect(),
        bytes,
        MATERIAL_ARCHIVE,
        material_rw::load_material,
    )
}

/// The files of a material (after checking it): `material.json`, `height.exr`,
/// `mask.png`, `<name>.exr` per texture.
pub fn material_to_files(material: &Material) -> Result<FileMap, BundleError> {
    first_error(Problems::first().run(|p| material_rw::check_material(material, p)))?;
    material_rw::material_files(material)
}

/// A material (after checking it) as `.laminamat` zip bytes.
pub fn write_material_zip(material: &Material) -> Result<Vec<u8>, BundleError> {
    archive::zip_files(&material_to_files(material)?, MATERIAL_ARCHIVE)
}

/// Unpacks a zip (bundle or material) into a file map, with the same limits and path
/// checks as the readers, failing with the first problem.
pub fn zip_to_files(bytes: &[u8]) -> Result<FileMap, BundleError> {
    first_error(Problems::first().run(|p| archive::unzip(bytes, "zip archive", p)))
}

fn check_zip_with<T>(
    problems: Problems,
    bytes: &[u8],
    label: &str,
    load: fn(&FileMap, &mut Problems) -> Result<T, error::Stop>,
) -> Result<T, Vec<BundleError>> {
    problems.run(|p| {
        let files = archive::unzip(bytes, label, p)?;
        p.stop_if_new(0)?;
        load(&files, p)
    })
}
