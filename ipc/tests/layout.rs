//! Pins the byte layout of every shared-memory type, and checks that `include/terraspec.h`
//! describes the same bytes by compiling a C program against it.

use std::mem::{align_of, offset_of, size_of};
use std::process::Command;

use terraspec_ipc::contact::{ContactRejection, ContactSample};
use terraspec_ipc::correction::{Correction, CorrectionTable, LearnerSummary, SourceHealth};
use terraspec_ipc::evidence::{
    EvidenceCell, EvidenceHeader, EvidenceKind, RemoteRejection, MAX_EVIDENCE_CELLS, MAX_REMOTE_REJECTIONS, NEVER,
    ROBOT_NAME_LEN,
};
use terraspec_ipc::frame::{CameraMetadata, FrameHeader, FrameRejection, Pose, PoseRejection, PoseStamped};
use terraspec_ipc::map::{cell_flags, condition_evidence, provenance, Cell, CellUpdate, MapHeader, SpectraHeader};
use terraspec_ipc::query::{QueryRequest, QueryResponse};
use terraspec_ipc::stats::{
    CandidateOutcome, InferencePrecision, InferenceProvider, ProviderCandidate, StageLatency, StatsSample,
    MAX_CONTACT_REJECTIONS, MAX_FRAME_REJECTIONS, MAX_POSE_REJECTIONS, MAX_PROVIDER_CANDIDATES, MAX_STAGES,
};
use terraspec_ipc::truth::{TruthCell, TruthHeader};
use terraspec_ipc::{CLASS_NAME_LEN, IPC_VERSION, MAX_BANDS, MAX_CLASSES, MAX_CONDITIONS};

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
    layout!(f, PoseStamped, "TerraspecPoseStamped", [version, sequence, stamp_ns, pose]);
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
        [
            version,
            source,
            stamp_ns,
            x,
            y,
            friction,
            friction_var,
            slip_ratio,
            normal_load_n,
            flags,
            traction_force_n,
            sequence,
            reserved
        ]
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
            condition_since_ns,
            observations,
            measurements,
            class_id,
            condition_id,
            flags,
            provenance,
            condition_evidence,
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
            candidate_count,
            cells_observed,
            cells_total,
            age_p50_ms,
            age_p99_ms,
            stages,
            candidates
        ]
    );
    layout!(
        f,
        ProviderCandidate,
        "TerraspecProviderCandidate",
        [provider, precision, outcome, reserved, per_patch_us, spectrum_mse, class_agreement, reserved2]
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
            sources,
            learner
        ]
    );
    layout!(
        f,
        LearnerSummary,
        "TerraspecLearnerSummary",
        [
            enabled,
            pairs,
            learned,
            effective_pairs,
            holdout_mae,
            holdout_coverage_2sigma,
            calibration,
            cells_predicted,
            reserved
        ]
    );
    layout!(f, TruthCell, "TerraspecTruthCell", [class_id, condition, reserved, friction]);
    layout!(
        f,
        EvidenceHeader,
        "TerraspecEvidenceHeader",
        [
            version,
            kind,
            epoch,
            sequence,
            stamp_ns,
            resolution,
            cell_count,
            class_count,
            condition_count,
            band_count,
            trust,
            part,
            parts,
            robot,
            class_names,
            condition_names,
            remote_received,
            remote_cells,
            remote_rejected
        ]
    );
    layout!(
        f,
        EvidenceCell,
        "TerraspecEvidenceCell",
        [
            gx,
            gy,
            class_probs,
            condition_probs,
            friction_mean,
            friction_std,
            evidence,
            measured_evidence,
            observed_age_ms,
            measured_age_ms,
            observations,
            measurements,
            class_id,
            condition_id,
            provenance,
            flags,
            spectrum
        ]
    );
    f
}

