/*
 * terraspec.h: the terraspec shared-memory contract (IPC version 3) and the C ABI of
 * libterraspec_capi for C and C++ planners.
 *
 * The structs mirror terraspec-ipc's #[repr(C)] types byte for byte; a test in ipc/tests
 * compiles a program against this header and compares every size and offset with Rust's.
 * Change both together and bump TERRASPEC_IPC_VERSION and the type names' V suffix.
 *
 * Version 3 (from 2): TerraspecCell is 152 bytes (condition_since_ns at 128 moves every
 * later field by 8; condition_evidence at 148), TerraspecStats is 960 bytes (16 pose and
 * contact rejection reasons, provider candidates), and new provenance bits, condition
 * evidence bits, rejection reasons and the openvino_direct provider. See terraspec-ipc's
 * crate docs, "Upgrading from IPC version 2 to 3".
 */
#ifndef TERRASPEC_H
#define TERRASPEC_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

#define TERRASPEC_IPC_VERSION 3u
#define TERRASPEC_MAX_CLASSES 16
#define TERRASPEC_MAX_BANDS 64
#define TERRASPEC_CLASS_NAME_LEN 24
#define TERRASPEC_NO_CLASS 255u
#define TERRASPEC_MAX_CONDITIONS 4
#define TERRASPEC_NO_CONDITION 255u

/* Cell.flags bits */
#define TERRASPEC_CELL_OBSERVED 1u
#define TERRASPEC_CELL_NOVEL 2u
#define TERRASPEC_CELL_SHIFTED 4u
#define TERRASPEC_CELL_STALE 8u

/* Cell.provenance bits */
#define TERRASPEC_PROVENANCE_SEEN 1u      /* fused from camera observations */
#define TERRASPEC_PROVENANCE_MEASURED 2u  /* friction fused from wheel/foot contacts */
#define TERRASPEC_PROVENANCE_CORRECTED 4u /* model friction corrected online from contacts */
#define TERRASPEC_PROVENANCE_RESTORED 8u  /* restored from a snapshot, not observed since */
#define TERRASPEC_PROVENANCE_LEARNED 16u  /* friction learned online from the wheels, by appearance */
#define TERRASPEC_PROVENANCE_REMOTE 32u   /* evidence received from another robot of the fleet (docs/fleet.md) */

/* Cell.condition_evidence bits: what decided condition_id */
#define TERRASPEC_CONDITION_EVIDENCE_HEAD 1u       /* the model's condition head */
#define TERRASPEC_CONDITION_EVIDENCE_CHANGE 2u     /* the cell's own change of brightness */
#define TERRASPEC_CONDITION_EVIDENCE_NEIGHBOURS 4u /* its observed neighbours */
#define TERRASPEC_CONDITION_EVIDENCE_WHEELS 8u     /* measured friction against the dry one */

/* MapHeader.kind */
#define TERRASPEC_MAP_KEYFRAME 0u /* every cell of the window */
#define TERRASPEC_MAP_UPDATE 1u   /* the cells changed since the previous message */
#define TERRASPEC_MAP_RESET 2u    /* drop every cell, wait for the next keyframe */

/* MapHeader.cell_order, SpectraHeader.cell_order */
#define TERRASPEC_ORDER_ROW_MAJOR 0u /* row * width + col */
#define TERRASPEC_ORDER_RING 1u      /* rem(origin_row + row, height) * width + rem(origin_col + col, width) */

/* CameraMetadata.valid bits */
#define TERRASPEC_META_EXPOSURE 1u
#define TERRASPEC_META_ANALOG_GAIN 2u
#define TERRASPEC_META_DIGITAL_GAIN 4u
#define TERRASPEC_META_WHITE_BALANCE 8u

/* ContactSample.flags bits */
#define TERRASPEC_CONTACT_FRICTION 1u /* friction and friction_var hold an estimate */
#define TERRASPEC_CONTACT_SLIP 2u     /* slip_ratio, normal_load_n and traction_force_n hold raw slip */

/* FrameHeader.pixel_format */
#define TERRASPEC_PIXEL_RGB8 1u
#define TERRASPEC_PIXEL_BGR8 2u
#define TERRASPEC_PIXEL_RGBA8 3u
#define TERRASPEC_PIXEL_BGRA8 4u

typedef struct TerraspecPose {
    double x, y, z;
    double qx, qy, qz, qw;
} TerraspecPose;

typedef struct TerraspecPoseStamped {
    uint32_t version;
    uint32_t sequence; /* the writer's count of poses sent, from 1; 0: not numbered */
    uint64_t stamp_ns;
    TerraspecPose pose;
} TerraspecPoseStamped;

typedef struct TerraspecCameraMetadata {
    uint32_t valid; /* TERRASPEC_META_* bits */
    float exposure_s;
    float analog_gain;
    float digital_gain;
    float wb_gains[3];
    uint32_t reserved;
} TerraspecCameraMetadata;

typedef struct TerraspecFrameHeader {
    uint32_t version;
    uint32_t pixel_format;
    uint64_t sequence;
    uint64_t stamp_ns;
    uint32_t width;
    uint32_t height;
    uint32_t stride;
    uint32_t camera_pose_valid;
    TerraspecPose camera_pose;
    TerraspecCameraMetadata meta;
} TerraspecFrameHeader;

typedef struct TerraspecContactSample {
    uint32_t version;
    uint32_t source; /* wheel or foot, the writer's numbering */
    uint64_t stamp_ns;
    double x;        /* contact point in the map frame (m) */
    double y;
    float friction;  /* with TERRASPEC_CONTACT_FRICTION */
    float friction_var;
    float slip_ratio; /* with TERRASPEC_CONTACT_SLIP */
    float normal_load_n;
    uint32_t flags;
    float traction_force_n; /* with TERRASPEC_CONTACT_SLIP */
    uint32_t sequence; /* the writer's count of samples sent, from 1 (terraspec_contact_publish fills it in); 0: not numbered */
    uint32_t reserved;
} TerraspecContactSample;

typedef struct TerraspecCell {
    float class_probs[TERRASPEC_MAX_CLASSES];
    float condition_probs[TERRASPEC_MAX_CONDITIONS];
    float friction_mean;
    float friction_std;
    float confidence;
    float novelty;
    float evidence;
    float measured_evidence;
    uint64_t last_observed_ns;
    uint64_t last_shift_ns;
    uint64_t last_measured_ns;
    uint64_t condition_since_ns; /* since when condition_id has held, 0 if unknown */
    uint32_t observations;
    uint32_t measurements;
    uint8_t class_id;
    uint8_t condition_id;
    uint8_t flags;
    uint8_t provenance;         /* TERRASPEC_PROVENANCE_* bits */
    uint8_t condition_evidence; /* TERRASPEC_CONDITION_EVIDENCE_* bits; 0 without a condition */
    uint8_t reserved[3];
} TerraspecCell;

