//! Owns the rosbag2 `ros2msg` schema text: a small `.msg` parser and the generator of the
//! concatenated definition stored in MCAP schema records.
//!
//! Format (rosbag2_storage_mcap; identical to `rosbags.typesys` `generate_msgdef`): the root
//! type's normalised field lines, then each nested type once, depth-first in order of first
//! use, each introduced by a line of 80 `=` and `MSG: pkg/Type`. Each type lists its
//! constants first, then its fields. Normalised lines drop
//! comments, blank lines and default values, write constants as `type NAME=value`, and
//! spell nested types `pkg/Type`.

use super::msg_text;

/// Errors from parsing `.msg` text (only reachable with a broken registry or a new `.msg`).
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum MsgDefError {
    /// Occurs when a type is used that has no known `.msg` text.
    #[error("message type {0} is not known (no .msg text registered)")]
    UnknownType(String),
    /// Occurs when a `.msg` line is not `type name [default]` or `type NAME=value`.
    #[error("{ty}: cannot parse .msg line {line:?}")]
    BadLine { ty: String, line: String },
}

const PRIMITIVES: &[&str] = &[
    "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16", "int32",
    "uint32", "int64", "uint64", "string", "wstring",
];

/// One parsed `.msg` line.
#[derive(Debug, Clone, PartialEq)]
pub struct FieldLine {
    /// The normalised line (`uint8[] data`, `std_msgs/Header header`, `int8 A=1`).
    pub text: String,
    /// Full name (`pkg/msg/Type`) of a nested message type, if the field has one.
    pub nested: Option<String>,
}

/// Strips a `#` comment, ignoring `#` inside quotes (string constants).
fn strip_comment(line: &str) -> &str {
    let mut quote: Option<char> = None;
    for (i, c) in line.char_indices() {
        match (quote, c) {
            (None, '#') => return &line[..i],
            (None, '"' | '\'') => quote = Some(c),
            (Some(q), c) if c == q => quote = None,
            _ => {}
        }
    }
    line
}

/// Parses `.msg` text of type `ty` (`pkg/msg/Name`) into normalised lines.
pub fn parse_msg(ty: &str, text: &str) -> Result<Vec<FieldLine>, MsgDefError> {
    let pkg = ty.split('/').next().unwrap_or_default();
    let mut out = Vec::new();
    for raw in text.lines() {
        let line = strip_comment(raw).trim();
        if line.is_empty() {
            continue;
        }
        let bad = || MsgDefError::BadLine {
            ty: ty.to_string(),
            line: raw.to_string(),
        };
        let (typ, rest) = line.split_once(char::is_whitespace).ok_or_else(bad)?;
        let rest = rest.trim();
        // Split the array suffix off the type: `float64[9]`, `string[]`, `int8[<=3]`.
        let (base, suffix) = match typ.find('[') {
            Some(i) => (&typ[..i], &typ[i..]),
            None => (typ, ""),
        };
        let base_plain = base.split("<=").next().unwrap_or(base);
        let (type_text, nested) = if PRIMITIVES.contains(&base_plain) {
            (base.to_string(), None)
        } else {
            let (p, name) = match base.split_once('/') {
                Some((p, n)) => (p, n),
                None => (pkg, base),
            };
            if p.is_empty() || name.is_empty() || name.contains('/') {
                return Err(bad());
            }
            (format!("{p}/{name}"), Some(format!("{p}/msg/{name}")))
        };
        let text = if let Some((name, value)) = rest.split_once('=') {
            // Constant: `type NAME=value`.
            format!("{type_text} {}={}", name.trim(), value.trim())
        } else {
            let name = rest.split_whitespace().next().ok_or_else(bad)?;
            format!("{type_text}{suffix} {name}")
        };
        out.push(FieldLine { text, nested });
    }
    Ok(out)
}

/// A type's normalised lines: constants first, then fields, each in file order (as
/// rosbags' `generate_msgdef` writes them).
fn lines_text(lines: &[FieldLine]) -> String {
    let is_constant = |l: &&FieldLine| l.nested.is_none() && l.text.contains('=');
    let mut s = String::new();
    for l in lines
        .iter()
        .filter(is_constant)
        .chain(lines.iter().filter(|l| !is_constant(l)))
    {
        s.push_str(&l.text);
        s.push('\n');
    }
    s
}

/// The full `ros2msg` schema text of `ty` (`pkg/msg/Name`), dependencies resolved through
/// the registry in `msgs`.
pub fn generate(ty: &str) -> Result<String, MsgDefError> {
    let root = parse_msg(
        ty,
        msg_text(ty).ok_or_else(|| MsgDefError::UnknownType(ty.into()))?,
    )?;
    let mut out = lines_text(&root);
    let mut seen: Vec<String> = Vec::new();
    fn visit(
        lines: &[FieldLine],
        seen: &mut Vec<String>,
        out: &mut String,
    ) -> Result<(), MsgDefError> {
        for l in lines {
            let Some(dep) = &l.nested else { continue };
            if seen.contains(dep) {
                continue;
            }
            seen.push(dep.clone());
            let text = msg_text(dep).ok_or_else(|| MsgDefError::UnknownType(dep.clone()))?;
            let dep_lines = parse_msg(dep, text)?;
            out.push_str(&"=".repeat(80));
            out.push_str("\nMSG: ");
            out.push_str(&dep.replacen("/msg/", "/", 1));
            out.push('\n');
            out.push_str(&lines_text(&dep_lines));
            visit(&dep_lines, seen, out)?;
        }
        Ok(())
    }
    visit(&root, &mut seen, &mut out)?;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_defaults_constants_arrays_and_comments() {
        let text = "# doc\nfloat64 w 1.0  # default\nint8 KIND_A=1 # c\nstring S=\"a#b\"\n\
                    geometry_msgs/Pose[] poses\nHeader2 h\nfloat64[9] k\nstring<=8 n\n";
        let l = parse_msg("pkg/msg/T", text).unwrap();
        let t: Vec<_> = l.iter().map(|f| f.text.as_str()).collect();
        assert_eq!(
            t,
            [
                "float64 w",
                "int8 KIND_A=1",
                "string S=\"a#b\"",
                "geometry_msgs/Pose[] poses",
                "pkg/Header2 h",
                "float64[9] k",
                "string<=8 n"
            ]
        );
        assert_eq!(l[3].nested.as_deref(), Some("geometry_msgs/msg/Pose"));
        assert_eq!(l[4].nested.as_deref(), Some("pkg/msg/Header2"));
    }

    #[test]
    fn image_definition_matches_rosbags_layout() {
        let d = generate("sensor_msgs/msg/Image").unwrap();
        let sep = "=".repeat(80);
        let want = format!(
            "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\n\
             uint8 is_bigendian\nuint32 step\nuint8[] data\n{sep}\nMSG: std_msgs/Header\n\
             builtin_interfaces/Time stamp\nstring frame_id\n{sep}\nMSG: builtin_interfaces/Time\n\
             int32 sec\nuint32 nanosec\n"
        );
        assert_eq!(d, want);
    }

    #[test]
    fn unknown_type_is_an_error() {
        assert!(matches!(
            generate("nope/msg/X"),
            Err(MsgDefError::UnknownType(_))
        ));
    }
}
