//! Rust codecs generated from `.msg` definitions: one struct per message type, in one
//! module per package, each implementing `RosMessage` with its wire format, its MD5 sum
//! and the `message_definition` text, all from the one definition.

use std::fmt::Write as _;

use super::msgdef::{self, BUILTINS, Definitions, Line};

/// A field's type, resolved.
#[derive(Debug, Clone, PartialEq, Eq)]
enum Ty {
    Builtin(&'static str),
    Message(String),
    Vec(Box<Ty>),
    Array(Box<Ty>, usize),
}

fn parse_ty(package: &str, ty: &str) -> Result<Ty, String> {
    if let Some(inner) = ty.strip_suffix("[]") {
        return Ok(Ty::Vec(Box::new(parse_ty(package, inner)?)));
    }
    if let Some((inner, n)) = ty.strip_suffix(']').and_then(|t| t.rsplit_once('[')) {
        let n: usize = n.parse().map_err(|_| format!("bad array length in {ty:?}"))?;
        return Ok(Ty::Array(Box::new(parse_ty(package, inner)?), n));
    }
    match BUILTINS.iter().find(|b| **b == ty) {
        Some(b) => Ok(Ty::Builtin(b)),
        None => Ok(Ty::Message(msgdef::resolve(package, ty))),
    }
}

fn builtin_rust(b: &str) -> &'static str {
    match b {
        "bool" => "bool",
        "int8" | "byte" => "i8",
        "uint8" | "char" => "u8",
        "int16" => "i16",
        "uint16" => "u16",
        "int32" => "i32",
        "uint32" => "u32",
        "int64" => "i64",
        "uint64" => "u64",
        "float32" => "f32",
        "float64" => "f64",
        "string" => "String",
        "time" => "Time",
        "duration" => "RosDuration",
        _ => unreachable!("not a built-in: {b}"),
    }
}

/// The method of `Writer`/`Reader` for a built-in.
fn builtin_method(b: &str) -> &'static str {
    match builtin_rust(b) {
        "String" => "string",
        "Time" => "time",
        "RosDuration" => "duration",
        other => other,
    }
}

fn message_path(full: &str) -> String {
    let (pkg, name) = full.split_once('/').unwrap_or(("", full));
    format!("super::{pkg}::{name}")
}

fn rust_ty(ty: &Ty) -> String {
    match ty {
        Ty::Builtin(b) => builtin_rust(b).into(),
        Ty::Message(m) => message_path(m),
        Ty::Vec(t) => format!("Vec<{}>", rust_ty(t)),
        Ty::Array(t, n) => format!("[{}; {n}]", rust_ty(t)),
    }
}

/// The fewest bytes a value of the type takes on the wire.
fn min_size(defs: &Definitions, ty: &Ty) -> Result<usize, String> {
    Ok(match ty {
        Ty::Builtin(b) => match builtin_rust(b) {
            "bool" | "i8" | "u8" => 1,
            "i16" | "u16" => 2,
            "i32" | "u32" | "f32" | "String" => 4,
            _ => 8,
        },
        Ty::Message(m) => {
            let text = defs.get(m).ok_or_else(|| format!("unknown message type {m}"))?;
            let package = m.split('/').next().unwrap_or("");
            let mut sum = 0;
            for line in msgdef::lines(text) {
                if let Line::Field { ty, .. } = line {
                    sum += min_size(defs, &parse_ty(package, ty)?)?;
                }
            }
            sum
        }
        Ty::Vec(_) => 4,
        Ty::Array(t, n) => n * min_size(defs, t)?,
    })
}

/// Statements writing the value behind the reference `v`.
fn encode(ty: &Ty, v: &str, depth: usize, out: &mut String) {
    let x = format!("x{depth}");
    match ty {
        Ty::Builtin("string") => {
            let _ = writeln!(out, "w.string({v});");
        }
        Ty::Builtin(b) => {
            let _ = writeln!(out, "w.{}(*{v});", builtin_method(b));
        }
        Ty::Message(_) => {
            let _ = writeln!(out, "{v}.encode(w);");
        }
        Ty::Vec(t) if matches!(**t, Ty::Builtin("uint8")) => {
            let _ = writeln!(out, "w.bytes({v});");
        }
        Ty::Vec(t) => {
            let _ = writeln!(out, "w.len({v}.len());\nfor {x} in {v}.iter() {{");
            encode(t, &x, depth + 1, out);
            out.push_str("}\n");
        }
        Ty::Array(t, _) => {
            let _ = writeln!(out, "for {x} in {v}.iter() {{");
            encode(t, &x, depth + 1, out);
            out.push_str("}\n");
        }
    }
}

