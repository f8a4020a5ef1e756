//! The one error type of bundle and material I/O, and the sink that either stops at the
//! first problem (loaders) or collects every problem (`lamina validate`).
//!
//! Every variant names the file (a path relative to the bundle or material root, a zip
//! entry, or a path on disk) and, where there is one, the field (a JSON path such as
//! `cameras[2].fx`), so that one line tells a person what to fix.

use crate::imageio::{MAX_IMAGE_DIM, MAX_IMAGE_PIXELS};

/// A problem with a bundle or a material, found while reading, validating or writing it.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum BundleError {
    /// A JSON file that does not parse.
    #[error("{file}: not valid JSON: {msg}")]
    Json { file: String, msg: String },
    /// A required field is absent.
    #[error("{file}: missing required field `{field}`")]
    MissingField { file: String, field: String },
    /// A field of the wrong JSON type.
    #[error("{file}: field `{field}` has the wrong type: expected {expected}, found {found}")]
    WrongType {
        file: String,
        field: String,
        expected: String,
        found: String,
    },
    /// `format` is not the one this file must have.
    #[error("{file}: field `format` is {found}, expected \"{expected}\"")]
    WrongFormat {
        file: String,
        found: String,
        expected: String,
    },
    /// A `version` this reader does not know.
    #[error("{file}: field `version` is {found}, but this reader knows only version {supported}")]
    UnknownVersion {
        file: String,
        found: String,
        supported: u32,
    },
    /// A value outside its allowed range or set.
    #[error("{file}: field `{field}` is {value}: {reason}")]
    BadValue {
        file: String,
        field: String,
        value: String,
        reason: String,
    },
    /// Camera intrinsics that no camera has (`fx <= 0`, zero size, ...).
    #[error("{file}: field `{field}` is {value}: bad camera intrinsics: {reason}")]
    BadIntrinsics {
        file: String,
        field: String,
        value: String,
        reason: String,
    },
    /// A light axis that is not a unit vector.
    #[error("{file}: field `{field}` has length {norm}, but a light axis must be a unit vector (±{tolerance})")]
    NonUnitAxis {
        file: String,
        field: String,
        norm: f64,
        tolerance: f64,
    },
    /// A `world_to_camera` that is not a rigid transform.
    #[error("{file}: field `{field}` is not a rigid transform: {reason}")]
    NonRigid {
        file: String,
        field: String,
        reason: String,
    },
    /// An id that names no camera / light.
    #[error("{file}: field `{field}` is \"{id}\", which names no {kind} in `{list}`")]
    UnknownId {
        file: String,
        field: String,
        id: String,
        kind: String,
        list: String,
    },
    /// The same id (or capture pair, or path) given twice.
    #[error("{file}: field `{field}`: {what} \"{id}\" is already used by `{first}`")]
    DuplicateId {
        file: String,
        field: String,
        what: String,
        id: String,
        first: String,
    },
    /// A file that the manifest names (or that every bundle or material has) but that is
    /// absent.
    #[error("{file}: file is missing ({why})")]
    MissingFile { file: String, why: String },
    /// An image whose size is not the one its camera (or texture space) says.
    #[error("{file}: image is {width}×{height} pixels, but {expected_by} is {expected_width}×{expected_height}")]
    ImageSize {
        file: String,
        width: usize,
        height: usize,
        expected_width: usize,
        expected_height: usize,
        expected_by: String,
    },
    /// A pixel value out of range: NaN, infinite, negative radiance, texel outside the
    /// model's bounds. Only the first bad pixel of an image is reported, with a count.
    #[error("{file}: pixel ({x}, {y}) channel {channel} is {value}: {reason}{}", more_text(*.more))]
    BadPixel {
        file: String,
        x: usize,
        y: usize,
        channel: String,
        value: f32,
        reason: String,
        /// How many further pixels of the same image are bad.
        more: usize,
    },
    /// A file that is not a readable EXR, truncated, or with the wrong channels.
    #[error("{file}: {msg}")]
    Exr { file: String, msg: String },
    /// A file that is not a readable PNG, truncated.
    #[error("{file}: {msg}")]
    Png { file: String, msg: String },
    /// A mask that is not 8-bit gray.
    #[error("{file}: a mask must be an 8-bit gray PNG, found {found}")]
    MaskFormat { file: String, found: String },
    /// An image or a camera larger than the limits of [`crate::imageio`].
    #[error("{file}: {what} of {width}×{height} pixels is outside the accepted range (1 to {MAX_IMAGE_DIM} per side, at most {MAX_IMAGE_PIXELS} pixels)")]
    ImageTooLarge {
        file: String,
        what: String,
        width: usize,
        height: usize,
    },
    /// Bytes that are not a readable zip archive.
    #[error("{file}: not a readable zip archive: {msg}")]
    Zip { file: String, msg: String },
    /// A path (zip entry, file-map key, or a path named in a manifest) that could escape
    /// the root: `..`, absolute, backslashes, drive letters, empty components.
    #[error("{file}: path \"{path}\" (in {field}) is refused: {reason}; paths must be relative, '/'-separated and stay inside the root")]
    UnsafePath {
        file: String,
        field: String,
        path: String,
        reason: String,
    },
    /// A symbolic link in an archive or a folder.
    #[error("{file}: entry \"{entry}\" is a symbolic link, which is refused")]
    Symlink { file: String, entry: String },
    /// The same path twice in an archive.
    #[error("{file}: entry \"{entry}\" appears more than once")]
    DuplicateEntry { file: String, entry: String },
    /// More entries than [`super::MAX_ENTRIES`].
    #[error("{file}: {count} entries, more than the limit of {max}")]
    TooManyEntries {
        file: String,
        count: usize,
        max: usize,
    },
    /// A size beyond a limit of [`super`] (entry bytes, total bytes, JSON bytes).
    #[error("{file}: {what} is {bytes} bytes, more than the limit of {max} bytes")]
    TooLarge {
        file: String,
        what: String,
        bytes: u64,
        max: u64,
    },
    /// A zip entry whose inflated size differs from the size its header declares.
    #[error("{file}: entry \"{entry}\" inflates to {actual}, but declares {declared} bytes")]
    SizeMismatch {
        file: String,
        entry: String,
        declared: u64,
        actual: String,
    },
    /// `material.json` names a model that does not exist.
    #[error("{file}: field `model` is {found}: unknown model, expected \"basic\" or \"layered\"")]
    UnknownModel { file: String, found: String },
    /// A texture that the material's model needs is not listed.
    #[error("{file}: missing required field `textures.{name}`: the {model} model needs the textures {all}")]
    MissingTexture {
        file: String,
        name: String,
        model: String,
        all: String,
    },
    /// A global parameter that the material's model needs is not given.
    #[error("{file}: missing required field `globals.{name}`: the {model} model needs the globals {all}")]
    MissingGlobal {
        file: String,
        name: String,
        model: String,
        all: String,
    },
    /// Neither a bundle nor a material.
    #[error("{file}: {reason}")]
    NotRecognized { file: String, reason: String },
    /// The operating system refused (native helpers only).
    #[error("{file}: {msg}")]
    Io { file: String, msg: String },
}

