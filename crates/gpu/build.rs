//! Embeds every WGSL file under the workspace's `shaders/` folder into the crate, so the binary
//! needs no files at run time. The generated table maps a path relative to `shaders/`
//! (e.g. `render/nocs_raster.wgsl`) to the file's source, with `#include "path.wgsl"` lines
//! (paths relative to `shaders/`) replaced by that file's text, each file included once. Files
//! named `*.inc.wgsl` are fragments that only make sense inside another shader (they use
//! functions their includer defines): they are included, never embedded on their own.
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

fn collect(dir: &Path, out: &mut Vec<PathBuf>) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    let mut entries: Vec<_> = entries.filter_map(Result::ok).map(|e| e.path()).collect();
    entries.sort();
    for path in entries {
        if path.is_dir() {
            collect(&path, out);
        } else if path.extension().is_some_and(|e| e == "wgsl") {
            out.push(path);
        }
    }
}

fn expand(shaders: &Path, file: &Path, seen: &mut Vec<PathBuf>, out: &mut String) {
    let canon = file
        .canonicalize()
        .unwrap_or_else(|e| panic!("{}: {e}", file.display()));
    if seen.contains(&canon) {
        return;
    }
    seen.push(canon);
    let text = std::fs::read_to_string(file).unwrap_or_else(|e| panic!("{}: {e}", file.display()));
    for line in text.lines() {
        let trimmed = line.trim();
        if let Some(rest) = trimmed.strip_prefix("#include") {
            let name = rest.trim().trim_matches('"');
            let inc = shaders.join(name);
            println!("cargo:rerun-if-changed={}", inc.display());
            expand(shaders, &inc, seen, out);
        } else {
            out.push_str(line);
            out.push('\n');
        }
    }
}

fn main() {
    let manifest = PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").expect("cargo sets this"));
    let shaders = manifest.join("../../shaders");
    println!("cargo:rerun-if-changed={}", shaders.display());
    let out_dir = PathBuf::from(std::env::var("OUT_DIR").expect("cargo sets this"));
    let mut files = Vec::new();
    collect(&shaders, &mut files);
    let mut code = String::from("/// Every embedded WGSL file: (path relative to `shaders/`, source).\npub static SHADERS: &[(&str, &str)] = &[\n");
    for file in &files {
        println!("cargo:rerun-if-changed={}", file.display());
        let rel = file
            .strip_prefix(&shaders)
            .expect("collected under shaders/");
        let rel = rel.to_string_lossy().replace('\\', "/");
        if rel.ends_with(".inc.wgsl") {
            continue;
        }
        let mut expanded = String::new();
        expand(&shaders, file, &mut Vec::new(), &mut expanded);
        let out_file = out_dir.join("wgsl").join(&rel);
        std::fs::create_dir_all(out_file.parent().expect("has a parent")).expect("writable");
        std::fs::write(&out_file, expanded).expect("OUT_DIR is writable");
        writeln!(
            code,
            "    ({rel:?}, include_str!({:?})),",
            out_file.display().to_string()
        )
        .unwrap();
    }
    code.push_str("];\n");
    let out = out_dir.join("shaders.rs");
    std::fs::write(out, code).expect("OUT_DIR is writable");
}