typedef struct TerraspecMapHeader {
    uint32_t version;
    uint32_t class_count;
    uint64_t sequence;
    uint64_t epoch;             /* changes at every daemon start and reset */
    uint64_t keyframe_sequence; /* the keyframe this message builds on */
    uint64_t stamp_ns;
    double origin_x;
    double origin_y;
    int64_t origin_col; /* world cell of the window's lower-left cell */
    int64_t origin_row;
    double robot_x;
    double robot_y;
    double robot_yaw;
    float resolution;
    uint32_t width;
    uint32_t height;
    uint32_t band_count;
    uint32_t cell_count;
    uint32_t kind;       /* TERRASPEC_MAP_* */
    uint32_t cell_order; /* TERRASPEC_ORDER_* */
    uint32_t condition_count;
    uint8_t model_id[16];
    char class_names[TERRASPEC_MAX_CLASSES][TERRASPEC_CLASS_NAME_LEN];
    char condition_names[TERRASPEC_MAX_CONDITIONS][TERRASPEC_CLASS_NAME_LEN];
} TerraspecMapHeader;

typedef struct TerraspecSpectraHeader {
    uint32_t version;
    uint32_t band_count;
    uint64_t sequence;
    uint64_t epoch;
    uint32_t cell_count;
    uint32_t cell_order;
    float wavelengths_nm[TERRASPEC_MAX_BANDS];
} TerraspecSpectraHeader;

typedef struct TerraspecCellUpdate {
    uint32_t index;
    uint32_t reserved;
    TerraspecCell cell;
    float spectrum[TERRASPEC_MAX_BANDS];
} TerraspecCellUpdate;

typedef struct TerraspecQueryRequest {
    uint32_t version;
    uint32_t kind; /* 0 = world (x, y), 1 = index */
    double x;
    double y;
    uint32_t index;
    uint32_t reserved;
} TerraspecQueryRequest;

typedef struct TerraspecQueryResponse {
    uint32_t version;
    uint32_t status; /* 0 = ok, 1 = outside the map, 2 = bad request */
    uint64_t map_sequence;
    uint32_t index;
    uint32_t band_count;
    double centre_x;
    double centre_y;
    TerraspecCell cell;
    float spectrum[TERRASPEC_MAX_BANDS];
    float spectrum_std[TERRASPEC_MAX_BANDS];
} TerraspecQueryResponse;

typedef struct TerraspecStageLatency {
    float p50_us;
    float p99_us;
    float max_us;
    uint32_t samples;
} TerraspecStageLatency;

/* Stats layout 3 (iceoryx2 type name TerraspecStatsV3). Arrays have room for reasons
 * not yet defined; unused entries stay zero. */
#define TERRASPEC_MAX_FRAME_REJECTIONS 16
#define TERRASPEC_MAX_POSE_REJECTIONS 16
#define TERRASPEC_MAX_CONTACT_REJECTIONS 16
#define TERRASPEC_MAX_STAGES 8
#define TERRASPEC_MAX_PROVIDER_CANDIDATES 8

/* Indices of TerraspecStats.rejected: why a frame was rejected */
#define TERRASPEC_FRAME_REJECTED_VERSION 0u
#define TERRASPEC_FRAME_REJECTED_PIXEL_FORMAT 1u
#define TERRASPEC_FRAME_REJECTED_DIMENSIONS 2u
#define TERRASPEC_FRAME_REJECTED_STRIDE 3u
#define TERRASPEC_FRAME_REJECTED_SIZE 4u
#define TERRASPEC_FRAME_REJECTED_POSE 5u
#define TERRASPEC_FRAME_REJECTED_NO_POSE 6u
#define TERRASPEC_FRAME_REJECTED_STAMP 7u
#define TERRASPEC_FRAME_REJECTED_POSE_RANGE 8u
#define TERRASPEC_FRAME_REJECTED_FUTURE_STAMP 9u
#define TERRASPEC_FRAME_REJECTED_POSE_LEAD 10u
#define TERRASPEC_FRAME_REJECTED_METADATA 11u
#define TERRASPEC_FRAME_REJECTED_MOTION 12u

/* Indices of TerraspecStats.pose_rejected: why a pose was rejected */
#define TERRASPEC_POSE_REJECTED_VERSION 0u
#define TERRASPEC_POSE_REJECTED_INVALID 1u
#define TERRASPEC_POSE_REJECTED_RANGE 2u
#define TERRASPEC_POSE_REJECTED_STAMP 3u
#define TERRASPEC_POSE_REJECTED_FUTURE_STAMP 4u
#define TERRASPEC_POSE_REJECTED_SPEED 5u
#define TERRASPEC_POSE_REJECTED_ACCELERATION 6u
#define TERRASPEC_POSE_REJECTED_ANGULAR_RATE 7u
#define TERRASPEC_POSE_REJECTED_STALE 8u
#define TERRASPEC_POSE_REJECTED_OUT_OF_WINDOW 9u /* reserved: a pose before the buffer is stale */
#define TERRASPEC_POSE_REJECTED_OVERWRITTEN 10u  /* lost before read: a gap in the writer's sequence */

/* Indices of TerraspecStats.contact_rejected: why a contact sample was rejected */
#define TERRASPEC_CONTACT_REJECTED_VERSION 0u
#define TERRASPEC_CONTACT_REJECTED_FLAGS 1u
#define TERRASPEC_CONTACT_REJECTED_INVALID 2u
#define TERRASPEC_CONTACT_REJECTED_RANGE 3u
#define TERRASPEC_CONTACT_REJECTED_STAMP 4u
#define TERRASPEC_CONTACT_REJECTED_FUTURE_STAMP 5u
#define TERRASPEC_CONTACT_REJECTED_RATE 6u
#define TERRASPEC_CONTACT_REJECTED_UNOBSERVABLE 7u
#define TERRASPEC_CONTACT_REJECTED_SPEED 8u
#define TERRASPEC_CONTACT_REJECTED_STALE 9u
#define TERRASPEC_CONTACT_REJECTED_OUT_OF_WINDOW 10u
#define TERRASPEC_CONTACT_REJECTED_OVERWRITTEN 11u   /* lost before read: a gap in the writer's sequence */

/* TerraspecStats.inference_provider, TerraspecProviderCandidate.provider */
#define TERRASPEC_PROVIDER_UNKNOWN 0u /* not reported; an empty candidate slot */
#define TERRASPEC_PROVIDER_CPU 1u
#define TERRASPEC_PROVIDER_CUDA 2u
#define TERRASPEC_PROVIDER_TENSORRT 3u
#define TERRASPEC_PROVIDER_OPENVINO 4u        /* the OpenVINO plugin execution provider */
#define TERRASPEC_PROVIDER_OPENVINO_DIRECT 5u /* the OpenVINO runtime driven directly, without ONNX Runtime */

/* TerraspecStats.inference_precision, TerraspecProviderCandidate.precision */
#define TERRASPEC_PRECISION_UNKNOWN 0u
#define TERRASPEC_PRECISION_FP32 1u
#define TERRASPEC_PRECISION_BF16 2u
#define TERRASPEC_PRECISION_FP16 3u
#define TERRASPEC_PRECISION_INT8 4u

