//! What a dropped or picked file is: a fitted material (`.laminamat`) or a capture bundle
//! (`.lamina`), read and checked by `lamina-core`'s validator from the bytes alone. A bad
//! upload is one message naming the file, with every problem the validator found.

use lamina_core::bundle::io;
use lamina_core::bundle::Bundle;
use lamina_core::material::Material;

pub enum Upload {
    Material(Box<Material>),
    Bundle(Box<Bundle>),
}

/// Reads `bytes` (a zip) uploaded as `name`.
pub fn parse(name: &str, bytes: &[u8]) -> Result<Upload, String> {
    let files = io::zip_to_files(bytes).map_err(|e| format!("{name}: {e}"))?;
    let problems = |v: Vec<io::BundleError>| {
        let lines: Vec<String> = v.iter().map(|e| e.to_string()).collect();
        format!("{name}: {}", lines.join("\n"))
    };
    match io::detect_files(&files) {
        Some(io::Artifact::Material) => io::check_material_files(&files)
            .map(|m| Upload::Material(Box::new(m)))
            .map_err(problems),
        Some(io::Artifact::Bundle) => io::check_bundle_files(&files)
            .map(|b| Upload::Bundle(Box::new(b)))
            .map_err(problems),
        None => Err(format!(
            "{name}: neither manifest.json (a .lamina capture bundle) nor material.json (a \
             .laminamat material) at the root of the archive"
        )),
    }
}

/// A one-line summary of an upload.
pub fn summary(name: &str, u: &Upload) -> String {
    match u {
        Upload::Material(m) => format!(
            "{name}: {} material, {}×{} texels",
            match m.model {
                lamina_core::material::ModelKind::Basic => "basic",
                lamina_core::material::ModelKind::Layered => "layered",
            },
            m.width,
            m.height
        ),
        Upload::Bundle(b) => format!(
            "{name}: capture bundle, {} cameras, {} lights, {} captures",
            b.manifest.cameras.len(),
            b.manifest.lights.len(),
            b.manifest.captures.len()
        ),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use lamina_core::material::ModelKind;

    #[test]
    fn garbage_names_the_file_and_a_material_round_trips() {
        let e = parse("broken.lamina", b"not a zip at all")
            .err()
            .expect("an error");
        assert!(e.starts_with("broken.lamina: "), "{e}");
        let m = lamina_core::examples::make("example:leaf", ModelKind::Layered, 32, 1)
            .expect("example");
        let bytes = io::write_material_zip(&m).expect("zip");
        let u = parse("leaf.laminamat", &bytes).expect("valid material");
        assert_eq!(
            summary("leaf.laminamat", &u),
            format!(
                "leaf.laminamat: layered material, {}×{} texels",
                m.width, m.height
            )
        );
    }
}