/// An expression that reads a value of the type from `r`.
fn decode(defs: &Definitions, ty: &Ty, depth: usize) -> Result<String, String> {
    Ok(match ty {
        Ty::Builtin(b) => format!("r.{}()?", builtin_method(b)),
        Ty::Message(m) => format!("<{} as RosMessage>::decode(r)?", message_path(m)),
        Ty::Vec(t) if matches!(**t, Ty::Builtin("uint8")) => "r.bytes()?".into(),
        Ty::Vec(t) => format!(
            "{{ let n = r.len({})?; let mut v{depth} = Vec::with_capacity(n); for _ in 0..n {{ v{depth}.push({}); }} v{depth} }}",
            min_size(defs, t)?,
            decode(defs, t, depth + 1)?
        ),
        Ty::Array(t, n) => format!(
            "{{ let mut a{depth}: [{}; {n}] = std::array::from_fn(|_| Default::default()); for x in a{depth}.iter_mut() {{ *x = {}; }} a{depth} }}",
            rust_ty(t),
            decode(defs, t, depth + 1)?
        ),
    })
}

/// An expression: whether every floating-point value under the place `v` (a reference) is finite.
fn finite(ty: &Ty, v: &str, depth: usize) -> Option<String> {
    let x = format!("x{depth}");
    match ty {
        Ty::Builtin("float32" | "float64") => Some(format!("{v}.is_finite()")),
        Ty::Builtin(_) => None,
        Ty::Message(_) => Some(format!("{v}.is_finite()")),
        Ty::Vec(t) | Ty::Array(t, _) => finite(t, &x, depth + 1).map(|inner| format!("{v}.iter().all(|{x}| {inner})")),
    }
}

fn field_name(name: &str) -> String {
    const KEYWORDS: &[&str] = &[
        "as", "break", "const", "continue", "crate", "else", "enum", "extern", "false", "fn", "for", "if", "impl",
        "in", "let", "loop", "match", "mod", "move", "mut", "pub", "ref", "return", "static", "struct", "trait",
        "true", "type", "unsafe", "use", "where", "while", "async", "await", "dyn", "abstract", "become", "box", "do",
        "final", "macro", "override", "priv", "typeof", "unsized", "virtual", "yield", "try", "gen",
    ];
    if KEYWORDS.contains(&name) {
        format!("r#{name}")
    } else {
        name.into()
    }
}

fn constant(ty: &str, name: &str, value: &str) -> Result<String, String> {
    let rust = match BUILTINS.iter().find(|b| **b == ty) {
        Some(&"string") => return Ok(format!("pub const {name}: &'static str = {value:?};\n")),
        Some(&"time" | &"duration") | None => return Err(format!("constant {name} of type {ty} is not allowed")),
        Some(b) => builtin_rust(b),
    };
    let value = match rust {
        "bool" => match value {
            "True" | "true" | "1" => "true".to_owned(),
            "False" | "false" | "0" => "false".to_owned(),
            _ => return Err(format!("bad bool constant {name}={value}")),
        },
        "f32" | "f64" => {
            let v: f64 = value.parse().map_err(|_| format!("bad constant {name}={value}"))?;
            format!("{v:?}")
        }
        _ => {
            let v: i128 = value.parse().map_err(|_| format!("bad constant {name}={value}"))?;
            v.to_string()
        }
    };
    Ok(format!("pub const {name}: {rust} = {value};\n"))
}

