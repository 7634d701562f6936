//! Output paths checked before any work starts: distinct from each other and from the inputs,
//! their folders created and writable, stale temporaries of a killed run removed. A command
//! calls these first, so that a bad `--out` fails at once instead of after an hour of work,
//! and no output can overwrite another or an input.
use std::path::{Component, Path, PathBuf};

use anyhow::{bail, Context, Result};

/// `path` made absolute and normalised lexically (`.` and `..` removed), with its folder
/// resolved through symbolic links where it exists, so that two spellings of one file compare
/// equal.
pub fn normalized(path: &Path) -> PathBuf {
    let abs = if path.is_absolute() {
        path.to_path_buf()
    } else {
        std::env::current_dir()
            .map(|d| d.join(path))
            .unwrap_or_else(|_| path.to_path_buf())
    };
    let mut out = PathBuf::new();
    for c in abs.components() {
        match c {
            Component::CurDir => {}
            Component::ParentDir => {
                out.pop();
            }
            c => out.push(c),
        }
    }
    match (out.parent(), out.file_name()) {
        (Some(dir), Some(name)) => match dir.canonicalize() {
            Ok(d) => d.join(name),
            Err(_) => out,
        },
        _ => out,
    }
}

/// A file or folder a command reads or writes, and the option that names it.
#[derive(Clone, Debug)]
pub struct NamedPath {
    /// How the user named it: `--out`, `the JSON beside --out`, …
    pub what: String,
    pub path: PathBuf,
}

impl NamedPath {
    pub fn new(what: impl Into<String>, path: impl Into<PathBuf>) -> Self {
        Self {
            what: what.into(),
            path: path.into(),
        }
    }
}

/// Refuses two outputs that name the same file, and an output that names an input.
pub fn check_distinct(outputs: &[NamedPath], inputs: &[NamedPath]) -> Result<()> {
    let outs: Vec<PathBuf> = outputs.iter().map(|o| normalized(&o.path)).collect();
    for i in 0..outputs.len() {
        for j in i + 1..outputs.len() {
            if outs[i] == outs[j] {
                bail!(
                    "{} and {} are the same file ({}): one would overwrite the other",
                    outputs[i].what,
                    outputs[j].what,
                    outputs[i].path.display()
                );
            }
        }
        for inp in inputs {
            if normalized(&inp.path) == outs[i] {
                bail!(
                    "{} ({}) is the input {}: it would be overwritten",
                    outputs[i].what,
                    outputs[i].path.display(),
                    inp.what
                );
            }
        }
    }
    Ok(())
}

/// Creates `dir` (and its parents) and checks that a file can be created in it.
pub fn prepare_dir(what: &str, dir: &Path) -> Result<()> {
    if dir.exists() && !dir.is_dir() {
        bail!("{what} {} exists and is not a folder", dir.display());
    }
    std::fs::create_dir_all(dir)
        .with_context(|| format!("{what}: cannot create the folder {}", dir.display()))?;
    let probe = dir.join(format!(".dpod-write-probe-{}", std::process::id()));
    std::fs::write(&probe, b"")
        .with_context(|| format!("{what}: cannot write into {}", dir.display()))?;
    let _ = std::fs::remove_file(&probe);
    Ok(())
}

/// Checks that the file `path` can be written: it is not a folder, and its folder exists (it
/// is created) and is writable. Nothing is written to `path` itself.
pub fn prepare_file(what: &str, path: &Path) -> Result<()> {
    if path.as_os_str().is_empty() || path.file_name().is_none() {
        bail!("{what} {:?} names no file", path.display().to_string());
    }
    if path.is_dir() {
        bail!("{what} {} is a folder, not a file", path.display());
    }
    prepare_dir(what, &parent_dir(path))?;
    if path.exists() {
        std::fs::OpenOptions::new()
            .append(true)
            .open(path)
            .with_context(|| format!("{what}: {} cannot be overwritten", path.display()))?;
    }
    Ok(())
}

/// The folder of `path` (`.` for a bare file name).
pub fn parent_dir(path: &Path) -> PathBuf {
    match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    }
}

/// Removes the temporaries (`.NAME.PID.N.tmp`) that an atomic write of `path` leaves when the
/// process is killed between writing and renaming.
pub fn remove_stale_temporaries(path: &Path) {
    let Some(name) = path.file_name().map(|n| n.to_string_lossy().into_owned()) else {
        return;
    };
    let prefix = format!(".{name}.");
    let Ok(rd) = std::fs::read_dir(parent_dir(path)) else {
        return;
    };
    for e in rd.flatten() {
        let n = e.file_name().to_string_lossy().into_owned();
        if n.starts_with(&prefix) && n.ends_with(".tmp") {
            let _ = std::fs::remove_file(e.path());
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tmp_dir(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("dpod-outputs-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn two_spellings_of_one_file_collide() {
        let d = tmp_dir("same");
        let a = NamedPath::new("--out", d.join("r.csv"));
        let b = NamedPath::new("--correspondence-errors", d.join("x/../r.csv"));
        let e = check_distinct(&[a.clone(), b], &[])
            .unwrap_err()
            .to_string();
        assert!(e.contains("--out and --correspondence-errors"), "{e}");
        let c = NamedPath::new("--correspondence-errors", d.join("c.csv"));
        check_distinct(&[a.clone(), c], &[]).unwrap();
        let inp = NamedPath::new("--results", d.join("./r.csv"));
        let e = check_distinct(&[a], &[inp]).unwrap_err().to_string();
        assert!(e.contains("is the input --results"), "{e}");
    }

    #[test]
    fn unwritable_and_folder_outputs_are_refused() {
        let d = tmp_dir("prep");
        prepare_file("--out", &d.join("new/sub/r.csv")).unwrap();
        assert!(d.join("new/sub").is_dir());
        let e = prepare_file("--out", &d).unwrap_err().to_string();
        assert!(e.contains("is a folder"), "{e}");
        std::fs::write(d.join("file"), b"x").unwrap();
        let e = format!(
            "{:#}",
            prepare_file("--out", &d.join("file/r.csv")).unwrap_err()
        );
        assert!(e.contains("--out"), "{e}");
    }

    #[test]
    fn stale_temporaries_are_removed() {
        let d = tmp_dir("stale");
        let out = d.join("r.csv");
        std::fs::write(d.join(".r.csv.123.0.tmp"), b"x").unwrap();
        std::fs::write(d.join(".other.csv.123.0.tmp"), b"x").unwrap();
        remove_stale_temporaries(&out);
        assert!(!d.join(".r.csv.123.0.tmp").exists());
        assert!(d.join(".other.csv.123.0.tmp").exists());
    }
}