/// One `#define` of the header and the value Rust gives it.
fn constant(facts: &mut Vec<Fact>, c_name: &str, rust: impl TryInto<usize>) {
    let rust = rust.try_into().unwrap_or_else(|_| panic!("{c_name} does not fit usize"));
    facts.push(Fact { c_expr: c_name.to_string(), rust });
}

/// Every constant a C planner needs to read the structs: the version, the capacities, the
/// bits and every wire enum's values, the names derived from Rust's, so a value added in
/// Rust without its `#define` fails to compile.
fn all_constants() -> Vec<Fact> {
    let mut f = Vec::new();
    constant(&mut f, "TERRASPEC_IPC_VERSION", IPC_VERSION);
    constant(&mut f, "TERRASPEC_MAX_CLASSES", MAX_CLASSES);
    constant(&mut f, "TERRASPEC_MAX_CONDITIONS", MAX_CONDITIONS);
    constant(&mut f, "TERRASPEC_MAX_BANDS", MAX_BANDS);
    constant(&mut f, "TERRASPEC_CLASS_NAME_LEN", CLASS_NAME_LEN);
    constant(&mut f, "TERRASPEC_MAX_FRAME_REJECTIONS", MAX_FRAME_REJECTIONS);
    constant(&mut f, "TERRASPEC_MAX_POSE_REJECTIONS", MAX_POSE_REJECTIONS);
    constant(&mut f, "TERRASPEC_MAX_CONTACT_REJECTIONS", MAX_CONTACT_REJECTIONS);
    constant(&mut f, "TERRASPEC_MAX_STAGES", MAX_STAGES);
    constant(&mut f, "TERRASPEC_MAX_PROVIDER_CANDIDATES", MAX_PROVIDER_CANDIDATES);
    constant(&mut f, "TERRASPEC_ROBOT_NAME_LEN", ROBOT_NAME_LEN);
    constant(&mut f, "TERRASPEC_MAX_REMOTE_REJECTIONS", MAX_REMOTE_REJECTIONS);
    constant(&mut f, "TERRASPEC_MAX_EVIDENCE_CELLS", MAX_EVIDENCE_CELLS);
    constant(&mut f, "TERRASPEC_EVIDENCE_NEVER", NEVER);
    let bits: [(&str, u8); 14] = [
        ("CELL_OBSERVED", cell_flags::OBSERVED),
        ("CELL_NOVEL", cell_flags::NOVEL),
        ("CELL_SHIFTED", cell_flags::SHIFTED),
        ("CELL_STALE", cell_flags::STALE),
        ("PROVENANCE_SEEN", provenance::SEEN),
        ("PROVENANCE_MEASURED", provenance::MEASURED),
        ("PROVENANCE_CORRECTED", provenance::CORRECTED),
        ("PROVENANCE_RESTORED", provenance::RESTORED),
        ("PROVENANCE_LEARNED", provenance::LEARNED),
        ("PROVENANCE_REMOTE", provenance::REMOTE),
        ("CONDITION_EVIDENCE_HEAD", condition_evidence::HEAD),
        ("CONDITION_EVIDENCE_CHANGE", condition_evidence::CHANGE),
        ("CONDITION_EVIDENCE_NEIGHBOURS", condition_evidence::NEIGHBOURS),
        ("CONDITION_EVIDENCE_WHEELS", condition_evidence::WHEELS),
    ];
    for (name, bit) in bits {
        constant(&mut f, &format!("TERRASPEC_{name}"), bit);
    }
    let upper = |name: &str| name.to_uppercase();
    for r in FrameRejection::ALL {
        constant(&mut f, &format!("TERRASPEC_FRAME_REJECTED_{}", upper(r.name())), r as u32);
    }
    for r in PoseRejection::ALL {
        constant(&mut f, &format!("TERRASPEC_POSE_REJECTED_{}", upper(r.name())), r as u32);
    }
    for r in ContactRejection::ALL {
        constant(&mut f, &format!("TERRASPEC_CONTACT_REJECTED_{}", upper(r.name())), r as u32);
    }
    for p in InferenceProvider::ALL {
        constant(&mut f, &format!("TERRASPEC_PROVIDER_{}", upper(p.name())), p as u32);
    }
    for p in InferencePrecision::ALL {
        constant(&mut f, &format!("TERRASPEC_PRECISION_{}", upper(p.name())), p as u32);
    }
    for o in CandidateOutcome::ALL {
        constant(&mut f, &format!("TERRASPEC_CANDIDATE_{}", upper(o.name())), o as u32);
    }
    for k in EvidenceKind::ALL {
        constant(&mut f, &format!("TERRASPEC_EVIDENCE_{}", upper(k.name())), k as u32);
    }
    for r in RemoteRejection::ALL {
        constant(&mut f, &format!("TERRASPEC_REMOTE_REJECTED_{}", upper(r.name())), r as u32);
    }
    f
}

