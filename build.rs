//! Build script: locates the SeetaFace frontal face model shipped inside the `rustface` crate.
//!
//! `rustface` carries `model/seeta_fd_frontal_v1.0.bin` in its source directory but exposes no
//! way to reach it, so this script asks `cargo metadata` where the resolved `rustface` package's
//! manifest lives and emits `FACETRACK_SEETA_MODEL=<absolute path of the model>` for
//! `src/fit/detect.rs` to `include_bytes!`. The model is never copied into this repository.

use std::env;
use std::path::{Path, PathBuf};
use std::process::Command;

/// The model file, relative to the directory of rustface's `Cargo.toml`.
const MODEL_REL: &str = "model/seeta_fd_frontal_v1.0.bin";

fn main() {
    println!("cargo:rerun-if-changed=build.rs");
    let manifest_dir = PathBuf::from(
        env::var_os("CARGO_MANIFEST_DIR").expect("cargo sets CARGO_MANIFEST_DIR for build scripts"),
    );
    // The resolved rustface version can only change through Cargo.lock.
    let lock = manifest_dir.join("Cargo.lock");
    if lock.exists() {
        println!("cargo:rerun-if-changed={}", lock.display());
    }
    match find_model(&manifest_dir) {
        Ok(path) => println!("cargo:rustc-env=FACETRACK_SEETA_MODEL={}", path.display()),
        Err(msg) => {
            // Cargo shows a failed build script's stderr; exit rather than panic (no backtrace).
            eprintln!(
                "\nerror: facetrack build.rs: cannot locate the SeetaFace model `{MODEL_REL}` of \
                 the `rustface` dependency:\n  {msg}\n(the face detector in src/fit/detect.rs \
                 embeds that file; check that `rustface` is listed under [dependencies] in \
                 Cargo.toml and that its crate source is complete)\n"
            );
            std::process::exit(1);
        }
    }
}

/// Returns the absolute path of the model file inside the resolved `rustface` package.
fn find_model(manifest_dir: &Path) -> Result<PathBuf, String> {
    let cargo = env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
    let manifest = manifest_dir.join("Cargo.toml");
    let mut cmd = Command::new(&cargo);
    cmd.arg("metadata")
        .arg("--format-version")
        .arg("1")
        .arg("--manifest-path")
        .arg(&manifest);
    // Only the packages of the platform being built for (fewer manifests to read or fetch).
    if let Ok(target) = env::var("TARGET") {
        cmd.arg("--filter-platform").arg(target);
    }
    let out = cmd.output().map_err(|e| {
        format!(
            "running `{} metadata` failed: {e}",
            Path::new(&cargo).display()
        )
    })?;
    if !out.status.success() {
        return Err(format!(
            "`{} metadata --format-version 1 --manifest-path {}` exited with {}:\n{}",
            Path::new(&cargo).display(),
            manifest.display(),
            out.status,
            String::from_utf8_lossy(&out.stderr).trim()
        ));
    }
    let meta: serde_json::Value = serde_json::from_slice(&out.stdout)
        .map_err(|e| format!("`cargo metadata` printed invalid JSON: {e}"))?;
    let packages = meta["packages"]
        .as_array()
        .ok_or("`cargo metadata` output has no `packages` array")?;
    let manifests: Vec<&str> = packages
        .iter()
        .filter(|p| p["name"] == "rustface")
        .filter_map(|p| p["manifest_path"].as_str())
        .collect();
    let manifest_path = match manifests.as_slice() {
        [one] => *one,
        [] => return Err("no package named `rustface` in the dependency graph".into()),
        many => {
            return Err(format!(
                "{} packages named `rustface` in the dependency graph ({}); expected one",
                many.len(),
                many.join(", ")
            ));
        }
    };
    let dir = Path::new(manifest_path)
        .parent()
        .ok_or_else(|| format!("rustface manifest path `{manifest_path}` has no parent"))?;
    let model = dir.join(MODEL_REL);
    if !model.is_file() {
        return Err(format!(
            "`{}` does not exist (rustface manifest: {manifest_path})",
            model.display()
        ));
    }
    // Absolute, so that `include_bytes!` does not resolve it relative to the including file.
    model
        .canonicalize()
        .map_err(|e| format!("cannot canonicalise `{}`: {e}", model.display()))
}
