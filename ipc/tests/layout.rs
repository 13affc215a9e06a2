//! Pins the byte layout of every shared-memory type, and checks that `include/terraspec.h`
//! describes the same bytes by compiling a C program against it.

use std::mem::{align_of, offset_of, size_of};
use std::process::Command;

use terraspec_ipc::contact::ContactSample;
use terraspec_ipc::correction::{Correction, CorrectionTable, SourceHealth};
use terraspec_ipc::frame::{CameraMetadata, FrameHeader, Pose, PoseStamped};
use terraspec_ipc::map::{Cell, CellUpdate, MapHeader, SpectraHeader};
use terraspec_ipc::query::{QueryRequest, QueryResponse};
use terraspec_ipc::stats::{StageLatency, StatsSample};
use terraspec_ipc::truth::{TruthCell, TruthHeader};

/// One measured fact: a C expression and the value Rust gives it.
struct Fact {
    c_expr: String,
    rust: usize,
}

macro_rules! layout {
    ($facts:ident, $rust:ty, $c:literal, [$($field:ident),* $(,)?]) => {
        $facts.push(Fact { c_expr: format!("sizeof({})", $c), rust: size_of::<$rust>() });
        $facts.push(Fact { c_expr: format!("_Alignof({})", $c), rust: align_of::<$rust>() });
        $( $facts.push(Fact {
            c_expr: format!("offsetof({}, {})", $c, stringify!($field)),
            rust: offset_of!($rust, $field),
        }); )*
    };
}

fn all_facts() -> Vec<Fact> {
    let mut f = Vec::new();
    layout!(f, Pose, "TerraspecPose", [x, y, z, qx, qy, qz, qw]);
    layout!(f, PoseStamped, "TerraspecPoseStamped", [version, reserved, stamp_ns, pose]);
    layout!(
        f,
        FrameHeader,
        "TerraspecFrameHeader",
        [version, pixel_format, sequence, stamp_ns, width, height, stride, camera_pose_valid, camera_pose, meta]
    );
    layout!(
        f,
        CameraMetadata,
        "TerraspecCameraMetadata",
        [valid, exposure_s, analog_gain, digital_gain, wb_gains, reserved]
    );
    layout!(
        f,
        ContactSample,
        "TerraspecContactSample",
        [version, source, stamp_ns, x, y, friction, friction_var, slip_ratio, normal_load_n, flags, traction_force_n]
    );
    layout!(
        f,
        Cell,
        "TerraspecCell",
        [
            class_probs,
            condition_probs,
            friction_mean,
            friction_std,
            confidence,
            novelty,
            evidence,
            measured_evidence,
            last_observed_ns,
            last_shift_ns,
            last_measured_ns,
            observations,
            measurements,
            class_id,
            condition_id,
            flags,
            provenance,
            reserved
        ]
    );
    layout!(
        f,
        MapHeader,
        "TerraspecMapHeader",
        [
            version,
            class_count,
            sequence,
            epoch,
            keyframe_sequence,
            stamp_ns,
            origin_x,
            origin_y,
            origin_col,
            origin_row,
            robot_x,
            robot_y,
            robot_yaw,
            resolution,
            width,
            height,
            band_count,
            cell_count,
            kind,
            cell_order,
            condition_count,
            model_id,
            class_names,
            condition_names
        ]
    );
    layout!(
        f,
        SpectraHeader,
        "TerraspecSpectraHeader",
        [version, band_count, sequence, epoch, cell_count, cell_order, wavelengths_nm]
    );
    layout!(f, CellUpdate, "TerraspecCellUpdate", [index, reserved, cell, spectrum]);
    layout!(f, QueryRequest, "TerraspecQueryRequest", [version, kind, x, y, index, reserved]);
    layout!(
        f,
        QueryResponse,
        "TerraspecQueryResponse",
        [version, status, map_sequence, index, band_count, centre_x, centre_y, cell, spectrum, spectrum_std]
    );
    layout!(f, StageLatency, "TerraspecStageLatency", [p50_us, p99_us, max_us, samples]);
    layout!(
        f,
        StatsSample,
        "TerraspecStats",
        [
            version,
            reserved,
            uptime_ns,
            epoch,
            frames_received,
            frames_processed,
            frames_dropped,
            frames_overwritten,
            rejected,
            poses_received,
            pose_rejected,
            contacts_received,
            contact_rejected,
            intake_resets,
            receive_errors,
            receive_capped,
            queries_served,
            queries_bad,
            publish_failures,
            cells_updated,
            inference_batches,
            inference_patches,
            map_sequence,
            shifts_detected,
            inference_provider,
            inference_precision,
            cell_budget,
            reserved_budget,
            cells_observed,
            cells_total,
            age_p50_ms,
            age_p99_ms,
            stages
        ]
    );
    layout!(
        f,
        TruthHeader,
        "TerraspecTruthHeader",
        [version, resolution, origin_x, origin_y, width, height, stamp_ns, rain_started_ns]
    );
    layout!(f, Correction, "TerraspecCorrection", [offset, scale, residual_std, cells]);
    layout!(f, SourceHealth, "TerraspecContactSource", [source, samples, variance_scale, bias]);
    layout!(
        f,
        CorrectionTable,
        "TerraspecCorrectionTable",
        [
            version,
            class_count,
            epoch,
            stamp_ns,
            condition_count,
            min_cells,
            contacts_fused,
            class_names,
            condition_names,
            entries,
            sources
        ]
    );
    layout!(f, TruthCell, "TerraspecTruthCell", [class_id, condition, reserved, friction]);
    f
}