/* TerraspecProviderCandidate.outcome */
#define TERRASPEC_CANDIDATE_UNKNOWN 0u        /* an empty slot */
#define TERRASPEC_CANDIDATE_CHOSEN 1u         /* agreed with the CPU EP and was the fastest */
#define TERRASPEC_CANDIDATE_SLOWER 2u         /* agreed, but slower than the chosen one */
#define TERRASPEC_CANDIDATE_DISAGREED 3u      /* failed the agreement check against the CPU EP */
#define TERRASPEC_CANDIDATE_FAILED_TO_LOAD 4u /* could not load, or failed on the check batch */

/* One provider the start-up provider check tried (TerraspecProviderCandidateV3). */
typedef struct TerraspecProviderCandidate {
    uint32_t provider;   /* TERRASPEC_PROVIDER_*; 0 marks an empty slot */
    uint32_t precision;  /* TERRASPEC_PRECISION_* */
    uint32_t outcome;    /* TERRASPEC_CANDIDATE_* */
    uint32_t reserved;
    float per_patch_us;    /* best time per patch at the check batch, 0 if not measured */
    float spectrum_mse;    /* mean squared spectrum difference from the CPU EP */
    float class_agreement; /* share of check patches with the CPU EP's class */
    float reserved2;
} TerraspecProviderCandidate;

typedef struct TerraspecStats {
    uint32_t version;
    uint32_t reserved;
    uint64_t uptime_ns;
    uint64_t epoch; /* the map's epoch (TerraspecMapHeader.epoch) */
    uint64_t frames_received;
    uint64_t frames_processed;
    uint64_t frames_dropped;
    uint64_t frames_overwritten;
    uint64_t rejected[TERRASPEC_MAX_FRAME_REJECTIONS];
    uint64_t poses_received;
    uint64_t pose_rejected[TERRASPEC_MAX_POSE_REJECTIONS];
    uint64_t contacts_received;                               /* zero until wheel contacts */
    uint64_t contact_rejected[TERRASPEC_MAX_CONTACT_REJECTIONS]; /* zero until wheel contacts */
    uint64_t intake_resets;
    uint64_t receive_errors;
    uint64_t receive_capped;
    uint64_t queries_served;
    uint64_t queries_bad;
    uint64_t publish_failures;
    uint64_t cells_updated;
    uint64_t inference_batches;
    uint64_t inference_patches;
    uint64_t map_sequence;
    uint64_t shifts_detected;
    uint32_t inference_provider;  /* TERRASPEC_PROVIDER_* */
    uint32_t inference_precision; /* TERRASPEC_PRECISION_* */
    uint32_t cell_budget;         /* cells the next frame may run through the model */
    uint32_t candidate_count;     /* entries of candidates in use */
    uint32_t cells_observed;
    uint32_t cells_total;
    float age_p50_ms;
    float age_p99_ms;
    TerraspecStageLatency stages[TERRASPEC_MAX_STAGES]; /* intake, patching, inference, fusion, publish, end_to_end, keyframe, learner */
    TerraspecProviderCandidate candidates[TERRASPEC_MAX_PROVIDER_CANDIDATES]; /* the CPU EP first; empty when no check ran */
} TerraspecStats;

/* Online friction correction (<prefix>/corrections, TerraspecCorrectionTableV3): per
 * (class, condition), measured friction ~ offset + scale * model friction. */
#define TERRASPEC_MAX_CORRECTIONS (TERRASPEC_MAX_CLASSES * TERRASPEC_MAX_CONDITIONS)

typedef struct TerraspecCorrection {
    float offset;
    float scale;
    float residual_std; /* what the corrected model still misses on a cell */
    float cells;        /* driven-and-seen cells behind the fit (forgotten) */
} TerraspecCorrection;

#define TERRASPEC_MAX_CONTACT_SOURCES 16

typedef struct TerraspecContactSource {
    uint32_t source; /* the writer's id (ContactSample.source) */
    uint32_t samples;
    float variance_scale;  /* >= 1: how much its reported variances are inflated */
    float bias;            /* estimated bias against the other sources, subtracted */
} TerraspecContactSource;

/* The friction learner (all zero while the daemon runs none). */
typedef struct TerraspecLearnerSummary {
    uint32_t enabled;
    uint32_t pairs;               /* driven-and-seen cells it holds */
    uint64_t learned;             /* pairs learned since start */
    float effective_pairs;        /* their summed current weight */
    float holdout_mae;            /* |error| of predictions made before each pair was learned; NaN before any */
    float holdout_coverage_2sigma;
    float calibration;            /* factor on its predicted variances */
    uint32_t cells_predicted;     /* cells with a learned friction */
    uint32_t reserved;
} TerraspecLearnerSummary;

typedef struct TerraspecCorrectionTable {
    uint32_t version;
    uint32_t class_count;
    uint64_t epoch;
    uint64_t stamp_ns;
    uint32_t condition_count; /* 1 for a model without a condition head */
    float min_cells;          /* an entry is applied once cells >= min_cells */
    uint64_t contacts_fused;
    char class_names[TERRASPEC_MAX_CLASSES][TERRASPEC_CLASS_NAME_LEN];
    char condition_names[TERRASPEC_MAX_CONDITIONS][TERRASPEC_CLASS_NAME_LEN];
    TerraspecCorrection entries[TERRASPEC_MAX_CORRECTIONS]; /* [class * condition_count + condition] */
    TerraspecContactSource sources[TERRASPEC_MAX_CONTACT_SOURCES]; /* in the order first heard */
    TerraspecLearnerSummary learner;
} TerraspecCorrectionTable;

typedef struct TerraspecTruthHeader {
    uint32_t version;
    float resolution;
    double origin_x;
    double origin_y;
    uint32_t width;
    uint32_t height;
    uint64_t stamp_ns;
    uint64_t rain_started_ns;
} TerraspecTruthHeader;

typedef struct TerraspecTruthCell {
    uint8_t class_id;
    uint8_t condition;
    uint8_t reserved[2];
    float friction;
} TerraspecTruthCell;

/* Fleet evidence (<prefix>/fleet/own out of terraspecd, <prefix>/remote into it; docs/fleet.md):
 * a slice of TerraspecEvidenceCellV3 behind a TerraspecEvidenceHeaderV3. terraspec-fleet is
 * its usual peer; any process that feeds <prefix>/remote writes these bytes, and the daemon
 * checks every field before it fuses a cell. Within version 3 the header gained band_count
 * and the cell its spectrum: iceoryx2 compares the types' sizes, so a process built against
 * the earlier layout cannot open these services. */
#define TERRASPEC_ROBOT_NAME_LEN 32
#define TERRASPEC_MAX_REMOTE_REJECTIONS 16
#define TERRASPEC_MAX_EVIDENCE_CELLS 4096 /* a longer keyframe goes out in parts */
#define TERRASPEC_EVIDENCE_NEVER 4294967295u /* an age of a cell never observed (measured) */

