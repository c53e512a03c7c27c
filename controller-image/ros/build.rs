//! Generates the message codecs from the `.msg` files: `msg/` for the crate, and
//! `tests/msg/` (every built-in type, arrays and constants) added for its unit tests.

use std::path::Path;

#[path = "src/msgdef.rs"]
#[allow(dead_code)]
mod msgdef;

#[path = "build/codegen.rs"]
mod codegen;

fn generate(dirs: &[&Path], out: &Path) {
    let mut defs = msgdef::Definitions::new();
    for dir in dirs {
        println!("cargo::rerun-if-changed={}", dir.display());
        let more = msgdef::read_dir(dir).unwrap_or_else(|e| panic!("reading {}: {e}", dir.display()));
        for name in more.keys() {
            let (pkg, _) = name.split_once('/').unwrap_or_default();
            println!("cargo::rerun-if-changed={}", dir.join(pkg).display());
        }
        defs.extend(more);
    }
    let code = codegen::generate(&defs).unwrap_or_else(|e| panic!("generating the codecs: {e}"));
    std::fs::write(out, code).unwrap_or_else(|e| panic!("writing {}: {e}", out.display()));
}

fn main() {
    // At run time, not env!(): a build script compiled once serves every checkout that
    // shares the target directory, wherever it is.
    let root = std::path::PathBuf::from(std::env::var_os("CARGO_MANIFEST_DIR").expect("cargo sets CARGO_MANIFEST_DIR"));
    let out = std::path::PathBuf::from(std::env::var_os("OUT_DIR").unwrap_or_default());
    println!("cargo::rerun-if-changed=build/codegen.rs");
    println!("cargo::rerun-if-changed=src/msgdef.rs");
    generate(&[&root.join("msg")], &out.join("msgs.rs"));
    generate(&[&root.join("msg"), &root.join("tests/msg")], &out.join("test_msgs.rs"));
}
