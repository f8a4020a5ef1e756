//! Structural checks of the JSON files before they are turned into typed values: every
//! required field present, every field of the right JSON type, each problem reported
//! with its full path (`cameras[2].world_to_camera[1]`) and its file.
//!
//! serde alone would stop at the first problem and say only "missing field `fx`"; these
//! checks find all of them and say which camera.

use super::error::{BundleError, Problems, Stop};
use serde_json::{Map, Value};

/// The JSON type a field must have.
pub(crate) enum Ty {
    Str,
    Num,
    /// A non-negative integer that fits `u32`.
    U32,
    Bool,
    /// `"front"` or `"back"`.
    Side,
    /// An array of exactly `n` numbers.
    Nums(usize),
    /// A 4×4 array of arrays of numbers.
    Mat4,
    /// Anything (kept as it is).
    Any,
    /// An object whose values are strings.
    StrMap,
    /// An object whose values are numbers.
    NumMap,
    /// An object with these fields.
    Obj(&'static [Field]),
    /// An array of objects with these fields.
    List(&'static [Field]),
}

/// One field of an object: its name, type, and whether it must be present.
pub(crate) struct Field {
    pub name: &'static str,
    pub ty: Ty,
    pub required: bool,
}

pub(crate) const fn req(name: &'static str, ty: Ty) -> Field {
    Field {
        name,
        ty,
        required: true,
    }
}
pub(crate) const fn opt(name: &'static str, ty: Ty) -> Field {
    Field {
        name,
        ty,
        required: false,
    }
}

/// A short description of a JSON value's type, for messages.
pub(crate) fn describe(v: &Value) -> String {
    match v {
        Value::Null => "null".into(),
        Value::Bool(b) => format!("the boolean {b}"),
        Value::Number(n) => format!("the number {n}"),
        Value::String(s) => {
            let mut t: String = s.chars().take(40).collect();
            if t.len() < s.len() {
                t.push('…');
            }
            format!("the string \"{t}\"")
        }
        Value::Array(a) => format!("an array of {} element(s)", a.len()),
        Value::Object(_) => "an object".into(),
    }
}

pub(crate) fn join(prefix: &str, name: &str) -> String {
    if prefix.is_empty() {
        name.to_string()
    } else {
        format!("{prefix}.{name}")
    }
}

fn wrong(p: &mut Problems, file: &str, field: &str, expected: &str, v: &Value) -> Result<(), Stop> {
    p.report(BundleError::WrongType {
        file: file.into(),
        field: field.into(),
        expected: expected.into(),
        found: describe(v),
    })
}

/// Checks the fields of `obj` (at `prefix`) against `fields`, reporting every problem.
pub(crate) fn check_object(
    p: &mut Problems,
    file: &str,
    prefix: &str,
    obj: &Map<String, Value>,
    fields: &[Field],
) -> Result<(), Stop> {
    for f in fields {
        let path = join(prefix, f.name);
        match obj.get(f.name) {
            None => {
                if f.required {
                    p.report(BundleError::MissingField {
                        file: file.into(),
                        field: path,
                    })?;
                }
            }
            Some(v) => check_value(p, file, &path, v, &f.ty)?,
        }
    }
    Ok(())
}

/// Checks one value against its type.
pub(crate) fn check_value(
    p: &mut Problems,
    file: &str,
    path: &str,
    v: &Value,
    ty: &Ty,
) -> Result<(), Stop> {
    match ty {
        Ty::Any => Ok(()),
        Ty::Str => {
            if v.is_string() {
                Ok(())
            } else {
                wrong(p, file, path, "a string", v)
            }
        }
        Ty::Num => {
            if v.is_number() {
                Ok(())
            } else {
                wrong(p, file, path, "a number", v)
            }
        }
        Ty::U32 => match v.as_u64() {
            Some(n) if n <= u64::from(u32::MAX) => Ok(()),
            _ => wrong(p, file, path, "a non-negative integer", v),
        },
        Ty::Bool => {
            if v.is_boolean() {
                Ok(())
            } else {
                wrong(p, file, path, "true or false", v)
            }
        }
        Ty::Side => match v.as_str() {
            Some("front") | Some("back") => Ok(()),
            Some(_) => p.report(BundleError::BadValue {
                file: file.into(),
                field: path.into(),
                value: describe(v),
                reason: "must be \"front\" or \"back\"".into(),
            }),
            None => wrong(p, file, path, "the string \"front\" or \"back\"", v),
        },
        Ty::Nums(n) => check_nums(p, file, path, v, *n),
        Ty::Mat4 => match v.as_array() {
            Some(rows) if rows.len() == 4 => {
                for (i, r) in rows.iter().enumerate() {
                    check_nums(p, file, &format!("{path}[{i}]"), r, 4)?;
                }
                Ok(())
            }
            _ => wrong(p, file, path, "a 4×4 array of arrays of numbers", v),
        },
        Ty::StrMap | Ty::NumMap => match v.as_object() {
            Some(m) => {
                for (k, x) in m {
                    let kp = join(path, k);
                    if matches!(ty, Ty::StrMap) {
                        check_value(p, file, &kp, x, &Ty::Str)?;
                    } else {
                        check_value(p, file, &kp, x, &Ty::Num)?;
                    }
                }
                Ok(())
            }
            None => wrong(p, file, path, "an object", v),
        },
        Ty::Obj(fields) => match v.as_object() {
            Some(m) => check_object(p, file, path, m, fields),
            None => wrong(p, file, path, "an object", v),
        },
        Ty::List(fields) => match v.as_array() {
            Some(items) => {
                for (i, item) in items.iter().enumerate() {
                    let ip = format!("{path}[{i}]");
                    match item.as_object() {
                        Some(m) => check_object(p, file, &ip, m, fields)?,
                        None => wrong(p, file, &ip, "an object", item)?,
                    }
                }
                Ok(())
            }
            None => wrong(p, file, path, "an array", v),
        },
    }
}

fn check_nums(p: &mut Problems, file: &str, path: &str, v: &Value, n: usize) -> Result<(), Stop> {
    match v.as_array() {
        Some(a) if a.len() == n => {
            for (i, x) in a.iter().enumerate() {
                if !x.is_number() {
                    wrong(p, file, &format!("{path}[{i}]"), "a number", x)?;
                }
            }
            Ok(())
        }
        _ => wrong(p, file, path, &format!("an array of {n} numbers"), v),
    }
}

/// Parses a JSON file (at most `max_bytes`) into an object, checking `format` and
/// `version` first: a file of another format or an unknown version is not checked
/// further, its other fields may mean something else.
pub(crate) fn parse_header(
    p: &mut Problems,
    file: &str,
    bytes: &[u8],
    max_bytes: u64,
    format: &str,
    version: u32,
) -> Result<Map<String, Value>, Stop> {
    if bytes.len() as u64 > max_bytes {
        return Err(p.fatal(BundleError::TooLarge {
            file: file.into(),
            what: "the JSON file".into(),
            bytes: bytes.len() as u64,
            max: max_bytes,
        }));
    }
    let value: Value = serde_json::from_slice(bytes).map_err(|e| {
        p.fatal(BundleError::Json {
            file: file.into(),
            msg: e.to_string(),
        })
    })?;
    let Value::Object(obj) = value else {
        return Err(p.fatal(BundleError::WrongType {
            file: file.into(),
            field: "(top level)".into(),
            expected: "an object".into(),
            found: describe(&value),
        }));
    };
    let mark = p.len();
    match obj.get("format") {
        None => p.report(BundleError::MissingField {
            file: file.into(),
            field: "format".into(),
        })?,
        Some(Value::String(s)) if s == format => {}
        Some(v) => p.report(BundleError::WrongFormat {
            file: file.into(),
            found: describe(v),
            expected: format.into(),
        })?,
    }
    match obj.get("version") {
        None => p.report(BundleError::MissingField {
            file: file.into(),
            field: "version".into(),
        })?,
        Some(v) if v.as_u64() == Some(u64::from(version)) => {}
        Some(v @ Value::Number(_)) => p.report(BundleError::UnknownVersion {
            file: file.into(),
            found: v.to_string(),
            supported: version,
        })?,
        Some(v) => wrong(p, file, "version", "a number", v)?,
    }
    p.stop_if_new(mark)?;
    Ok(obj)
}
