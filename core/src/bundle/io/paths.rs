//! Path hygiene: every path that comes from outside (a zip entry, a key of a file map, a
//! path named in a manifest, a texture name) must stay inside the bundle root before it
//! is looked up or written.

/// Why `path` is not a safe relative path inside the root, or `None` if it is.
///
/// Safe means: not empty, `/`-separated, relative, no `.` or `..` or empty component, no
/// backslash, no `:` (drive letters, Windows streams), no control characters, at most
/// [`MAX_PATH_BYTES`] bytes and [`MAX_PATH_DEPTH`] components. A trailing `/` (a zip
/// directory entry) is allowed only when `dir_ok`.
pub(crate) fn unsafe_reason(path: &str, dir_ok: bool) -> Option<&'static str> {
    if path.is_empty() {
        return Some("it is empty");
    }
    if path.len() > MAX_PATH_BYTES {
        return Some("it is too long");
    }
    if path.contains('\\') {
        return Some("it contains a backslash");
    }
    if path.starts_with('/') {
        return Some("it is absolute");
    }
    if path.contains(':') {
        return Some("it contains ':' (a drive letter or stream name)");
    }
    if path.chars().any(char::is_control) {
        return Some("it contains a control character");
    }
    let body = match path.strip_suffix('/') {
        Some(b) if dir_ok => b,
        Some(_) => return Some("it names a folder, not a file"),
        None => path,
    };
    let mut depth = 0;
    for part in body.split('/') {
        depth += 1;
        match part {
            "" => return Some("it has an empty component"),
            "." => return Some("it has a '.' component"),
            ".." => return Some("it climbs out with '..'"),
            _ => {}
        }
    }
    if depth > MAX_PATH_DEPTH {
        return Some("it is nested too deeply");
    }
    None
}

/// Longest path accepted, in bytes.
pub const MAX_PATH_BYTES: usize = 1024;
/// Deepest path accepted, in components.
pub const MAX_PATH_DEPTH: usize = 16;

/// Whether `name` can be used as one file-name component we write (`<name>.exr`):
/// ASCII letters, digits, `_`, `-`, `.`, not starting with `.`.
pub(crate) fn is_plain_name(name: &str) -> bool {
    !name.is_empty()
        && name.len() <= 128
        && !name.starts_with('.')
        && name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.'))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn safe_paths_pass() {
        for p in [
            "manifest.json",
            "images/front0_f0.exr",
            "raw/a/b/c.dng",
            "a..b",
        ] {
            assert_eq!(unsafe_reason(p, false), None, "{p}");
        }
        assert_eq!(unsafe_reason("images/", true), None);
    }

    #[test]
    fn escaping_paths_fail() {
        for p in [
            "",
            "../x",
            "a/../../x",
            "/etc/passwd",
            "images\\a.exr",
            "C:/x",
            "a//b",
            "./a",
            "a/./b",
            "a\u{0}b",
            "images/",
        ] {
            assert!(unsafe_reason(p, false).is_some(), "{p:?}");
        }
        assert!(unsafe_reason(&"a/".repeat(20), true).is_some());
    }

    #[test]
    fn plain_names() {
        assert!(is_plain_name("albedo_front"));
        assert!(!is_plain_name("../x"));
        assert!(!is_plain_name(".hidden"));
        assert!(!is_plain_name("a/b"));
    }
}