fn more_text(more: usize) -> String {
    if more == 0 {
        String::new()
    } else {
        format!(" (and {more} more bad pixel(s) in this image)")
    }
}

/// Returned by a check that must not go on; the problem itself is in [`Problems`].
#[derive(Debug)]
pub(crate) struct Stop(());

/// Where checks put what they find: either every problem (`collect`) or just the first
/// (`first`, which makes the next report return [`Stop`]).
pub(crate) struct Problems {
    list: Vec<BundleError>,
    first_only: bool,
}

impl Problems {
    pub(crate) fn collect() -> Self {
        Self {
            list: Vec::new(),
            first_only: false,
        }
    }
    pub(crate) fn first() -> Self {
        Self {
            list: Vec::new(),
            first_only: true,
        }
    }
    /// Records a problem after which checking can go on (in collect mode).
    pub(crate) fn report(&mut self, e: BundleError) -> Result<(), Stop> {
        self.list.push(e);
        if self.first_only {
            Err(Stop(()))
        } else {
            Ok(())
        }
    }
    /// Records a problem after which nothing more can be checked.
    pub(crate) fn fatal(&mut self, e: BundleError) -> Stop {
        self.list.push(e);
        Stop(())
    }
    /// Stops if anything was reported since `mark` (a value of [`Problems::len`]).
    pub(crate) fn stop_if_new(&self, mark: usize) -> Result<(), Stop> {
        if self.list.len() > mark {
            Err(Stop(()))
        } else {
            Ok(())
        }
    }
    pub(crate) fn len(&self) -> usize {
        self.list.len()
    }
    /// Runs a check and turns the outcome into the public result: the value when no
    /// problem was found, else every problem found (never an empty list).
    pub(crate) fn run<T>(
        mut self,
        check: impl FnOnce(&mut Problems) -> Result<T, Stop>,
    ) -> Result<T, Vec<BundleError>> {
        let out = check(&mut self);
        match out {
            Ok(v) if self.list.is_empty() => Ok(v),
            _ => {
                if self.list.is_empty() {
                    // A Stop can only be made by reporting; keep the promise anyway.
                    self.list.push(BundleError::NotRecognized {
                        file: String::new(),
                        reason: "check stopped without naming a problem".into(),
                    });
                }
                Err(self.list)
            }
        }
    }
}

/// The first problem of a failed check (loaders fail with the first).
pub(crate) fn first_error<T>(r: Result<T, Vec<BundleError>>) -> Result<T, BundleError> {
    r.map_err(|v| {
        v.into_iter().next().unwrap_or(BundleError::NotRecognized {
            file: String::new(),
            reason: "check failed without naming a problem".into(),
        })
    })
}
