//! Finding, and if needed provisioning, ONNX Runtime's OpenVINO plugin execution provider.
//!
//! The plugin comes from the `onnxruntime-ep-openvino` wheel on PyPI, a self-contained
//! 52.6 MB download (165 MB unpacked: the plugin, OpenVINO's runtime and its CPU, GPU and
//! NPU plugins, TBB), found by the plugin through its RPATH. Lookup order:
//! `TERRASPEC_OPENVINO_PLUGIN`, the config's `inference.openvino-plugin`, the per-user cache
//! (`<cache>/onnxruntime-ep-openvino-<version>/`). An explicit path that does not exist is
//! an error, never a download; otherwise pip downloads the pinned wheel once per machine,
//! its SHA-256 is checked, and the folder is moved into the cache with one atomic rename.

use std::fs;
use std::io::Read;
use std::path::{Path, PathBuf};

use crate::inference::runtime_library::{cache_dir, download_wheel, ProvisionError};

/// Environment variable naming the plugin library, overriding config and cache.
pub const PLUGIN_ENV: &str = "TERRASPEC_OPENVINO_PLUGIN";
/// Name the plugin is registered under, and the EP name its devices report.
pub const EP_NAME: &str = "OpenVINOExecutionProvider";
/// Pinned wheel version.
const VERSION: &str = "1.8.1";
/// The wheel's only platform (x86-64 Linux).
const PLATFORM: &str = "manylinux_2_28_x86_64";
/// SHA-256 of `onnxruntime_ep_openvino-1.8.1-py3-none-manylinux_2_28_x86_64.whl`.
const SHA256: &str = "3832643158c8c187fcab6db661cde2a8c06a2b3559d95d0f2411ac0e51c5e924";
/// Folder of the libraries inside the wheel.
const WHEEL_DIR: &str = "onnxruntime_ep_openvino/";
/// The plugin library inside that folder.
const LIBRARY_FILE: &str = "libonnxruntime_providers_openvino_plugin.so";

/// Serialises provisioning between threads of one process.
static PROVISIONING: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// Why the plugin is not available; the daemon then runs on the CPU EP.
#[derive(Debug, thiserror::Error)]
pub enum PluginError {
    /// An explicit path (the variable or the config key) names no file.
    #[error("OpenVINO plugin not available: {setting} = {}: no such file", path.display())]
    NoFile {
        /// [`PLUGIN_ENV`] or `inference.openvino-plugin`.
        setting: &'static str,
        /// The path it names.
        path: PathBuf,
    },
    /// No wheel exists for this architecture.
    #[error("OpenVINO plugin not available: no onnxruntime-ep-openvino wheel for {arch}")]
    NoWheel {
        /// This machine's architecture.
        arch: &'static str,
    },
    /// The cache is empty and provisioning it failed.
    #[error(
        "OpenVINO plugin not available: cache {} absent and provisioning failed. Fix: let `python3 -m pip` reach PyPI \
         (onnxruntime-ep-openvino=={VERSION}), or set {PLUGIN_ENV} to a {LIBRARY_FILE}",
        cache.display()
    )]
    Provision {
        /// The cached library's path.
        cache: PathBuf,
        /// The step that failed.
        #[source]
        source: ProvisionError,
    },
}

/// The cached plugin library.
pub fn cached_plugin() -> PathBuf {
    cache_dir().join(format!("onnxruntime-ep-openvino-{VERSION}")).join(LIBRARY_FILE)
}

/// Finds the plugin library, provisioning it into the cache when no path is given and the
/// cache is empty. `progress` receives a line per download step.
pub fn locate(configured: Option<&Path>, progress: &mut dyn FnMut(&str)) -> Result<PathBuf, PluginError> {
    let explicit = std::env::var_os(PLUGIN_ENV)
        .map(|p| (PathBuf::from(p), PLUGIN_ENV))
        .or_else(|| configured.map(|p| (p.to_path_buf(), "inference.openvino-plugin")));
    if let Some((path, setting)) = explicit {
        return if path.is_file() { Ok(path) } else { Err(PluginError::NoFile { setting, path }) };
    }
    let cached = cached_plugin();
    if cached.is_file() {
        return Ok(cached);
    }
    if std::env::consts::ARCH != "x86_64" {
        return Err(PluginError::NoWheel { arch: std::env::consts::ARCH });
    }
    let _guard = PROVISIONING.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
    if cached.is_file() {
        return Ok(cached);
    }
    provision(&cached, progress).map(|()| cached.clone()).map_err(|source| PluginError::Provision { cache: cached, source })
}

fn provision(target: &Path, progress: &mut dyn FnMut(&str)) -> Result<(), ProvisionError> {
    let folder = ProvisionError::parent(target)?;
    let cache = ProvisionError::parent(folder)?;
    fs::create_dir_all(cache).map_err(ProvisionError::io("create", cache))?;
    let download = cache.join(format!("download-openvino-{}", std::process::id()));
    fs::create_dir_all(&download).map_err(ProvisionError::io("create", &download))?;
    progress(&format!("downloading onnxruntime-ep-openvino=={VERSION} (52.6 MB) with pip…"));
    let result = download_wheel(&format!("onnxruntime-ep-openvino=={VERSION}"), PLATFORM, SHA256, &download)
        .and_then(|bytes| extract(&bytes, &download.join("plugin")))
        .and_then(|staged| match fs::rename(&staged, folder) {
            Ok(()) => Ok(()),
            // Another process finished first: its folder is as good as ours.
            Err(_) if target.is_file() => Ok(()),
            Err(e) => Err(ProvisionError::io("move the plugin into", folder)(e)),
        });
    let _ = fs::remove_dir_all(&download);
    if result.is_ok() {
        progress(&format!("OpenVINO plugin ready at {}", target.display()));
    }
    result
}

/// Writes every library of the wheel's plugin folder into `staged`; returns `staged`.
fn extract(bytes: &[u8], staged: &Path) -> Result<PathBuf, ProvisionError> {
    fs::create_dir_all(staged).map_err(ProvisionError::io("create", staged))?;
    let mut archive = zip::ZipArchive::new(std::io::Cursor::new(bytes)).map_err(ProvisionError::Wheel)?;
    for i in 0..archive.len() {
        let mut member = archive.by_index(i).map_err(ProvisionError::Wheel)?;
        let Some(name) = member.name().strip_prefix(WHEEL_DIR).map(str::to_string) else { continue };
        if name.is_empty() || name.contains('/') || name.ends_with(".py") {
            continue;
        }
        let path = staged.join(&name);
        let mut data = Vec::with_capacity(member.size() as usize);
        member.read_to_end(&mut data).map_err(ProvisionError::io("extract", &path))?;
        fs::write(&path, data).map_err(ProvisionError::io("write", &path))?;
    }
    if !staged.join(LIBRARY_FILE).is_file() {
        return Err(ProvisionError::MissingMember { member: format!("{WHEEL_DIR}{LIBRARY_FILE}") });
    }
    Ok(staged.to_path_buf())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_explicit_path_that_does_not_exist_is_an_error_not_a_download() {
        std::env::remove_var(PLUGIN_ENV);
        let err = locate(Some(Path::new("/nonexistent/libonnxruntime_providers_openvino_plugin.so")), &mut |_| {});
        let reason = err.unwrap_err().to_string();
        assert!(reason.contains("inference.openvino-plugin") && reason.contains("no such file"), "{reason}");
    }
}
