//! Finding, and if needed provisioning, the OpenVINO runtime that the `openvino-direct`
//! provider drives without ONNX Runtime ([`crate::inference::openvino_direct`]).
//!
//! It comes from the `openvino` wheel on PyPI (59.6 MB): its C API `libopenvino_c`, the
//! runtime, the CPU plugin, the ONNX front end and TBB are extracted (93 MB; the GPU and NPU
//! plugins and the other front ends are left in the wheel), found by each other through
//! their `$ORIGIN` RPATH. Lookup order: `TERRASPEC_OPENVINO_RUNTIME`, the config's
//! `inference.openvino-runtime`, the per-user cache (`<cache>/openvino-<version>/`), filled
//! as [`crate::inference::wheel_folder`] says.

use std::sync::Mutex;

use crate::inference::wheel_folder::WheelFolder;

/// Serialises provisioning between threads of one process.
static PROVISIONING: Mutex<()> = Mutex::new(());

/// Libraries the CPU device needs to read and run an ONNX model.
const KEPT: [&str; 9] = [
    "libopenvino_c.so.2650",
    "libopenvino.so.2650",
    "libopenvino_intel_cpu_plugin.so",
    "libopenvino_onnx_frontend.so.2650",
    "libtbb.so.12",
    "libtbbbind_2_5.so.3",
    "libtbbmalloc.so.2",
    "libtbbmalloc_proxy.so.2",
    "libhwloc.so.15",
];

/// The pinned wheel (CPython 3.11 tag; the libraries do not depend on Python).
pub static WHEEL: WheelFolder = WheelFolder {
    label: "OpenVINO runtime",
    requirement: "openvino==2026.5.0",
    platform: "manylinux_2_28_x86_64",
    sha256: "8cd1463a43b83c481f22dbdb661da9d8e8d8a59435a0f37ce2e877c624671778",
    size: "59.6 MB",
    folder: "openvino-2026.5.0",
    member_dir: "openvino/libs/",
    keep: |name| KEPT.contains(&name),
    library: "libopenvino_c.so.2650",
    env: "TERRASPEC_OPENVINO_RUNTIME",
    setting: "inference.openvino-runtime",
    lock: &PROVISIONING,
};

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    #[test]
    fn the_kept_libraries_include_the_one_loaded() {
        assert!((WHEEL.keep)(WHEEL.library));
        assert!(!(WHEEL.keep)("libopenvino_intel_gpu_plugin.so"), "no GPU plugin on a CPU path");
        let version = WHEEL.requirement.split("==").nth(1).unwrap();
        assert_eq!(WHEEL.folder, format!("openvino-{version}"), "the cache folder names the pinned version");
    }

    #[test]
    fn an_explicit_path_that_does_not_exist_is_an_error_not_a_download() {
        std::env::remove_var(WHEEL.env);
        let reason = WHEEL.locate(Some(Path::new("/nonexistent/libopenvino_c.so")), &mut |_| {}).unwrap_err().to_string();
        assert!(reason.contains("inference.openvino-runtime = /nonexistent") && reason.contains("no such file"), "{reason}");
    }
}