/* TerraspecEvidenceHeader.kind */
#define TERRASPEC_EVIDENCE_UPDATE 0u   /* cells whose own evidence changed */
#define TERRASPEC_EVIDENCE_KEYFRAME 1u /* every cell with own evidence, part of parts */
#define TERRASPEC_EVIDENCE_FORGET 2u   /* remote only: forget the robot; no cells */

/* TerraspecEvidenceHeader.remote_rejected indices */
#define TERRASPEC_REMOTE_REJECTED_VERSION 0u
#define TERRASPEC_REMOTE_REJECTED_HEADER 1u
#define TERRASPEC_REMOTE_REJECTED_MODEL 2u
#define TERRASPEC_REMOTE_REJECTED_RESOLUTION 3u
#define TERRASPEC_REMOTE_REJECTED_CELL 4u
#define TERRASPEC_REMOTE_REJECTED_OUT_OF_WINDOW 5u
#define TERRASPEC_REMOTE_REJECTED_ROBOTS 6u
#define TERRASPEC_REMOTE_REJECTED_STALE 7u

typedef struct TerraspecEvidenceHeader {
    uint32_t version;
    uint32_t kind;            /* TERRASPEC_EVIDENCE_* */
    uint64_t epoch;           /* the sending daemon run's start; newer: it restarted */
    uint64_t sequence;        /* strictly increasing within an epoch; a keyframe's parts share it */
    uint64_t stamp_ns;        /* own: the map clock the ages count from; remote: 0 */
    float resolution;         /* cell side (m) of gx, gy */
    uint32_t cell_count;
    uint32_t class_count;
    uint32_t condition_count;
    uint32_t band_count;      /* bands of each cell's spectrum in use; 0: none */
    float trust;              /* remote: in (0, 1]; own: 1 */
    uint16_t part;
    uint16_t parts;
    char robot[TERRASPEC_ROBOT_NAME_LEN]; /* remote: the sender; own: empty */
    char class_names[TERRASPEC_MAX_CLASSES][TERRASPEC_CLASS_NAME_LEN];
    char condition_names[TERRASPEC_MAX_CONDITIONS][TERRASPEC_CLASS_NAME_LEN];
    uint64_t remote_received; /* own: remote messages the daemon took */
    uint64_t remote_cells;    /* own: remote cells it fused */
    uint64_t remote_rejected[TERRASPEC_MAX_REMOTE_REJECTIONS]; /* own: by TERRASPEC_REMOTE_REJECTED_* */
} TerraspecEvidenceHeader;

typedef struct TerraspecEvidenceCell {
    int32_t gx;                 /* world cell: floor(x / resolution), map frame */
    int32_t gy;
    float class_probs[TERRASPEC_MAX_CLASSES];        /* sum 1 over class_count, or all 0 (wheels only) */
    float condition_probs[TERRASPEC_MAX_CONDITIONS]; /* sum 1 over condition_count, or all 0 */
    float friction_mean;
    float friction_std;
    float evidence;             /* class evidence (views) behind class_probs */
    float measured_evidence;    /* contact evidence behind the friction; 0: the model's */
    uint32_t observed_age_ms;   /* TERRASPEC_EVIDENCE_NEVER if never seen */
    uint32_t measured_age_ms;   /* TERRASPEC_EVIDENCE_NEVER if never measured */
    uint32_t observations;
    uint32_t measurements;
    uint8_t class_id;           /* TERRASPEC_NO_CLASS if none */
    uint8_t condition_id;       /* TERRASPEC_NO_CONDITION if none */
    uint8_t provenance;         /* the sender's TERRASPEC_PROVENANCE_* (never REMOTE) */
    uint8_t flags;              /* the sender's TERRASPEC_CELL_NOVEL / _SHIFTED */
    uint8_t spectrum[TERRASPEC_MAX_BANDS]; /* reflectance round(r * 255) over band_count; 0 past it */
} TerraspecEvidenceCell;

/* ---- Layout pins ----
 * Every size and offset above, as Rust's terraspec-ipc lays it out. A compiler or packing
 * option that disagrees fails here at compile time instead of misreading shared memory.
 * ipc/tests/layout.rs checks that this list is complete and matches Rust. */