#[test]
fn rust_layout_is_pinned() {
    assert_eq!(size_of::<Cell>(), 144);
    assert_eq!(align_of::<Cell>(), 8);
    assert_eq!(offset_of!(Cell, last_observed_ns), 104);
    assert_eq!(offset_of!(Cell, class_id), 136);
    assert_eq!(size_of::<CameraMetadata>(), 32);
    assert_eq!(size_of::<FrameHeader>(), 96 + 32);
    assert_eq!(size_of::<ContactSample>(), 56);
    assert_eq!(size_of::<MapHeader>(), 128 + 16 + 16 * 24 + 4 * 24);
    assert_eq!(size_of::<CellUpdate>(), 8 + 144 + 64 * 4);
    assert_eq!(size_of::<SpectraHeader>(), 32 + 64 * 4);
    assert_eq!(size_of::<QueryResponse>(), 40 + 144 + 2 * 64 * 4);
    assert_eq!(size_of::<TruthCell>(), 8);
    assert_eq!(size_of::<CorrectionTable>(), 40 + 16 * 24 + 4 * 24 + 64 * 16 + 16 * 16);
}

#[test]
fn c_header_matches_rust_layout() {
    let facts = all_facts();
    let dir = tempfile::tempdir().expect("temp dir");
    let source = dir.path().join("layout.c");
    let mut program =
        String::from("#include <stdio.h>\n#include <stddef.h>\n#include \"terraspec.h\"\nint main(void) {\n");
    for fact in &facts {
        program.push_str(&format!("    printf(\"%zu\\n\", (size_t){});\n", fact.c_expr));
    }
    program.push_str("    return 0;\n}\n");
    std::fs::write(&source, program).expect("write C source");
    let binary = dir.path().join("layout");
    let include = concat!(env!("CARGO_MANIFEST_DIR"), "/include");
    let status = Command::new("cc")
        .args(["-std=c11", "-Wall", "-Werror", "-I", include, "-o"])
        .arg(&binary)
        .arg(&source)
        .status()
        .expect("the C compiler `cc` must be installed to check terraspec.h");
    assert!(status.success(), "terraspec.h does not compile");
    let output = Command::new(&binary).output().expect("run layout program");
    let printed = String::from_utf8(output.stdout).expect("utf8");
    let values: Vec<usize> = printed.lines().map(|l| l.parse().expect("number")).collect();
    assert_eq!(values.len(), facts.len());
    let mismatches: Vec<String> = facts
        .iter()
        .zip(&values)
        .filter(|(fact, c)| fact.rust != **c)
        .map(|(fact, c)| format!("{}: C {} vs Rust {}", fact.c_expr, c, fact.rust))
        .collect();
    assert!(mismatches.is_empty(), "terraspec.h disagrees with Rust:\n{}", mismatches.join("\n"));
}

/// The pin a header line carries for one fact.
fn static_assert_line(fact: &Fact) -> String {
    format!("TERRASPEC_STATIC_ASSERT({} == {}, \"{}\");", fact.c_expr, fact.rust, fact.c_expr)
}

#[test]
fn c_header_pins_every_size_and_offset_at_compile_time() {
    let header = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/include/terraspec.h")).expect("header");
    let missing: Vec<String> = all_facts()
        .iter()
        .filter(|f| !f.c_expr.starts_with("_Alignof"))
        .map(static_assert_line)
        .filter(|line| !header.contains(line.as_str()))
        .collect();
    assert!(
        missing.is_empty(),
        "terraspec.h lacks these compile-time pins (paste them into its layout section):\n{}",
        missing.join("\n")
    );
}
