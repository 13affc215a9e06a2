/* A C planner: subscribe to the live terraspec map and print the cell at (x, y).
 * Build: cc -I ipc/include examples/c/map_reader.c -L target/release -lterraspec_capi
 * Usage: map_reader [prefix] [x] [y] [timeout_ms] */
#include <stdio.h>
#include <stdlib.h>

#include "terraspec.h"

int main(int argc, char **argv) {
    const char *prefix = argc > 1 ? argv[1] : "terraspec";
    double x = argc > 2 ? atof(argv[2]) : 0.0;
    double y = argc > 3 ? atof(argv[3]) : 0.0;
    uint32_t timeout_ms = argc > 4 ? (uint32_t)atoi(argv[4]) : 5000;

    TerraspecMap *map = terraspec_map_open(prefix);
    if (map == NULL) {
        fprintf(stderr, "cannot open the terraspec map on prefix '%s': %s\n", prefix, terraspec_last_error());
        return 2;
    }
    int rc = terraspec_map_wait(map, timeout_ms);
    if (rc != TERRASPEC_OK) {
        fprintf(stderr, "no map within %u ms (code %d): %s\n", timeout_ms, rc, terraspec_last_error());
        terraspec_map_close(map);
        return 2;
    }
    TerraspecMapHeader header;
    TerraspecCell cell;
    if (terraspec_map_latest(map, &header) != TERRASPEC_OK || terraspec_map_cell_at(map, x, y, &cell) != TERRASPEC_OK) {
        fprintf(stderr, "(%.2f, %.2f) is not in the map\n", x, y);
        terraspec_map_close(map);
        return 1;
    }
    const char *name = cell.class_id < header.class_count ? header.class_names[cell.class_id] : "none";
    const char *condition = cell.condition_id < header.condition_count && cell.condition_id < TERRASPEC_MAX_CONDITIONS
                                ? header.condition_names[cell.condition_id]
                                : "none";
    printf("sequence=%llu cells=%ux%u class=%s confidence=%.3f friction=%.3f+-%.3f observations=%u flags=%u "
           "condition=%s provenance=%u condition_evidence=%u condition_since_ns=%llu\n",
           (unsigned long long)header.sequence, header.width, header.height, name, cell.confidence,
           cell.friction_mean, cell.friction_std, cell.observations, cell.flags, condition, cell.provenance,
           cell.condition_evidence, (unsigned long long)cell.condition_since_ns);
    terraspec_map_close(map);
    return 0;
}