#ifdef __cplusplus
#define TERRASPEC_STATIC_ASSERT(expr, what) static_assert(expr, what)
#else
#define TERRASPEC_STATIC_ASSERT(expr, what) _Static_assert(expr, what)
#endif
TERRASPEC_STATIC_ASSERT(sizeof(TerraspecPose) == 56, "sizeof(TerraspecPose)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecPose, x) == 0, "offsetof(TerraspecPose, x)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecPose, y) == 8, "offsetof(TerraspecPose, y)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecPose, z) == 16, "offsetof(TerraspecPose, z)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecPose, qx) == 24, "offsetof(TerraspecPose, qx)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecPose, qy) == 32, "offsetof(TerraspecPose, qy)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecPose, qz) == 40, "offsetof(TerraspecPose, qz)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecPose, qw) == 48, "offsetof(TerraspecPose, qw)");
TERRASPEC_STATIC_ASSERT(sizeof(TerraspecPoseStamped) == 72, "sizeof(TerraspecPoseStamped)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecPoseStamped, version) == 0, "offsetof(TerraspecPoseStamped, version)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecPoseStamped, sequence) == 4, "offsetof(TerraspecPoseStamped, sequence)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecPoseStamped, stamp_ns) == 8, "offsetof(TerraspecPoseStamped, stamp_ns)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecPoseStamped, pose) == 16, "offsetof(TerraspecPoseStamped, pose)");
TERRASPEC_STATIC_ASSERT(sizeof(TerraspecFrameHeader) == 128, "sizeof(TerraspecFrameHeader)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecFrameHeader, version) == 0, "offsetof(TerraspecFrameHeader, version)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecFrameHeader, pixel_format) == 4, "offsetof(TerraspecFrameHeader, pixel_format)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecFrameHeader, sequence) == 8, "offsetof(TerraspecFrameHeader, sequence)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecFrameHeader, stamp_ns) == 16, "offsetof(TerraspecFrameHeader, stamp_ns)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecFrameHeader, width) == 24, "offsetof(TerraspecFrameHeader, width)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecFrameHeader, height) == 28, "offsetof(TerraspecFrameHeader, height)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecFrameHeader, stride) == 32, "offsetof(TerraspecFrameHeader, stride)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecFrameHeader, camera_pose_valid) == 36, "offsetof(TerraspecFrameHeader, camera_pose_valid)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecFrameHeader, camera_pose) == 40, "offsetof(TerraspecFrameHeader, camera_pose)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecFrameHeader, meta) == 96, "offsetof(TerraspecFrameHeader, meta)");
TERRASPEC_STATIC_ASSERT(sizeof(TerraspecCameraMetadata) == 32, "sizeof(TerraspecCameraMetadata)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecCameraMetadata, valid) == 0, "offsetof(TerraspecCameraMetadata, valid)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecCameraMetadata, exposure_s) == 4, "offsetof(TerraspecCameraMetadata, exposure_s)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecCameraMetadata, analog_gain) == 8, "offsetof(TerraspecCameraMetadata, analog_gain)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecCameraMetadata, digital_gain) == 12, "offsetof(TerraspecCameraMetadata, digital_gain)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecCameraMetadata, wb_gains) == 16, "offsetof(TerraspecCameraMetadata, wb_gains)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecCameraMetadata, reserved) == 28, "offsetof(TerraspecCameraMetadata, reserved)");
TERRASPEC_STATIC_ASSERT(sizeof(TerraspecContactSample) == 64, "sizeof(TerraspecContactSample)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecContactSample, version) == 0, "offsetof(TerraspecContactSample, version)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecContactSample, source) == 4, "offsetof(TerraspecContactSample, source)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecContactSample, stamp_ns) == 8, "offsetof(TerraspecContactSample, stamp_ns)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecContactSample, x) == 16, "offsetof(TerraspecContactSample, x)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecContactSample, y) == 24, "offsetof(TerraspecContactSample, y)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecContactSample, friction) == 32, "offsetof(TerraspecContactSample, friction)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecContactSample, friction_var) == 36, "offsetof(TerraspecContactSample, friction_var)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecContactSample, slip_ratio) == 40, "offsetof(TerraspecContactSample, slip_ratio)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecContactSample, normal_load_n) == 44, "offsetof(TerraspecContactSample, normal_load_n)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecContactSample, flags) == 48, "offsetof(TerraspecContactSample, flags)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecContactSample, traction_force_n) == 52, "offsetof(TerraspecContactSample, traction_force_n)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecContactSample, sequence) == 56, "offsetof(TerraspecContactSample, sequence)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecContactSample, reserved) == 60, "offsetof(TerraspecContactSample, reserved)");
TERRASPEC_STATIC_ASSERT(sizeof(TerraspecCell) == 152, "sizeof(TerraspecCell)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecCell, class_probs) == 0, "offsetof(TerraspecCell, class_probs)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecCell, condition_probs) == 64, "offsetof(TerraspecCell, condition_probs)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecCell, friction_mean) == 80, "offsetof(TerraspecCell, friction_mean)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecCell, friction_std) == 84, "offsetof(TerraspecCell, friction_std)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecCell, confidence) == 88, "offsetof(TerraspecCell, confidence)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecCell, novelty) == 92, "offsetof(TerraspecCell, novelty)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecCell, evidence) == 96, "offsetof(TerraspecCell, evidence)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecCell, measured_evidence) == 100, "offsetof(TerraspecCell, measured_evidence)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecCell, last_observed_ns) == 104, "offsetof(TerraspecCell, last_observed_ns)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecCell, last_shift_ns) == 112, "offsetof(TerraspecCell, last_shift_ns)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecCell, last_measured_ns) == 120, "offsetof(TerraspecCell, last_measured_ns)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecCell, condition_since_ns) == 128, "offsetof(TerraspecCell, condition_since_ns)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecCell, observations) == 136, "offsetof(TerraspecCell, observations)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecCell, measurements) == 140, "offsetof(TerraspecCell, measurements)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecCell, class_id) == 144, "offsetof(TerraspecCell, class_id)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecCell, condition_id) == 145, "offsetof(TerraspecCell, condition_id)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecCell, flags) == 146, "offsetof(TerraspecCell, flags)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecCell, provenance) == 147, "offsetof(TerraspecCell, provenance)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecCell, condition_evidence) == 148, "offsetof(TerraspecCell, condition_evidence)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecCell, reserved) == 149, "offsetof(TerraspecCell, reserved)");
TERRASPEC_STATIC_ASSERT(sizeof(TerraspecMapHeader) == 624, "sizeof(TerraspecMapHeader)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecMapHeader, version) == 0, "offsetof(TerraspecMapHeader, version)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecMapHeader, class_count) == 4, "offsetof(TerraspecMapHeader, class_count)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecMapHeader, sequence) == 8, "offsetof(TerraspecMapHeader, sequence)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecMapHeader, epoch) == 16, "offsetof(TerraspecMapHeader, epoch)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecMapHeader, keyframe_sequence) == 24, "offsetof(TerraspecMapHeader, keyframe_sequence)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecMapHeader, stamp_ns) == 32, "offsetof(TerraspecMapHeader, stamp_ns)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecMapHeader, origin_x) == 40, "offsetof(TerraspecMapHeader, origin_x)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecMapHeader, origin_y) == 48, "offsetof(TerraspecMapHeader, origin_y)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecMapHeader, origin_col) == 56, "offsetof(TerraspecMapHeader, origin_col)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecMapHeader, origin_row) == 64, "offsetof(TerraspecMapHeader, origin_row)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecMapHeader, robot_x) == 72, "offsetof(TerraspecMapHeader, robot_x)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecMapHeader, robot_y) == 80, "offsetof(TerraspecMapHeader, robot_y)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecMapHeader, robot_yaw) == 88, "offsetof(TerraspecMapHeader, robot_yaw)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecMapHeader, resolution) == 96, "offsetof(TerraspecMapHeader, resolution)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecMapHeader, width) == 100, "offsetof(TerraspecMapHeader, width)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecMapHeader, height) == 104, "offsetof(TerraspecMapHeader, height)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecMapHeader, band_count) == 108, "offsetof(TerraspecMapHeader, band_count)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecMapHeader, cell_count) == 112, "offsetof(TerraspecMapHeader, cell_count)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecMapHeader, kind) == 116, "offsetof(TerraspecMapHeader, kind)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecMapHeader, cell_order) == 120, "offsetof(TerraspecMapHeader, cell_order)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecMapHeader, condition_count) == 124, "offsetof(TerraspecMapHeader, condition_count)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecMapHeader, model_id) == 128, "offsetof(TerraspecMapHeader, model_id)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecMapHeader, class_names) == 144, "offsetof(TerraspecMapHeader, class_names)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecMapHeader, condition_names) == 528, "offsetof(TerraspecMapHeader, condition_names)");
TERRASPEC_STATIC_ASSERT(sizeof(TerraspecSpectraHeader) == 288, "sizeof(TerraspecSpectraHeader)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecSpectraHeader, version) == 0, "offsetof(TerraspecSpectraHeader, version)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecSpectraHeader, band_count) == 4, "offsetof(TerraspecSpectraHeader, band_count)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecSpectraHeader, sequence) == 8, "offsetof(TerraspecSpectraHeader, sequence)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecSpectraHeader, epoch) == 16, "offsetof(TerraspecSpectraHeader, epoch)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecSpectraHeader, cell_count) == 24, "offsetof(TerraspecSpectraHeader, cell_count)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecSpectraHeader, cell_order) == 28, "offsetof(TerraspecSpectraHeader, cell_order)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecSpectraHeader, wavelengths_nm) == 32, "offsetof(TerraspecSpectraHeader, wavelengths_nm)");
TERRASPEC_STATIC_ASSERT(sizeof(TerraspecCellUpdate) == 416, "sizeof(TerraspecCellUpdate)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecCellUpdate, index) == 0, "offsetof(TerraspecCellUpdate, index)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecCellUpdate, reserved) == 4, "offsetof(TerraspecCellUpdate, reserved)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecCellUpdate, cell) == 8, "offsetof(TerraspecCellUpdate, cell)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecCellUpdate, spectrum) == 160, "offsetof(TerraspecCellUpdate, spectrum)");
TERRASPEC_STATIC_ASSERT(sizeof(TerraspecQueryRequest) == 32, "sizeof(TerraspecQueryRequest)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecQueryRequest, version) == 0, "offsetof(TerraspecQueryRequest, version)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecQueryRequest, kind) == 4, "offsetof(TerraspecQueryRequest, kind)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecQueryRequest, x) == 8, "offsetof(TerraspecQueryRequest, x)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecQueryRequest, y) == 16, "offsetof(TerraspecQueryRequest, y)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecQueryRequest, index) == 24, "offsetof(TerraspecQueryRequest, index)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecQueryRequest, reserved) == 28, "offsetof(TerraspecQueryRequest, reserved)");
TERRASPEC_STATIC_ASSERT(sizeof(TerraspecQueryResponse) == 704, "sizeof(TerraspecQueryResponse)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecQueryResponse, version) == 0, "offsetof(TerraspecQueryResponse, version)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecQueryResponse, status) == 4, "offsetof(TerraspecQueryResponse, status)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecQueryResponse, map_sequence) == 8, "offsetof(TerraspecQueryResponse, map_sequence)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecQueryResponse, index) == 16, "offsetof(TerraspecQueryResponse, index)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecQueryResponse, band_count) == 20, "offsetof(TerraspecQueryResponse, band_count)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecQueryResponse, centre_x) == 24, "offsetof(TerraspecQueryResponse, centre_x)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecQueryResponse, centre_y) == 32, "offsetof(TerraspecQueryResponse, centre_y)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecQueryResponse, cell) == 40, "offsetof(TerraspecQueryResponse, cell)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecQueryResponse, spectrum) == 192, "offsetof(TerraspecQueryResponse, spectrum)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecQueryResponse, spectrum_std) == 448, "offsetof(TerraspecQueryResponse, spectrum_std)");
TERRASPEC_STATIC_ASSERT(sizeof(TerraspecStageLatency) == 16, "sizeof(TerraspecStageLatency)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecStageLatency, p50_us) == 0, "offsetof(TerraspecStageLatency, p50_us)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecStageLatency, p99_us) == 4, "offsetof(TerraspecStageLatency, p99_us)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecStageLatency, max_us) == 8, "offsetof(TerraspecStageLatency, max_us)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecStageLatency, samples) == 12, "offsetof(TerraspecStageLatency, samples)");
TERRASPEC_STATIC_ASSERT(sizeof(TerraspecStats) == 960, "sizeof(TerraspecStats)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecStats, version) == 0, "offsetof(TerraspecStats, version)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecStats, reserved) == 4, "offsetof(TerraspecStats, reserved)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecStats, uptime_ns) == 8, "offsetof(TerraspecStats, uptime_ns)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecStats, epoch) == 16, "offsetof(TerraspecStats, epoch)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecStats, frames_received) == 24, "offsetof(TerraspecStats, frames_received)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecStats, frames_processed) == 32, "offsetof(TerraspecStats, frames_processed)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecStats, frames_dropped) == 40, "offsetof(TerraspecStats, frames_dropped)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecStats, frames_overwritten) == 48, "offsetof(TerraspecStats, frames_overwritten)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecStats, rejected) == 56, "offsetof(TerraspecStats, rejected)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecStats, poses_received) == 184, "offsetof(TerraspecStats, poses_received)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecStats, pose_rejected) == 192, "offsetof(TerraspecStats, pose_rejected)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecStats, contacts_received) == 320, "offsetof(TerraspecStats, contacts_received)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecStats, contact_rejected) == 328, "offsetof(TerraspecStats, contact_rejected)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecStats, intake_resets) == 456, "offsetof(TerraspecStats, intake_resets)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecStats, receive_errors) == 464, "offsetof(TerraspecStats, receive_errors)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecStats, receive_capped) == 472, "offsetof(TerraspecStats, receive_capped)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecStats, queries_served) == 480, "offsetof(TerraspecStats, queries_served)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecStats, queries_bad) == 488, "offsetof(TerraspecStats, queries_bad)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecStats, publish_failures) == 496, "offsetof(TerraspecStats, publish_failures)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecStats, cells_updated) == 504, "offsetof(TerraspecStats, cells_updated)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecStats, inference_batches) == 512, "offsetof(TerraspecStats, inference_batches)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecStats, inference_patches) == 520, "offsetof(TerraspecStats, inference_patches)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecStats, map_sequence) == 528, "offsetof(TerraspecStats, map_sequence)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecStats, shifts_detected) == 536, "offsetof(TerraspecStats, shifts_detected)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecStats, inference_provider) == 544, "offsetof(TerraspecStats, inference_provider)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecStats, inference_precision) == 548, "offsetof(TerraspecStats, inference_precision)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecStats, cell_budget) == 552, "offsetof(TerraspecStats, cell_budget)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecStats, candidate_count) == 556, "offsetof(TerraspecStats, candidate_count)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecStats, cells_observed) == 560, "offsetof(TerraspecStats, cells_observed)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecStats, cells_total) == 564, "offsetof(TerraspecStats, cells_total)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecStats, age_p50_ms) == 568, "offsetof(TerraspecStats, age_p50_ms)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecStats, age_p99_ms) == 572, "offsetof(TerraspecStats, age_p99_ms)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecStats, stages) == 576, "offsetof(TerraspecStats, stages)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecStats, candidates) == 704, "offsetof(TerraspecStats, candidates)");
TERRASPEC_STATIC_ASSERT(sizeof(TerraspecProviderCandidate) == 32, "sizeof(TerraspecProviderCandidate)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecProviderCandidate, provider) == 0, "offsetof(TerraspecProviderCandidate, provider)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecProviderCandidate, precision) == 4, "offsetof(TerraspecProviderCandidate, precision)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecProviderCandidate, outcome) == 8, "offsetof(TerraspecProviderCandidate, outcome)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecProviderCandidate, reserved) == 12, "offsetof(TerraspecProviderCandidate, reserved)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecProviderCandidate, per_patch_us) == 16, "offsetof(TerraspecProviderCandidate, per_patch_us)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecProviderCandidate, spectrum_mse) == 20, "offsetof(TerraspecProviderCandidate, spectrum_mse)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecProviderCandidate, class_agreement) == 24, "offsetof(TerraspecProviderCandidate, class_agreement)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecProviderCandidate, reserved2) == 28, "offsetof(TerraspecProviderCandidate, reserved2)");
TERRASPEC_STATIC_ASSERT(sizeof(TerraspecTruthHeader) == 48, "sizeof(TerraspecTruthHeader)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecTruthHeader, version) == 0, "offsetof(TerraspecTruthHeader, version)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecTruthHeader, resolution) == 4, "offsetof(TerraspecTruthHeader, resolution)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecTruthHeader, origin_x) == 8, "offsetof(TerraspecTruthHeader, origin_x)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecTruthHeader, origin_y) == 16, "offsetof(TerraspecTruthHeader, origin_y)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecTruthHeader, width) == 24, "offsetof(TerraspecTruthHeader, width)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecTruthHeader, height) == 28, "offsetof(TerraspecTruthHeader, height)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecTruthHeader, stamp_ns) == 32, "offsetof(TerraspecTruthHeader, stamp_ns)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecTruthHeader, rain_started_ns) == 40, "offsetof(TerraspecTruthHeader, rain_started_ns)");
TERRASPEC_STATIC_ASSERT(sizeof(TerraspecTruthCell) == 8, "sizeof(TerraspecTruthCell)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecTruthCell, class_id) == 0, "offsetof(TerraspecTruthCell, class_id)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecTruthCell, condition) == 1, "offsetof(TerraspecTruthCell, condition)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecTruthCell, reserved) == 2, "offsetof(TerraspecTruthCell, reserved)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecTruthCell, friction) == 4, "offsetof(TerraspecTruthCell, friction)");
TERRASPEC_STATIC_ASSERT(sizeof(TerraspecEvidenceHeader) == 720, "sizeof(TerraspecEvidenceHeader)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecEvidenceHeader, version) == 0, "offsetof(TerraspecEvidenceHeader, version)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecEvidenceHeader, kind) == 4, "offsetof(TerraspecEvidenceHeader, kind)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecEvidenceHeader, epoch) == 8, "offsetof(TerraspecEvidenceHeader, epoch)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecEvidenceHeader, sequence) == 16, "offsetof(TerraspecEvidenceHeader, sequence)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecEvidenceHeader, stamp_ns) == 24, "offsetof(TerraspecEvidenceHeader, stamp_ns)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecEvidenceHeader, resolution) == 32, "offsetof(TerraspecEvidenceHeader, resolution)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecEvidenceHeader, cell_count) == 36, "offsetof(TerraspecEvidenceHeader, cell_count)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecEvidenceHeader, class_count) == 40, "offsetof(TerraspecEvidenceHeader, class_count)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecEvidenceHeader, condition_count) == 44, "offsetof(TerraspecEvidenceHeader, condition_count)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecEvidenceHeader, band_count) == 48, "offsetof(TerraspecEvidenceHeader, band_count)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecEvidenceHeader, trust) == 52, "offsetof(TerraspecEvidenceHeader, trust)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecEvidenceHeader, part) == 56, "offsetof(TerraspecEvidenceHeader, part)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecEvidenceHeader, parts) == 58, "offsetof(TerraspecEvidenceHeader, parts)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecEvidenceHeader, robot) == 60, "offsetof(TerraspecEvidenceHeader, robot)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecEvidenceHeader, class_names) == 92, "offsetof(TerraspecEvidenceHeader, class_names)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecEvidenceHeader, condition_names) == 476, "offsetof(TerraspecEvidenceHeader, condition_names)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecEvidenceHeader, remote_received) == 576, "offsetof(TerraspecEvidenceHeader, remote_received)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecEvidenceHeader, remote_cells) == 584, "offsetof(TerraspecEvidenceHeader, remote_cells)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecEvidenceHeader, remote_rejected) == 592, "offsetof(TerraspecEvidenceHeader, remote_rejected)");
TERRASPEC_STATIC_ASSERT(sizeof(TerraspecEvidenceCell) == 188, "sizeof(TerraspecEvidenceCell)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecEvidenceCell, gx) == 0, "offsetof(TerraspecEvidenceCell, gx)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecEvidenceCell, gy) == 4, "offsetof(TerraspecEvidenceCell, gy)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecEvidenceCell, class_probs) == 8, "offsetof(TerraspecEvidenceCell, class_probs)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecEvidenceCell, condition_probs) == 72, "offsetof(TerraspecEvidenceCell, condition_probs)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecEvidenceCell, friction_mean) == 88, "offsetof(TerraspecEvidenceCell, friction_mean)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecEvidenceCell, friction_std) == 92, "offsetof(TerraspecEvidenceCell, friction_std)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecEvidenceCell, evidence) == 96, "offsetof(TerraspecEvidenceCell, evidence)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecEvidenceCell, measured_evidence) == 100, "offsetof(TerraspecEvidenceCell, measured_evidence)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecEvidenceCell, observed_age_ms) == 104, "offsetof(TerraspecEvidenceCell, observed_age_ms)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecEvidenceCell, measured_age_ms) == 108, "offsetof(TerraspecEvidenceCell, measured_age_ms)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecEvidenceCell, observations) == 112, "offsetof(TerraspecEvidenceCell, observations)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecEvidenceCell, measurements) == 116, "offsetof(TerraspecEvidenceCell, measurements)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecEvidenceCell, class_id) == 120, "offsetof(TerraspecEvidenceCell, class_id)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecEvidenceCell, condition_id) == 121, "offsetof(TerraspecEvidenceCell, condition_id)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecEvidenceCell, provenance) == 122, "offsetof(TerraspecEvidenceCell, provenance)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecEvidenceCell, flags) == 123, "offsetof(TerraspecEvidenceCell, flags)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecEvidenceCell, spectrum) == 124, "offsetof(TerraspecEvidenceCell, spectrum)");
TERRASPEC_STATIC_ASSERT(sizeof(TerraspecCorrection) == 16, "sizeof(TerraspecCorrection)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecCorrection, offset) == 0, "offsetof(TerraspecCorrection, offset)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecCorrection, scale) == 4, "offsetof(TerraspecCorrection, scale)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecCorrection, residual_std) == 8, "offsetof(TerraspecCorrection, residual_std)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecCorrection, cells) == 12, "offsetof(TerraspecCorrection, cells)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecCorrectionTable, version) == 0, "offsetof(TerraspecCorrectionTable, version)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecCorrectionTable, class_count) == 4, "offsetof(TerraspecCorrectionTable, class_count)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecCorrectionTable, epoch) == 8, "offsetof(TerraspecCorrectionTable, epoch)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecCorrectionTable, stamp_ns) == 16, "offsetof(TerraspecCorrectionTable, stamp_ns)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecCorrectionTable, condition_count) == 24, "offsetof(TerraspecCorrectionTable, condition_count)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecCorrectionTable, min_cells) == 28, "offsetof(TerraspecCorrectionTable, min_cells)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecCorrectionTable, contacts_fused) == 32, "offsetof(TerraspecCorrectionTable, contacts_fused)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecCorrectionTable, class_names) == 40, "offsetof(TerraspecCorrectionTable, class_names)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecCorrectionTable, condition_names) == 424, "offsetof(TerraspecCorrectionTable, condition_names)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecCorrectionTable, entries) == 520, "offsetof(TerraspecCorrectionTable, entries)");
TERRASPEC_STATIC_ASSERT(sizeof(TerraspecContactSource) == 16, "sizeof(TerraspecContactSource)");
TERRASPEC_STATIC_ASSERT(sizeof(TerraspecCorrectionTable) == 1840, "sizeof(TerraspecCorrectionTable)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecCorrectionTable, learner) == 1800, "offsetof(TerraspecCorrectionTable, learner)");
TERRASPEC_STATIC_ASSERT(sizeof(TerraspecLearnerSummary) == 40, "sizeof(TerraspecLearnerSummary)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecLearnerSummary, enabled) == 0, "offsetof(TerraspecLearnerSummary, enabled)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecLearnerSummary, pairs) == 4, "offsetof(TerraspecLearnerSummary, pairs)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecLearnerSummary, learned) == 8, "offsetof(TerraspecLearnerSummary, learned)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecLearnerSummary, effective_pairs) == 16, "offsetof(TerraspecLearnerSummary, effective_pairs)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecLearnerSummary, holdout_mae) == 20, "offsetof(TerraspecLearnerSummary, holdout_mae)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecLearnerSummary, holdout_coverage_2sigma) == 24, "offsetof(TerraspecLearnerSummary, holdout_coverage_2sigma)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecLearnerSummary, calibration) == 28, "offsetof(TerraspecLearnerSummary, calibration)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecLearnerSummary, cells_predicted) == 32, "offsetof(TerraspecLearnerSummary, cells_predicted)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecLearnerSummary, reserved) == 36, "offsetof(TerraspecLearnerSummary, reserved)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecCorrectionTable, sources) == 1544, "offsetof(TerraspecCorrectionTable, sources)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecContactSource, source) == 0, "offsetof(TerraspecContactSource, source)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecContactSource, samples) == 4, "offsetof(TerraspecContactSource, samples)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecContactSource, variance_scale) == 8, "offsetof(TerraspecContactSource, variance_scale)");
TERRASPEC_STATIC_ASSERT(offsetof(TerraspecContactSource, bias) == 12, "offsetof(TerraspecContactSource, bias)");

