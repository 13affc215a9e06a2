//! Finding, and if needed provisioning, ONNX Runtime's shared library.
//!
//! The only reachable source of `libonnxruntime.so.1.31.1` is the `onnxruntime==1.31.1`
//! wheel on PyPI. Lookup order: `ORT_DYLIB_PATH`, the config's `inference.onnxruntime`,
//! the per-user cache. When none exists, pip downloads the pinned wheel for this machine's
//! architecture, its SHA-256 is checked, and the library is extracted into the cache with an
//! atomic rename, so concurrent first starts cannot see a half-written file.

use std::fs;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::Command;

use sha2::{Digest, Sha256};

/// ONNX Runtime version the `ort` crate's API level targets.
pub const ORT_VERSION: &str = "1.31.1";
/// File name of the library inside the wheel and in the cache.
pub const LIBRARY_FILE: &str = "libonnxruntime.so.1.31.1";
/// Path of the library inside the wheel.
const WHEEL_MEMBER: &str = "onnxruntime/capi/libonnxruntime.so.1.31.1";

/// Serialises provisioning between the threads of one process (processes are kept apart by
/// their own download folders and the atomic rename).
static PROVISIONING: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// A wheel pinned by platform tag and SHA-256 (fixed Python tag so the file is the same on
/// every machine whatever Python it has).
struct PinnedWheel {
    arch: &'static str,
    platform: &'static str,
    sha256: &'static str,
}

const PINNED_WHEELS: [PinnedWheel; 2] = [
    PinnedWheel {
        arch: "x86_64",
        platform: "manylinux_2_28_x86_64",
        sha256: "5752bd508126ae7c49894d3b9d2e83f0c3d487319246d04c444b393308d7ad7f",
    },
    PinnedWheel {
        arch: "aarch64",
        platform: "manylinux_2_28_aarch64",
        sha256: "da05378364c44d4407e463982d2bf8d5e4cfea873283757e48beeb41df97b7f3",
    },
];

/// Why no library could be found or provisioned; the message lists what was tried.
#[derive(Debug, thiserror::Error)]
#[error("ONNX Runtime {ORT_VERSION} not found.\nTried:\n{tried}\nFix: {fix}")]
pub struct RuntimeLibraryError {
    /// One line per place looked at or step taken, with its outcome.
    pub tried: String,
    /// What the user can do.
    pub fix: String,
}

/// Where the library was found.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum LibrarySource {
    /// The `ORT_DYLIB_PATH` variable.
    Environment,
    /// The config key `inference.onnxruntime`.
    Config,
    /// The per-user cache, already filled.
    Cache,
    /// The per-user cache, filled just now from the wheel.
    Provisioned,
}

/// The per-user cache folder: `$TERRASPEC_CACHE_DIR`, else `$XDG_CACHE_HOME/terraspec`,
/// else `~/.cache/terraspec`.
pub fn cache_dir() -> PathBuf {
    if let Some(dir) = std::env::var_os("TERRASPEC_CACHE_DIR") {
        return PathBuf::from(dir);
    }
    let base = std::env::var_os("XDG_CACHE_HOME")
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".cache")))
        .unwrap_or_else(std::env::temp_dir);
    base.join("terraspec")
}

/// Cached library path.
pub fn cached_library() -> PathBuf {
    cache_dir().join(format!("onnxruntime-{ORT_VERSION}")).join(LIBRARY_FILE)
}

/// Finds the library, provisioning it into the cache when absent. `progress` receives a
/// line per step of a download, which can take a minute.
pub fn locate(
    configured: Option<&Path>,
    progress: &mut dyn FnMut(&str),
) -> Result<(PathBuf, LibrarySource), RuntimeLibraryError> {
    let mut tried = Vec::new();
    if let Some(p) = std::env::var_os("ORT_DYLIB_PATH") {
        let p = PathBuf::from(p);
        if p.is_file() {
            return Ok((p, LibrarySource::Environment));
        }
        tried.push(format!("  ORT_DYLIB_PATH={}: no such file", p.display()));
    }
    if let Some(p) = configured {
        if p.is_file() {
            return Ok((p.to_path_buf(), LibrarySource::Config));
        }
        tried.push(format!("  inference.onnxruntime = {:?}: no such file", p.display().to_string()));
    }
    let cached = cached_library();
    if cached.is_file() {
        return Ok((cached, LibrarySource::Cache));
    }
    // One download per process at a time; another thread may have finished it meanwhile.
    let _guard = PROVISIONING.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
    if cached.is_file() {
        return Ok((cached, LibrarySource::Cache));
    }
    tried.push(format!("  cache {}: absent, provisioning", cached.display()));
    match provision(&cached, progress) {
        Ok(()) => Ok((cached, LibrarySource::Provisioned)),
        Err(step) => {
            tried.push(format!("  provisioning: {step}"));
            Err(RuntimeLibraryError {
                tried: tried.join("\n"),
                fix: format!(
                    "make sure `python3 -m pip` can reach PyPI (onnxruntime=={ORT_VERSION}), or set ORT_DYLIB_PATH to a {LIBRARY_FILE}"
                ),
            })
        }
    }
}

