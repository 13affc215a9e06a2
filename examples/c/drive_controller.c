/* A C drive controller: publish each wheel's contact friction to terraspecd.
 * Build: cc -I ipc/include examples/c/drive_controller.c -L target/release -lterraspec_capi -lm
 * Usage: drive_controller [prefix] [steps] [x0] [y0]
 * Drives a four-wheeled robot (wheels at +-0.35 m, +-0.3 m) along +x from (x0, y0) at
 * 1 m/s, one step every 20 ms. The front wheels report a friction estimate with its
 * variance (TERRASPEC_CONTACT_FRICTION); the rear wheels report what a motor controller
 * knows, slip ratio, normal load and traction force (TERRASPEC_CONTACT_SLIP), which the
 * daemon turns into friction in one documented place (docs/perception.md, Contacts). The
 * ground offers friction 0.6 everywhere. */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "terraspec.h"

static uint64_t host_ns(void) {
    struct timespec t;
    clock_gettime(CLOCK_REALTIME, &t);
    return (uint64_t)t.tv_sec * 1000000000ull + (uint64_t)t.tv_nsec;
}

int main(int argc, char **argv) {
    const char *prefix = argc > 1 ? argv[1] : "terraspec";
    int steps = argc > 2 ? atoi(argv[2]) : 50;
    double x0 = argc > 3 ? atof(argv[3]) : 0.0;
    double y0 = argc > 4 ? atof(argv[4]) : 0.0;
    const double wheel_x[4] = {0.35, 0.35, -0.35, -0.35};
    const double wheel_y[4] = {0.3, -0.3, 0.3, -0.3};
    const float mu = 0.6f, slip = 0.12f, load_n = 900.0f, slip_scale = 0.08f;

    TerraspecContactPublisher *contacts = terraspec_contacts_open(prefix);
    if (contacts == NULL) {
        fprintf(stderr, "cannot open the contact service on prefix '%s': %s\n", prefix, terraspec_last_error());
        return 2;
    }
    int sent = 0;
    for (int step = 0; step < steps; step++) {
        double x = x0 + 0.02 * step;
        uint64_t stamp = host_ns();
        for (uint32_t wheel = 0; wheel < 4; wheel++) {
            TerraspecContactSample s;
            memset(&s, 0, sizeof s);
            s.source = wheel;
            s.stamp_ns = stamp;
            s.x = x + wheel_x[wheel];
            s.y = y0 + wheel_y[wheel];
            if (wheel < 2) {
                s.flags = TERRASPEC_CONTACT_FRICTION;
                s.friction = mu;
                s.friction_var = 0.02f * 0.02f;
            } else {
                /* The tyre uses mu * (1 - exp(-slip / slip_scale)) of the load. */
                s.flags = TERRASPEC_CONTACT_SLIP;
                s.slip_ratio = slip;
                s.normal_load_n = load_n;
                s.traction_force_n = mu * (1.0f - expf(-slip / slip_scale)) * load_n;
            }
            int rc = terraspec_contact_publish(contacts, &s);
            if (rc != TERRASPEC_OK) {
                fprintf(stderr, "contact %d not sent (code %d): %s\n", sent, rc, terraspec_last_error());
                terraspec_contacts_close(contacts);
                return 1;
            }
            sent++;
        }
        struct timespec pause = {0, 20000000};
        nanosleep(&pause, NULL);
    }
    printf("sent=%d\n", sent);
    terraspec_contacts_close(contacts);
    return 0;
}