/* ---- C ABI (libterraspec_capi) ---- */

/* Status codes of the functions below. */
#define TERRASPEC_OK 0
#define TERRASPEC_ERR_ARGUMENT -1  /* a null pointer or invalid string */
#define TERRASPEC_ERR_OPEN -2      /* the map services could not be opened */
#define TERRASPEC_ERR_NO_MAP -3    /* no snapshot has been received yet */
#define TERRASPEC_ERR_TIMEOUT -4   /* nothing new arrived before the timeout */
#define TERRASPEC_ERR_OUTSIDE -5   /* the point lies outside the map window */
#define TERRASPEC_ERR_VERSION -6   /* the daemon speaks another IPC version */
#define TERRASPEC_ERR_RECEIVE -7   /* iceoryx2 failed to receive */
#define TERRASPEC_ERR_SEND -8      /* iceoryx2 failed to loan or send */
#define TERRASPEC_ERR_PANIC -9     /* the library panicked (a bug); see terraspec_last_error */
#define TERRASPEC_ERR_IMPOSTOR -10 /* the map is published by a process other than terraspecd: refused */

/* Why this thread's last failing call failed (a status code other than TERRASPEC_OK, or
 * NULL from an open function): a sentence, "" before any failure, valid until this
 * thread's next failing call. Never NULL. */
