//! Shared helpers of the backbone tests: the Python reference generator and tensor comparisons.
#![allow(dead_code)]

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;
use tch::Tensor;

pub fn repo() -> PathBuf {
    { let d = PathBuf::from(env!("CARGO_MANIFEST_DIR")); if d.ends_with("pretrain") { d.parent().unwrap().to_path_buf() } else { d } }
}

/// The project venv's python (`$VIRTUAL_ENV` from scripts/env.sh, else `<repo>/.venv`). Never skips.
pub fn python() -> PathBuf {
    let venv = std::env::var_os("VIRTUAL_ENV").map(PathBuf::from).unwrap_or_else(|| repo().join(".venv"));
    let py = venv.join("bin").join("python");
    assert!(py.is_file(), "the reference tests need the project venv at {} (run scripts/setup.sh, then `source scripts/env.sh`)", py.display());
    py
}

/// Runs tests/python/ref_backbone.py for `case` once per test process; returns its output directory
/// `<CARGO_TARGET_TMPDIR>/backbone_ref/<case>-<pid>` (dirs of finished processes are removed first, so the
/// ~350 MB of the B/14 case do not pile up).
pub fn reference(case: &'static str) -> &'static Path {
    static DIRS: OnceLock<std::sync::Mutex<HashMap<&'static str, &'static Path>>> = OnceLock::new();
    let mut dirs = DIRS.get_or_init(Default::default).lock().unwrap_or_else(|e| e.into_inner());
    dirs.entry(case).or_insert_with(|| {
        let base = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("backbone_ref");
        for e in std::fs::read_dir(&base).into_iter().flatten().flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            let pid = name.rsplit('-').next().unwrap_or_default();
            if !Path::new("/proc").join(pid).exists() {
                let _ = std::fs::remove_dir_all(e.path());
            }
        }
        let dir: &'static Path = Box::leak(base.join(format!("{case}-{}", std::process::id())).into_boxed_path());
        let out = std::process::Command::new(python())
            .arg(repo().join("tests/python/ref_backbone.py"))
            .args(["--case", case, "--out"])
            .arg(dir)
            .output()
            .expect("running ref_backbone.py");
        assert!(out.status.success(), "ref_backbone.py --case {case} failed:\n{}", String::from_utf8_lossy(&out.stderr));
        dir
    })
}

pub fn load_st(path: &Path) -> HashMap<String, Tensor> {
    Tensor::read_safetensors(path).unwrap_or_else(|e| panic!("{}: {e}", path.display())).into_iter().collect()
}

pub fn max_abs(a: &Tensor, b: &Tensor) -> f64 {
    assert_eq!(a.size(), b.size(), "shape mismatch");
    (a.to_kind(tch::Kind::Double) - b.to_kind(tch::Kind::Double)).abs().max().double_value(&[])
}

/// Asserts ≤ tol and returns the measured error (printed by the caller with `--nocapture`).
pub fn assert_close(what: &str, a: &Tensor, b: &Tensor, tol: f64) -> f64 {
    let e = max_abs(a, b);
    println!("{what}: max abs err {e:.3e}");
    assert!(e <= tol, "{what}: max abs err {e:.3e} > {tol:.0e}");
    e
}
