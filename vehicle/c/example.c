/* example.c — read a cached coefficient document and apply it to one reading.
 *
 *   cc -std=c99 -O2 -Wall -Wextra -pedantic example.c -lm -o example
 *   ./example ~/.cache/magcal/AUV-01.json -1800 1450 -5000 10 -5
 *   ./example ~/.cache/magcal/AUV-03.json -1800 1450 -5000 10 -5 current_a=7.2   (current_comp documents)
 *
 * The document must come from the companion computer's verified cache (vehicle/client.py):
 * this header does not check the signature.
 */
#define MAGCAL_APPLY_IMPLEMENTATION
#include "magcal_apply.h"

#include <stdio.h>
#include <string.h>

int main(int argc, char **argv)
{
    static char text[256 * 1024];
    size_t n;
    FILE *f;
    int rc;
    magcal_coeffs c;
    magcal_output out;
    double raw[3], currents[MAGCAL_MAX_CURRENTS];
    int i, k;

    if (argc < 7) {
        fprintf(stderr, "usage: %s DOCUMENT.json RAW_X RAW_Y RAW_Z ROLL_DEG PITCH_DEG [CHANNEL=AMPS ...]\n", argv[0]);
        return 2;
    }
    f = fopen(argv[1], "rb");
    if (f == NULL) { perror(argv[1]); return 1; }
    n = fread(text, 1, sizeof text, f);
    fclose(f);
    rc = magcal_parse(text, n, &c);
    if (rc != MAGCAL_OK) {
        /* Keep steering by the previous coefficients, or not by magnetometer heading at all. */
        fprintf(stderr, "%s: refused: %s\n", argv[1], magcal_strerror(rc));
        return 1;
    }
    raw[0] = strtod(argv[2], NULL);
    raw[1] = strtod(argv[3], NULL);
    raw[2] = strtod(argv[4], NULL);
    /* Thruster-current compensation: one live current per channel the document names. */
    for (k = 0; k < MAGCAL_MAX_CURRENTS; k++) currents[k] = 0.0;
    for (i = 7; i < argc; i++) {
        const char *eq = strchr(argv[i], '=');
        char name[MAGCAL_CURRENT_NAME_MAX + 1];
        size_t n = eq == NULL ? 0 : (size_t)(eq - argv[i]);
        if (eq == NULL || n == 0 || n > MAGCAL_CURRENT_NAME_MAX) {
            fprintf(stderr, "%s: expected CHANNEL=AMPS\n", argv[i]);
            return 2;
        }
        memcpy(name, argv[i], n);
        name[n] = '\0';
        k = magcal_current_index(&c, name);
        if (k < 0) {
            fprintf(stderr, "%s: the document does not compensate channel %s\n", argv[1], name);
            return 2;
        }
        currents[k] = strtod(eq + 1, NULL);
    }
    rc = magcal_apply_currents(&c, raw, currents, argc - 7 == c.n_currents ? c.n_currents : -1,
                               strtod(argv[5], NULL), strtod(argv[6], NULL), &out);
    if (rc != MAGCAL_OK) {
        fprintf(stderr, "%s: refused: %s\n", argv[1], magcal_strerror(rc));
        return 1;
    }
    printf("vehicle %s version %ld (%s)\n", c.vehicle_id, c.version,
           c.model == MAGCAL_MODEL_FULL ? "full" : "axis-aligned");
    printf("field [nT]  %.3f %.3f %.3f  |H| %.3f\n", out.field_nT[0], out.field_nT[1], out.field_nT[2],
           out.total_nT);
    printf("heading_mag %.4f deg  heading %.4f deg\n", out.heading_mag_deg, out.heading_deg);
    return 0;
}