/// The Rust source of one message type.
fn message(defs: &Definitions, full: &str) -> Result<String, String> {
    let text = &defs[full];
    let (package, name) = full.split_once('/').ok_or_else(|| format!("bad type name {full}"))?;
    let mut fields = Vec::new();
    let mut constants = String::new();
    for line in msgdef::lines(text) {
        match line {
            Line::Field { ty, name } => fields.push((field_name(name), parse_ty(package, ty)?)),
            Line::Constant { ty, name, value } => constants.push_str(&constant(ty, name, value)?),
        }
    }
    let md5 = msgdef::compute_md5(defs, full)?;
    let definition = msgdef::full_definition(defs, full)?;
    let mut out = String::new();
    let _ = writeln!(
        out,
        "/// `{full}`, generated from `msg/{full}.msg`.\n#[derive(Debug, Clone, PartialEq)]\npub struct {name} {{"
    );
    for (f, ty) in &fields {
        let _ = writeln!(out, "    pub {f}: {},", rust_ty(ty));
    }
    out.push_str("}\n\n");
    let _ = writeln!(
        out,
        "impl Default for {name} {{\n    fn default() -> Self {{\n        Self {{"
    );
    for (f, ty) in &fields {
        let init = if matches!(ty, Ty::Array(..)) {
            "std::array::from_fn(|_| Default::default())"
        } else {
            "Default::default()"
        };
        let _ = writeln!(out, "            {f}: {init},");
    }
    out.push_str("        }\n    }\n}\n\n");
    if !constants.is_empty() {
        let _ = writeln!(out, "impl {name} {{\n{constants}}}\n");
    }
    let _ = writeln!(out, "impl RosMessage for {name} {{");
    let _ = writeln!(out, "    const TYPE: &'static str = {full:?};");
    let _ = writeln!(out, "    const MD5: &'static str = {md5:?};");
    let _ = writeln!(out, "    const DEFINITION: &'static str = {definition:?};");
    let _ = writeln!(
        out,
        "    const MIN_SIZE: usize = {};",
        min_size(defs, &Ty::Message(full.into()))?
    );
    let _ = writeln!(
        out,
        "    #[allow(unused_variables)]\n    fn encode(&self, w: &mut Writer) {{"
    );
    for (f, ty) in &fields {
        let mut body = String::new();
        let place = format!("(&self.{f})");
        encode(ty, &place, 0, &mut body);
        out.push_str(&body);
    }
    out.push_str("    }\n");
    let _ = writeln!(
        out,
        "    #[allow(unused_variables)]\n    fn decode(r: &mut Reader<'_>) -> Result<Self, DecodeError> {{\n        Ok(Self {{"
    );
    for (f, ty) in &fields {
        let _ = writeln!(out, "            {f}: {},", decode(defs, ty, 0)?);
    }
    out.push_str("        })\n    }\n");
    let checks: Vec<String> = fields
        .iter()
        .filter_map(|(f, ty)| finite(ty, &format!("(&self.{f})"), 0))
        .collect();
    let _ = writeln!(
        out,
        "    fn is_finite(&self) -> bool {{\n        {}\n    }}\n}}\n",
        if checks.is_empty() {
            "true".into()
        } else {
            checks.join(" && ")
        }
    );
    Ok(out)
}

/// The Rust source of every definition: `pub mod <package> { ... }` each.
pub fn generate(defs: &Definitions) -> Result<String, String> {
    let mut packages: std::collections::BTreeMap<&str, Vec<&str>> = Default::default();
    for full in defs.keys() {
        let (pkg, _) = full.split_once('/').ok_or_else(|| format!("bad type name {full}"))?;
        packages.entry(pkg).or_default().push(full);
    }
    let mut out = String::from("// Generated by build.rs from the .msg files. Do not edit.\n\n");
    for (pkg, types) in packages {
        let _ = writeln!(
            out,
            "/// The `{pkg}` package.\n#[allow(unused_parens, clippy::all)]\npub mod {pkg} {{\n#[allow(unused_imports)]\nuse crate::msgs::RosMessage;\n#[allow(unused_imports)]\nuse crate::wire::{{DecodeError, Reader, RosDuration, Time, Writer}};\n"
        );
        for full in types {
            out.push_str(&message(defs, full)?);
        }
        out.push_str("}\n\n");
    }
    Ok(out)
}