#[test]
fn rust_layout_is_pinned() {
    assert_eq!(size_of::<Cell>(), 152);
    assert_eq!(align_of::<Cell>(), 8);
    assert_eq!(offset_of!(Cell, last_observed_ns), 104);
    assert_eq!(offset_of!(Cell, condition_since_ns), 128);
    assert_eq!(offset_of!(Cell, observations), 136);
    assert_eq!(offset_of!(Cell, class_id), 144);
    assert_eq!(offset_of!(Cell, provenance), 147);
    assert_eq!(offset_of!(Cell, condition_evidence), 148);
    assert_eq!(offset_of!(Cell, reserved), 149);
    assert_eq!(size_of::<CameraMetadata>(), 32);
    assert_eq!(size_of::<FrameHeader>(), 96 + 32);
    assert_eq!(size_of::<ContactSample>(), 64);
    assert_eq!(size_of::<MapHeader>(), 128 + 16 + 16 * 24 + 4 * 24);
    assert_eq!(size_of::<CellUpdate>(), 8 + 152 + 64 * 4);
    assert_eq!(size_of::<SpectraHeader>(), 32 + 64 * 4);
    assert_eq!(size_of::<QueryResponse>(), 40 + 152 + 2 * 64 * 4);
    assert_eq!(size_of::<ProviderCandidate>(), 32);
    assert_eq!(align_of::<ProviderCandidate>(), 4);
    assert_eq!(offset_of!(StatsSample, pose_rejected), 192);
    assert_eq!(offset_of!(StatsSample, contacts_received), 192 + 16 * 8);
    assert_eq!(offset_of!(StatsSample, contact_rejected), 328);
    assert_eq!(offset_of!(StatsSample, intake_resets), 328 + 16 * 8);
    assert_eq!(offset_of!(StatsSample, candidate_count), 556);
    assert_eq!(offset_of!(StatsSample, stages), 576);
    assert_eq!(offset_of!(StatsSample, candidates), 576 + 8 * 16);
    assert_eq!(size_of::<StatsSample>(), 576 + 8 * 16 + 8 * 32);
    assert_eq!(align_of::<StatsSample>(), 8);
    assert_eq!(size_of::<TruthCell>(), 8);
    assert_eq!(size_of::<CorrectionTable>(), 40 + 16 * 24 + 4 * 24 + 64 * 16 + 16 * 16 + 40);
    assert_eq!(size_of::<LearnerSummary>(), 40);
    assert_eq!(offset_of!(EvidenceHeader, band_count), 48);
    assert_eq!(offset_of!(EvidenceHeader, remote_received), 576);
    assert_eq!(size_of::<EvidenceHeader>(), 576 + 16 + 16 * 8);
    assert_eq!(offset_of!(EvidenceCell, class_id), 120);
    assert_eq!(offset_of!(EvidenceCell, spectrum), 124);
    assert_eq!(size_of::<EvidenceCell>(), 124 + 64);
}

#[test]
fn c_header_matches_rust_layout_and_constants() {
    let mut facts = all_facts();
    facts.extend(all_constants());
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
