//! A Python with the interoperability clients of `tests/interop/requirements.txt`:
//! the system's `python3` when it already has them, else a virtual environment under the
//! target directory, made and filled with `pip` on first use. Shared by the station
//! tests and the benches (each includes this file by path), so that both judge our
//! protocols with the same pinned clients and install them the same way.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

/// The modules every interop script imports between them.
const MODULES: &str = "import pymodbus, serial, rtde_receive, ocpp, websockets, schemathesis";

/// `target_tmpdir` is Cargo's `CARGO_TARGET_TMPDIR`, `manifest_dir` the package's root.
/// The error says which step failed (making the environment, or `pip install`).
pub fn find_or_install(target_tmpdir: &Path, manifest_dir: &Path) -> Result<PathBuf, String> {
    let has_them = |python: &Path| {
        Command::new(python)
            .args(["-c", MODULES])
            .stderr(Stdio::null())
            .status()
            .is_ok_and(|s| s.success())
    };
    let system = PathBuf::from("python3");
    if has_them(&system) {
        return Ok(system);
    }
    let venv = target_tmpdir.join("interop-venv");
    let python = venv.join("bin").join("python3");
    if has_them(&python) {
        return Ok(python);
    }
    let made = Command::new("python3")
        .args(["-m", "venv"])
        .arg(&venv)
        .status()
        .map_err(|e| format!("python3 does not run: {e}"))?;
    if !made.success() {
        return Err(format!("cannot create a virtual environment at {venv:?}"));
    }
    let requirements = manifest_dir.join("tests/interop/requirements.txt");
    let installed = Command::new(&python)
        .args(["-m", "pip", "install", "--quiet", "-r"])
        .arg(&requirements)
        .status()
        .map_err(|e| format!("pip does not run: {e}"))?;
    if !installed.success() {
        return Err(format!("pip install -r {requirements:?} failed"));
    }
    Ok(python)
}