const char *terraspec_last_error(void);

/* An open subscription to a daemon's map; owned by the caller until terraspec_map_close.
 * Thread safety: a handle is single-threaded. Use it from one thread at a time (it may
 * move between threads with external locking); the pointers terraspec_map_cells hands out
 * are invalidated by the next call on the same handle. Threads that each need the map
 * open a handle each; handles are independent. */
typedef struct TerraspecMap TerraspecMap;

/* Opens the map of the daemon serving `prefix` (NULL means "terraspec"). Returns NULL on
 * failure. Does not wait for the daemon: the first snapshot arrives through wait/latest. */
TerraspecMap *terraspec_map_open(const char *prefix);

/* Waits up to timeout_ms for a map newer than the one held; TERRASPEC_OK when one arrived,
 * TERRASPEC_ERR_TIMEOUT only once the whole timeout has passed. */
int terraspec_map_wait(TerraspecMap *map, uint32_t timeout_ms);

/* Copies the header of the latest snapshot held (after draining any newer one). */
int terraspec_map_latest(TerraspecMap *map, TerraspecMapHeader *header_out);

/* Points *cells_out at the held snapshot's cells (valid until the next wait/latest/close)
 * and writes their number to *count_out. */
int terraspec_map_cells(TerraspecMap *map, const TerraspecCell **cells_out, size_t *count_out);

