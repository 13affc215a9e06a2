/*
 * terraspec.h: the terraspec shared-memory contract (IPC version 1) and the C ABI of
 * libterraspec_capi for C and C++ planners.
 *
 * The structs mirror terraspec-ipc's #[repr(C)] types byte for byte; a test in ipc/tests
 * compiles a program against this header and compares every size and offset with Rust's.
 * Change both together and bump TERRASPEC_IPC_VERSION and the type names' V suffix.
 */
#ifndef TERRASPEC_H
#define TERRASPEC_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

#define TERRASPEC_IPC_VERSION 1u
#define TERRASPEC_MAX_CLASSES 16
#define TERRASPEC_MAX_BANDS 64
#define TERRASPEC_CLASS_NAME_LEN 24
#define TERRASPEC_NO_CLASS 255u

/* Cell.flags bits */
#define TERRASPEC_CELL_OBSERVED 1u
#define TERRASPEC_CELL_NOVEL 2u
#define TERRASPEC_CELL_SHIFTED 4u
#define TERRASPEC_CELL_STALE 8u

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
    uint32_t reserved;
    uint64_t stamp_ns;
    TerraspecPose pose;
} TerraspecPoseStamped;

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
} TerraspecFrameHeader;

typedef struct TerraspecCell {
    float class_probs[TERRASPEC_MAX_CLASSES];
    float friction_mean;
    float friction_std;
    float confidence;
    float novelty;
    uint64_t last_observed_ns;
    uint64_t last_shift_ns;
    uint32_t observations;
    uint8_t class_id;
    uint8_t flags;
    uint8_t reserved[2];
} TerraspecCell;

typedef struct TerraspecMapHeader {
    uint32_t version;
    uint32_t class_count;
    uint64_t sequence;
    uint64_t stamp_ns;
    double origin_x;
    double origin_y;
    double robot_x;
    double robot_y;
    double robot_yaw;
    float resolution;
    uint32_t width;
    uint32_t height;
    uint32_t band_count;
    uint32_t cell_count;
    uint32_t reserved;
    uint8_t model_id[16];
    char class_names[TERRASPEC_MAX_CLASSES][TERRASPEC_CLASS_NAME_LEN];
} TerraspecMapHeader;

typedef struct TerraspecSpectraHeader {
    uint32_t version;
    uint32_t band_count;
    uint64_t sequence;
    uint32_t cell_count;
    uint32_t reserved;
    float wavelengths_nm[TERRASPEC_MAX_BANDS];
} TerraspecSpectraHeader;

typedef struct TerraspecCellUpdate {
    uint32_t index;
    uint32_t reserved;
    TerraspecCell cell;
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

typedef struct TerraspecStats {
    uint32_t version;
    uint32_t reserved;
    uint64_t uptime_ns;
    uint64_t frames_received;
    uint64_t frames_processed;
    uint64_t frames_dropped;
    uint64_t frames_overwritten;
    uint64_t rejected[8];
    uint64_t cells_updated;
    uint64_t inference_batches;
    uint64_t inference_patches;
    uint64_t map_sequence;
    uint64_t shifts_detected;
    uint32_t cells_observed;
    uint32_t cells_total;
    float age_p50_ms;
    float age_p99_ms;
    TerraspecStageLatency stages[6];
} TerraspecStats;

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

/* An open subscription to a daemon's map; owned by the caller until terraspec_map_close. */
typedef struct TerraspecMap TerraspecMap;

/* Opens the map of the daemon serving `prefix` (NULL means "terraspec"). Returns NULL on
 * failure. Does not wait for the daemon: the first snapshot arrives through wait/latest. */
TerraspecMap *terraspec_map_open(const char *prefix);

/* Waits up to timeout_ms for a map newer than the one held; TERRASPEC_OK when one arrived. */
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

#ifdef __cplusplus
}
#endif

#endif /* TERRASPEC_H */