fn provision(target: &Path, progress: &mut dyn FnMut(&str)) -> Result<(), String> {
    let arch = std::env::consts::ARCH;
    let wheel = PINNED_WHEELS
        .iter()
        .find(|w| w.arch == arch)
        .ok_or_else(|| format!("no pinned onnxruntime wheel for {arch}"))?;
    let dir = target.parent().ok_or("cache path has no parent")?;
    fs::create_dir_all(dir).map_err(|e| format!("cannot create {}: {e}", dir.display()))?;
    let download = dir.join(format!("download-{}", std::process::id()));
    fs::create_dir_all(&download).map_err(|e| format!("cannot create {}: {e}", download.display()))?;
    progress(&format!("downloading onnxruntime=={ORT_VERSION} ({}) with pip…", wheel.platform));
    let result = download_and_extract(wheel, &download, target, progress);
    let _ = fs::remove_dir_all(&download);
    result
}

fn download_and_extract(
    wheel: &PinnedWheel,
    download: &Path,
    target: &Path,
    progress: &mut dyn FnMut(&str),
) -> Result<(), String> {
    let bytes = download_wheel(&format!("onnxruntime=={ORT_VERSION}"), wheel.platform, wheel.sha256, download)?;
    progress("wheel verified, extracting the library…");
    let mut archive = zip::ZipArchive::new(std::io::Cursor::new(bytes)).map_err(|e| format!("bad wheel: {e}"))?;
    let mut member = archive.by_name(WHEEL_MEMBER).map_err(|e| format!("{WHEEL_MEMBER} not in wheel: {e}"))?;
    let mut library = Vec::with_capacity(member.size() as usize);
    member.read_to_end(&mut library).map_err(|e| format!("cannot extract {WHEEL_MEMBER}: {e}"))?;
    let partial = download.join(LIBRARY_FILE);
    fs::write(&partial, &library).map_err(|e| format!("cannot write {}: {e}", partial.display()))?;
    fs::rename(&partial, target).map_err(|e| format!("cannot move library into {}: {e}", target.display()))?;
    progress(&format!("ONNX Runtime {ORT_VERSION} ready at {}", target.display()));
    Ok(())
}

/// Downloads the wheel `requirement` for `platform` with pip into `download` (a folder of
/// this process's own) and returns its bytes once their SHA-256 is `sha256`.
pub fn download_wheel(requirement: &str, platform: &str, sha256: &str, download: &Path) -> Result<Vec<u8>, String> {
    let output = Command::new("python3")
        .args(["-m", "pip", "download", "--quiet", "--no-deps", "--only-binary=:all:"])
        .args(["--python-version", "3.11", "--implementation", "cp", "--abi", "cp311", "--platform", platform])
        .arg("--dest")
        .arg(download)
        .arg(requirement)
        .output()
        .map_err(|e| format!("cannot run python3 -m pip: {e}"))?;
    if !output.status.success() {
        return Err(format!("pip download failed: {}", String::from_utf8_lossy(&output.stderr).trim()));
    }
    let file = fs::read_dir(download)
        .map_err(|e| e.to_string())?
        .filter_map(Result::ok)
        .map(|e| e.path())
        .find(|p| p.extension().is_some_and(|x| x == "whl"))
        .ok_or("pip reported success but left no wheel")?;
    let bytes = fs::read(&file).map_err(|e| format!("cannot read {}: {e}", file.display()))?;
    let digest = hex(&Sha256::digest(&bytes));
    if digest != sha256 {
        return Err(format!("{} has SHA-256 {digest}, expected {sha256}", file.display()));
    }
    Ok(bytes)
}

/// Lower-case hex of `bytes`.
pub fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn missing_config_path_is_reported_in_the_error() {
        // With a cache dir that cannot be created, provisioning fails and the error lists
        // every place that was tried.
        std::env::set_var("TERRASPEC_CACHE_DIR", "/proc/terraspec-cannot-exist");
        std::env::remove_var("ORT_DYLIB_PATH");
        let err = locate(Some(Path::new("/nonexistent/libonnxruntime.so")), &mut |_| {}).unwrap_err().to_string();
        std::env::remove_var("TERRASPEC_CACHE_DIR");
        assert!(err.contains("inference.onnxruntime = \"/nonexistent/libonnxruntime.so\": no such file"), "{err}");
        assert!(err.contains("provisioning: cannot create"), "{err}");
        assert!(err.contains("ORT_DYLIB_PATH"), "{err}");
    }
}