/* Copies the cell holding map-frame point (x, y) of the held snapshot. */
int terraspec_map_cell_at(TerraspecMap *map, double x, double y, TerraspecCell *cell_out);

/* Releases the subscription. NULL is allowed. */
void terraspec_map_close(TerraspecMap *map);

/* ---- Publishing, for camera drivers and drive controllers written in C/C++ ---- */

/* A frame publisher for camera `camera` (NULL: "front") on `prefix` (NULL: "terraspec"),
 * for frames of at most `max_bytes` pixel bytes; NULL on failure. */
typedef struct TerraspecFramePublisher TerraspecFramePublisher;
TerraspecFramePublisher *terraspec_frames_open(const char *prefix, const char *camera, size_t max_bytes);
/* Publishes `header` (version and sequence are filled in; set meta.valid bits for the
 * exposure fields the camera reports) over `len` pixel bytes, copied once into shared
 * memory, and wakes the daemon. */
int terraspec_frame_publish(TerraspecFramePublisher *publisher, const TerraspecFrameHeader *header,
                            const uint8_t *pixels, size_t len);
void terraspec_frames_close(TerraspecFramePublisher *publisher);

/* A contact-sample publisher on `prefix` (NULL: "terraspec"); NULL on failure. */
typedef struct TerraspecContactPublisher TerraspecContactPublisher;
TerraspecContactPublisher *terraspec_contacts_open(const char *prefix);
/* Publishes one contact sample (version and sequence are filled in). */
int terraspec_contact_publish(TerraspecContactPublisher *publisher, const TerraspecContactSample *sample);
void terraspec_contacts_close(TerraspecContactPublisher *publisher);

#ifdef __cplusplus
}
#endif

#endif /* TERRASPEC_H */
