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

use terraspec_core::error_chain::Chain;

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

/// Why provisioning a pinned wheel's library failed: the step and its cause.
#[derive(Debug, thiserror::Error)]
pub enum ProvisionError {
    /// A file or folder could not be created, read, written or moved.
    #[error("cannot {action} {}", path.display())]
    Io {
        /// What was being done ("create", "write", …).
        action: &'static str,
        /// To what.
        path: PathBuf,
        /// The system's error.
        #[source]
        source: std::io::Error,
    },
    /// A cache path without a parent folder.
    #[error("{} has no parent folder", path.display())]
    NoParent {
        /// The path.
        path: PathBuf,
    },
    /// No wheel is pinned for this architecture.
    #[error("no pinned {package} wheel for {arch}")]
    NoPinnedWheel {
        /// The package.
        package: &'static str,
        /// This machine's architecture.
        arch: &'static str,
    },
    /// pip could not be started.
    #[error("cannot run python3 -m pip")]
    Pip(#[source] std::io::Error),
    /// pip ran and failed.
    #[error("pip download failed: {stderr}")]
    PipFailed {
        /// What pip printed.
        stderr: String,
    },
    /// pip succeeded but no wheel is there.
    #[error("pip reported success but left no wheel")]
    NoWheel,
    /// The wheel is not the pinned one.
    #[error("{} has SHA-256 {digest}, expected {expected}", file.display())]
    Checksum {
        /// The wheel.
        file: PathBuf,
        /// Its digest.
        digest: String,
        /// The pinned digest.
        expected: &'static str,
    },
    /// The wheel is not a readable zip archive.
    #[error("bad wheel")]
    Wheel(#[source] zip::result::ZipError),
    /// A file the wheel should hold is not in it.
    #[error("{member} not in the wheel")]
    MissingMember {
        /// The file.
        member: String,
    },
}

impl ProvisionError {
    /// The error of `action` on `path`.
    pub fn io<'a>(action: &'static str, path: &'a Path) -> impl FnOnce(std::io::Error) -> ProvisionError + 'a {
        move |source| ProvisionError::Io { action, path: path.into(), source }
    }

    /// The parent folder of `path`.
    pub fn parent(path: &Path) -> Result<&Path, ProvisionError> {
        path.parent().ok_or_else(|| ProvisionError::NoParent { path: path.into() })
    }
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
            tried.push(format!("  provisioning: {}", Chain(&step)));
            Err(RuntimeLibraryError {
                tried: tried.join("\n"),
                fix: format!(
                    "make sure `python3 -m pip` can reach PyPI (onnxruntime=={ORT_VERSION}), or set ORT_DYLIB_PATH to a {LIBRARY_FILE}"
                ),
            })
        }
    }
}

fn provision(target: &Path, progress: &mut dyn FnMut(&str)) -> Result<(), ProvisionError> {
    let arch = std::env::consts::ARCH;
    let wheel = PINNED_WHEELS
        .iter()
        .find(|w| w.arch == arch)
        .ok_or(ProvisionError::NoPinnedWheel { package: "onnxruntime", arch })?;
    let dir = ProvisionError::parent(target)?;
    fs::create_dir_all(dir).map_err(ProvisionError::io("create", dir))?;
    let download = dir.join(format!("download-{}", std::process::id()));
    fs::create_dir_all(&download).map_err(ProvisionError::io("create", &download))?;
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
) -> Result<(), ProvisionError> {
    let bytes = download_wheel(&format!("onnxruntime=={ORT_VERSION}"), wheel.platform, wheel.sha256, download)?;
    progress("wheel verified, extracting the library…");
    let mut archive = zip::ZipArchive::new(std::io::Cursor::new(bytes)).map_err(ProvisionError::Wheel)?;
    let mut member =
        archive.by_name(WHEEL_MEMBER).map_err(|_| ProvisionError::MissingMember { member: WHEEL_MEMBER.into() })?;
    let mut library = Vec::with_capacity(member.size() as usize);
    member.read_to_end(&mut library).map_err(ProvisionError::io("extract", Path::new(WHEEL_MEMBER)))?;
    let partial = download.join(LIBRARY_FILE);
    fs::write(&partial, &library).map_err(ProvisionError::io("write", &partial))?;
    fs::rename(&partial, target).map_err(ProvisionError::io("move the library into", target))?;
    progress(&format!("ONNX Runtime {ORT_VERSION} ready at {}", target.display()));
    Ok(())
}

/// Downloads the wheel `requirement` for `platform` with pip into `download` (a folder of
/// this process's own) and returns its bytes once their SHA-256 is `sha256`.
pub fn download_wheel(
    requirement: &str,
    platform: &str,
    sha256: &'static str,
    download: &Path,
) -> Result<Vec<u8>, ProvisionError> {
    let output = Command::new("python3")
        .args(["-m", "pip", "download", "--quiet", "--no-deps", "--only-binary=:all:"])
        .args(["--python-version", "3.11", "--implementation", "cp", "--abi", "cp311", "--platform", platform])
        .arg("--dest")
        .arg(download)
        .arg(requirement)
        .output()
        .map_err(ProvisionError::Pip)?;
    if !output.status.success() {
        return Err(ProvisionError::PipFailed { stderr: String::from_utf8_lossy(&output.stderr).trim().into() });
    }
    let file = fs::read_dir(download)
        .map_err(ProvisionError::io("list", download))?
        .filter_map(Result::ok)
        .map(|e| e.path())
        .find(|p| p.extension().is_some_and(|x| x == "whl"))
        .ok_or(ProvisionError::NoWheel)?;
    let bytes = fs::read(&file).map_err(ProvisionError::io("read", &file))?;
    let digest = hex(&Sha256::digest(&bytes));
    if digest != sha256 {
        return Err(ProvisionError::Checksum { file, digest, expected: sha256 });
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
