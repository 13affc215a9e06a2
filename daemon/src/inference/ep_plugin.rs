//! Finding, and if needed provisioning, ONNX Runtime's OpenVINO plugin execution provider.
//!
//! The plugin comes from the `onnxruntime-ep-openvino` wheel on PyPI, a self-contained
//! 52.6 MB download (165 MB unpacked: the plugin, OpenVINO's runtime and its CPU, GPU and
//! NPU plugins, TBB), found by the plugin through its RPATH. Lookup order:
//! `TERRASPEC_OPENVINO_PLUGIN`, the config's `inference.openvino-plugin`, the per-user cache
//! (`<cache>/onnxruntime-ep-openvino-<version>/`), filled as [`crate::inference::wheel_folder`] says.

use std::sync::Mutex;

use crate::inference::wheel_folder::WheelFolder;

/// Name the plugin is registered under, and the EP name its devices report.
pub const EP_NAME: &str = "OpenVINOExecutionProvider";

/// Serialises provisioning between threads of one process.
static PROVISIONING: Mutex<()> = Mutex::new(());

/// The pinned wheel: every library of its plugin folder, the Python files left out.
pub static WHEEL: WheelFolder = WheelFolder {
    label: "OpenVINO plugin",
    requirement: "onnxruntime-ep-openvino==1.8.1",
    platform: "manylinux_2_28_x86_64",
    sha256: "3832643158c8c187fcab6db661cde2a8c06a2b3559d95d0f2411ac0e51c5e924",
    size: "52.6 MB",
    folder: "onnxruntime-ep-openvino-1.8.1",
    member_dir: "onnxruntime_ep_openvino/",
    keep: |name| !name.ends_with(".py"),
    library: "libonnxruntime_providers_openvino_plugin.so",
    env: "TERRASPEC_OPENVINO_PLUGIN",
    setting: "inference.openvino-plugin",
    lock: &PROVISIONING,
};

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    #[test]
    fn an_explicit_path_that_does_not_exist_is_an_error_not_a_download() {
        std::env::remove_var(WHEEL.env);
        let err = WHEEL.locate(Some(Path::new("/nonexistent/libonnxruntime_providers_openvino_plugin.so")), &mut |_| {});
        let reason = err.unwrap_err().to_string();
        assert!(reason.contains("inference.openvino-plugin") && reason.contains("no such file"), "{reason}");
    }
}
