/* A C camera driver: publish frames with their exposure metadata, and a pose, to terraspecd.
 * Build: cc -I ipc/include examples/c/camera_driver.c -L target/release -lterraspec_capi
 * Usage: camera_driver [prefix] [frames] [stamp_ns]
 * Sends `frames` 640x480 RGB frames 100 ms apart (stamps from `stamp_ns`, default the
 * host clock), each carrying its own camera pose and exposure (4 ms at gain 2, white
 * balance 2.0 / 1.0 / 1.6). A drive controller publishes contact samples the same way
 * (terraspec_contacts_open / terraspec_contact_publish). */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "terraspec.h"

#define WIDTH 640
#define HEIGHT 480

static uint64_t host_ns(void) {
    struct timespec t;
    clock_gettime(CLOCK_REALTIME, &t);
    return (uint64_t)t.tv_sec * 1000000000ull + (uint64_t)t.tv_nsec;
}

int main(int argc, char **argv) {
    const char *prefix = argc > 1 ? argv[1] : "terraspec";
    int frames = argc > 2 ? atoi(argv[2]) : 10;
    uint64_t stamp = argc > 3 ? strtoull(argv[3], NULL, 10) : 0;

    static uint8_t pixels[WIDTH * HEIGHT * 3];
    for (size_t i = 0; i < sizeof pixels; i++) {
        pixels[i] = (uint8_t)((i * 31 + i / 1920 * 17) % 251);
    }
    TerraspecFramePublisher *camera = terraspec_frames_open(prefix, "front", sizeof pixels);
    if (camera == NULL) {
        fprintf(stderr, "cannot open the frames service on prefix '%s': %s\n", prefix, terraspec_last_error());
        return 2;
    }
    TerraspecFrameHeader header;
    memset(&header, 0, sizeof header);
    header.pixel_format = TERRASPEC_PIXEL_RGB8;
    header.width = WIDTH;
    header.height = HEIGHT;
    header.stride = WIDTH * 3;
    /* The camera knows its own pose: 1.2 m up, looking along +x and 30 degrees down
     * (optical frame: x right, y down, z forward). */
    header.camera_pose_valid = 1;
    header.camera_pose = (TerraspecPose){0.0, 0.0, 1.2, -0.612372, 0.612372, -0.353553, 0.353553};
    header.meta.valid = TERRASPEC_META_EXPOSURE | TERRASPEC_META_ANALOG_GAIN | TERRASPEC_META_WHITE_BALANCE;
    header.meta.exposure_s = 0.004f;
    header.meta.analog_gain = 2.0f;
    header.meta.digital_gain = 1.0f;
    header.meta.wb_gains[0] = 2.0f;
    header.meta.wb_gains[1] = 1.0f;
    header.meta.wb_gains[2] = 1.6f;
    int sent = 0;
    for (int i = 0; i < frames; i++) {
        header.stamp_ns = stamp != 0 ? stamp + (uint64_t)i * 100000000ull : host_ns();
        int rc = terraspec_frame_publish(camera, &header, pixels, sizeof pixels);
        if (rc != TERRASPEC_OK) {
            fprintf(stderr, "frame %d not sent (code %d): %s\n", i, rc, terraspec_last_error());
            terraspec_frames_close(camera);
            return 1;
        }
        sent++;
        struct timespec pause = {0, 100000000};
        nanosleep(&pause, NULL);
    }
    printf("sent=%d\n", sent);
    terraspec_frames_close(camera);
    return 0;
}
