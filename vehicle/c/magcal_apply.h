/*
 * magcal_apply.h — apply a magcal coefficient document on the vehicle (docs/coefficient-document.md), C99.
 *
 * Single header, no dependency beyond <math.h>, <string.h> and <stdlib.h> (strtod):
 *
 *   #define MAGCAL_APPLY_IMPLEMENTATION   // in exactly one .c file
 *   #include "magcal_apply.h"
 *
 *   magcal_coeffs c;
 *   int rc = magcal_parse(text, text_len, &c);        // the document's JSON text
 *   if (rc != MAGCAL_OK) { puts(magcal_strerror(rc)); ... keep the previous coefficients ... }
 *   magcal_output out;
 *   magcal_apply(&c, raw, roll_deg, pitch_deg, &out); // field_nT[3], total_nT, headings
 *
 *   // A document with "current_comp" (thruster-current compensation, issue 16) needs the live
 *   // currents [A], one per c.n_currents channel in the order of c.current_name[]:
 *   int k = magcal_current_index(&c, "current_a");    // -1 if the document has no such channel
 *   magcal_apply_currents(&c, raw, currents, c.n_currents, roll_deg, pitch_deg, &out);
 *
 * Define MAGCAL_APPLY_STATIC as well to make every function static (inline) to that file.
 *
 * What it computes (the same as vehicle/apply.py and calibration/coefficients.py):
 *   with current_comp: raw <- raw - sum_k c_k (I_k - I0_k), c_k = raw_per_A [sensor units/A],
 *             I0_k = nominal_a [A], I_k the live current [A]; magcal_apply() refuses such a
 *             document with MAGCAL_ERR_CURRENTS (the currents are needed)
 *   model "axis-aligned": H = (raw - bias) / scale per axis (eq. 18)     [nT]
 *   model "full":         H = W (raw - bias), W = soft_iron (3x3)        [nT]
 *   psi_mag = atan2(-M2, M1) in [0, 360) with M1 = Hx cθ + Hy sφ sθ + Hz cφ sθ,
 *             M2 = Hy cφ - Hz sφ (eq. 7-8)                               [deg]
 *   psi = psi_mag + A + B sin psi_mag + C cos psi_mag + D sin 2psi_mag + E cos 2psi_mag (eq. 31),
 *         in [0, 360)                                                    [deg]
 *
 * The parser is a small JSON scanner, not a JSON library: it walks the top-level object (any
 * key order, any JSON whitespace), skips the fields it does not need (nested objects, arrays,
 * strings with escapes) and reads model, bias[3], scale[3], soft_iron[3][3], swing_rad.A..E,
 * vehicle_id and version. Rules (as vehicle/apply.py): no "model" means "axis-aligned", any
 * other unknown model is MAGCAL_ERR_MODEL; bias and scale are required, finite, every scale
 * > 0; soft_iron is required for "full" and checked wherever present; absent swing terms are
 * 0; a duplicate key is an error. Plausibility (issue 25, as vehicle/apply.py's check_plausible,
 * MAGCAL_ERR_INVALID): the scale's condition number (max/min) and soft_iron's (sigma_max/sigma_min)
 * at most 100; |bias| at most 100 reference fields in sensor units (reference_field.total_nT, or
 * 70000 nT without one, times the largest scale, or over sigma_min(W) for "full"); every swing
 * term within +-pi. Keys are compared byte for byte (magcal never escapes ASCII
 * letters in keys). Numbers go through strtod: run it in the "C" locale (decimal point '.').
 *
 * It does NOT verify the Ed25519 signature: give it documents from the companion computer's
 * verified cache (vehicle/client.py), or verify the signature first (see vehicle/README.md).
 */
#ifndef MAGCAL_APPLY_H
#define MAGCAL_APPLY_H

#include <stddef.h>

#ifdef MAGCAL_APPLY_STATIC
#define MAGCAL_DEF static inline /* inline: no unused-function warnings */
#else
#define MAGCAL_DEF extern
#endif

#ifdef __cplusplus
extern "C" {
#endif

enum {
    MAGCAL_OK = 0,
    MAGCAL_ERR_SYNTAX = -1,   /* not a JSON object, or malformed JSON where the scanner looked */
    MAGCAL_ERR_MISSING = -2,  /* a required field is absent (bias, scale; soft_iron for "full") */
    MAGCAL_ERR_INVALID = -3,  /* a field has the wrong type, shape or value (non-finite, scale <= 0, ...) */
    MAGCAL_ERR_MODEL = -4,    /* the model is not "axis-aligned" or "full": refuse, never guess */
    MAGCAL_ERR_DUPLICATE = -5,/* a key appears twice */
    MAGCAL_ERR_ARG = -6,      /* a NULL pointer argument */
    MAGCAL_ERR_CURRENTS = -7  /* the document compensates currents: call magcal_apply_currents with all of them */
};

enum { MAGCAL_MODEL_AXIS_ALIGNED = 1, MAGCAL_MODEL_FULL = 2 };

#define MAGCAL_VEHICLE_ID_MAX 64
#define MAGCAL_MAX_CURRENTS 8
#define MAGCAL_CURRENT_NAME_MAX 63

typedef struct {
    int model;                    /* MAGCAL_MODEL_* */
    double bias[3];               /* [sensor units] */
    double scale[3];              /* [sensor units per nT] */
    double soft_iron[3][3];       /* W [nT per sensor unit]; identity unless has_soft_iron */
    int has_soft_iron;
    double swing_rad[5];          /* A, B, C, D, E [rad] */
    char vehicle_id[MAGCAL_VEHICLE_ID_MAX + 1]; /* "" if absent */
    long version;                 /* 0 if absent */
    int n_currents;               /* channels of "current_comp", 0 if absent */
    char current_name[MAGCAL_MAX_CURRENTS][MAGCAL_CURRENT_NAME_MAX + 1]; /* e.g. "current_a" */
    double current_raw_per_A[MAGCAL_MAX_CURRENTS][3]; /* c_k [sensor units per A] */
    double current_nominal_a[MAGCAL_MAX_CURRENTS];    /* I0_k [A] */
} magcal_coeffs;

typedef struct {
    double field_nT[3];           /* calibrated body-frame field [nT] */
    double total_nT;              /* |H| [nT] */
    double heading_mag_deg;       /* tilt-compensated magnetic heading, [0, 360) [deg] */
    double heading_deg;           /* swing-corrected true heading, [0, 360) [deg] */
} magcal_output;

/* Parse the document text (len bytes, need not be NUL-terminated) into *out.
 * Returns MAGCAL_OK or a MAGCAL_ERR_* code; *out is written only on success. */
MAGCAL_DEF int magcal_parse(const char *json, size_t len, magcal_coeffs *out);

/* Apply the coefficients to one raw reading [sensor units] at roll, pitch [deg]. */
MAGCAL_DEF int magcal_apply(const magcal_coeffs *c, const double raw[3], double roll_deg, double pitch_deg,
                            magcal_output *out);

/* The same with the live currents [A]: currents[k] belongs to c->current_name[k], n_currents must equal
 * c->n_currents (MAGCAL_ERR_CURRENTS otherwise; a non-finite current is MAGCAL_ERR_INVALID). */
MAGCAL_DEF int magcal_apply_currents(const magcal_coeffs *c, const double raw[3], const double *currents,
                                     int n_currents, double roll_deg, double pitch_deg, magcal_output *out);

/* Index of a current channel in c->current_name[], or -1. */
MAGCAL_DEF int magcal_current_index(const magcal_coeffs *c, const char *name);

/* A constant English message for a return code. */
MAGCAL_DEF const char *magcal_strerror(int code);

#ifdef __cplusplus
}
#endif
#endif /* MAGCAL_APPLY_H */

#ifdef MAGCAL_APPLY_IMPLEMENTATION
#ifndef MAGCAL_APPLY_IMPLEMENTED
#define MAGCAL_APPLY_IMPLEMENTED

#include <math.h>
#include <stdlib.h>
#include <string.h>

#define MAGCAL_PI_ 3.14159265358979323846
#define MAGCAL_MAX_DEPTH_ 64

typedef struct {
    const char *p;
    const char *end;
} magcal_scan_;

static void magcal_ws_(magcal_scan_ *s)
{
    while (s->p < s->end && (*s->p == ' ' || *s->p == '\t' || *s->p == '\n' || *s->p == '\r'))
        s->p++;
}

static int magcal_peek_(magcal_scan_ *s)
{
    magcal_ws_(s);
    return s->p < s->end ? (unsigned char)*s->p : -1;
}

static int magcal_expect_(magcal_scan_ *s, char c)
{
    if (magcal_peek_(s) != (unsigned char)c)
        return MAGCAL_ERR_SYNTAX;
    s->p++;
    return MAGCAL_OK;
}

/* A string at s->p (after whitespace): *start and *n give its raw bytes between the quotes. */
static int magcal_string_(magcal_scan_ *s, const char **start, size_t *n)
{
    if (magcal_peek_(s) != '"')
        return MAGCAL_ERR_SYNTAX;
    s->p++;
    *start = s->p;
    while (s->p < s->end && *s->p != '"') {
        if ((unsigned char)*s->p < 0x20)
            return MAGCAL_ERR_SYNTAX;
        if (*s->p == '\\') {
            s->p++;
            if (s->p >= s->end)
                return MAGCAL_ERR_SYNTAX;
        }
        s->p++;
    }
    if (s->p >= s->end)
        return MAGCAL_ERR_SYNTAX;
    *n = (size_t)(s->p - *start);
    s->p++;
    return MAGCAL_OK;
}

/* A JSON number (strict grammar: no inf, nan, hex or leading '+'), finite. */
static int magcal_number_(magcal_scan_ *s, double *value)
{
    char buf[64];
    const char *q, *start;
    size_t n;
    char *endp;
    magcal_ws_(s);
    q = start = s->p;
    if (q < s->end && *q == '-') q++;
    if (q >= s->end) return MAGCAL_ERR_SYNTAX;
    if (*q == '0') {
        q++;
    } else if (*q >= '1' && *q <= '9') {
        while (q < s->end && *q >= '0' && *q <= '9') q++;
    } else {
        return *q == '"' || *q == '[' || *q == '{' || *q == 't' || *q == 'f' || *q == 'n'
               ? MAGCAL_ERR_INVALID : MAGCAL_ERR_SYNTAX;
    }
    if (q < s->end && *q == '.') {
        q++;
        if (q >= s->end || *q < '0' || *q > '9') return MAGCAL_ERR_SYNTAX;
        while (q < s->end && *q >= '0' && *q <= '9') q++;
    }
    if (q < s->end && (*q == 'e' || *q == 'E')) {
        q++;
        if (q < s->end && (*q == '+' || *q == '-')) q++;
        if (q >= s->end || *q < '0' || *q > '9') return MAGCAL_ERR_SYNTAX;
        while (q < s->end && *q >= '0' && *q <= '9') q++;
    }
    n = (size_t)(q - start);
    if (n >= sizeof buf) return MAGCAL_ERR_INVALID;
    memcpy(buf, start, n);
    buf[n] = '\0';
    *value = strtod(buf, &endp);
    if (endp != buf + n || !isfinite(*value)) return MAGCAL_ERR_INVALID;
    s->p = q;
    return MAGCAL_OK;
}

static int magcal_literal_(magcal_scan_ *s, const char *word)
{
    size_t n = strlen(word);
    if ((size_t)(s->end - s->p) < n || memcmp(s->p, word, n) != 0)
        return MAGCAL_ERR_SYNTAX;
    s->p += n;
    return MAGCAL_OK;
}

/* Skip any JSON value (bounded nesting, no recursion). */
static int magcal_skip_(magcal_scan_ *s)
{
    char stack[MAGCAL_MAX_DEPTH_];
    int depth = 0, c, rc;
    const char *str;
    size_t n;
    double x;
    for (;;) {
        c = magcal_peek_(s);
        if (c == '{' || c == '[') {
            if (depth >= MAGCAL_MAX_DEPTH_) return MAGCAL_ERR_SYNTAX;
            stack[depth++] = (char)(c == '{' ? '}' : ']');
            s->p++;
            if (magcal_peek_(s) == stack[depth - 1]) {
                s->p++;
                depth--;
                goto after_value;
            }
            if (c == '{') {
                if ((rc = magcal_string_(s, &str, &n)) != MAGCAL_OK) return rc;
                if ((rc = magcal_expect_(s, ':')) != MAGCAL_OK) return rc;
            }
            continue;
        }
        if (c == '"') {
            if ((rc = magcal_string_(s, &str, &n)) != MAGCAL_OK) return rc;
        } else if (c == 't') {
            if ((rc = magcal_literal_(s, "true")) != MAGCAL_OK) return rc;
        } else if (c == 'f') {
            if ((rc = magcal_literal_(s, "false")) != MAGCAL_OK) return rc;
        } else if (c == 'n') {
            if ((rc = magcal_literal_(s, "null")) != MAGCAL_OK) return rc;
        } else {
            if ((rc = magcal_number_(s, &x)) != MAGCAL_OK) return MAGCAL_ERR_SYNTAX;
        }
    after_value:
        for (;;) {
            if (depth == 0) return MAGCAL_OK;
            c = magcal_peek_(s);
            if (c == ',') {
                s->p++;
                if (stack[depth - 1] == '}') {
                    if ((rc = magcal_string_(s, &str, &n)) != MAGCAL_OK) return rc;
                    if ((rc = magcal_expect_(s, ':')) != MAGCAL_OK) return rc;
                }
                break;
            }
            if (c != stack[depth - 1]) return MAGCAL_ERR_SYNTAX;
            s->p++;
            depth--;
        }
    }
}

static int magcal_key_is_(const char *key, size_t n, const char *name)
{
    return strlen(name) == n && memcmp(key, name, n) == 0;
}

/* An array of exactly n numbers. */
static int magcal_array_(magcal_scan_ *s, double *v, int n)
{
    int i, rc;
    if (magcal_peek_(s) != '[') return MAGCAL_ERR_INVALID;
    s->p++;
    for (i = 0; i < n; i++) {
        if (i > 0 && (rc = magcal_expect_(s, ',')) != MAGCAL_OK)
            return magcal_peek_(s) == ']' ? MAGCAL_ERR_INVALID : rc;
        if (i == 0 && magcal_peek_(s) == ']') return MAGCAL_ERR_INVALID;
        if ((rc = magcal_number_(s, &v[i])) != MAGCAL_OK) return rc;
    }
    if (magcal_peek_(s) == ',') return MAGCAL_ERR_INVALID; /* too many values */
    return magcal_expect_(s, ']');
}

static int magcal_matrix_(magcal_scan_ *s, double m[3][3])
{
    int i, rc;
    if (magcal_peek_(s) != '[') return MAGCAL_ERR_INVALID;
    s->p++;
    for (i = 0; i < 3; i++) {
        if (i > 0 && (rc = magcal_expect_(s, ',')) != MAGCAL_OK)
            return magcal_peek_(s) == ']' ? MAGCAL_ERR_INVALID : rc;
        if ((rc = magcal_array_(s, m[i], 3)) != MAGCAL_OK) return rc;
    }
    if (magcal_peek_(s) == ',') return MAGCAL_ERR_INVALID;
    return magcal_expect_(s, ']');
}

static int magcal_swing_(magcal_scan_ *s, double terms[5])
{
    static const char names[] = "ABCDE";
    unsigned seen = 0;
    int rc, i, c;
    const char *key;
    size_t n;
    if (magcal_peek_(s) != '{') return MAGCAL_ERR_INVALID;
    s->p++;
    if (magcal_peek_(s) == '}') { s->p++; return MAGCAL_OK; }
    for (;;) {
        if ((rc = magcal_string_(s, &key, &n)) != MAGCAL_OK) return rc;
        if ((rc = magcal_expect_(s, ':')) != MAGCAL_OK) return rc;
        for (i = 0; i < 5; i++)
            if (n == 1 && key[0] == names[i]) break;
        if (i < 5) {
            if (seen & (1u << i)) return MAGCAL_ERR_DUPLICATE;
            seen |= 1u << i;
            if ((rc = magcal_number_(s, &terms[i])) != MAGCAL_OK) return rc;
        } else if ((rc = magcal_skip_(s)) != MAGCAL_OK) {
            return rc;
        }
        c = magcal_peek_(s);
        s->p++;
        if (c == '}') return MAGCAL_OK;
        if (c != ',') return MAGCAL_ERR_SYNTAX;
    }
}

/* "reference_field": {..., "total_nT": number, ...}: its total_nT when a finite number > 0, else 0
 * (anything else is as absent: the plausibility check then uses 70000 nT). */
static int magcal_reference_(magcal_scan_ *s, double *total_nT)
{
    int rc, c;
    const char *key;
    size_t n;
    double x;
    *total_nT = 0.0;
    if (magcal_peek_(s) != '{') return magcal_skip_(s);
    s->p++;
    if (magcal_peek_(s) == '}') { s->p++; return MAGCAL_OK; }
    for (;;) {
        if ((rc = magcal_string_(s, &key, &n)) != MAGCAL_OK) return rc;
        if ((rc = magcal_expect_(s, ':')) != MAGCAL_OK) return rc;
        c = magcal_peek_(s);
        if (magcal_key_is_(key, n, "total_nT") && (c == '-' || (c >= '0' && c <= '9'))) {
            if ((rc = magcal_number_(s, &x)) != MAGCAL_OK) return rc;
            *total_nT = isfinite(x) && x > 0.0 ? x : 0.0;
        } else if ((rc = magcal_skip_(s)) != MAGCAL_OK) {
            return rc;
        }
        c = magcal_peek_(s);
        s->p++;
        if (c == '}') return MAGCAL_OK;
        if (c != ',') return MAGCAL_ERR_SYNTAX;
    }
}

/* (sigma_max, sigma_min) of a 3x3 matrix: square roots of the extreme eigenvalues of M^T M by
 * Smith's trigonometric closed form (Comm. ACM 4(4), 1961), the matrix scaled to 1 first so a
 * 1e308 entry cannot overflow (the same lines as vehicle/apply.py's). */
static void magcal_singular_range_(const double m[3][3], double *largest, double *smallest)
{
    double size = 0.0, a[3][3], b[3][3], w[3][3], p1, q, p2, p, det_b, r, phi, l1, l3;
    int i, j, k;
    for (i = 0; i < 3; i++)
        for (j = 0; j < 3; j++)
            if (fabs(m[i][j]) > size) size = fabs(m[i][j]);
    *largest = *smallest = 0.0;
    if (size == 0.0) return;
    for (i = 0; i < 3; i++)
        for (j = 0; j < 3; j++) w[i][j] = m[i][j] / size;
    for (i = 0; i < 3; i++)
        for (j = 0; j < 3; j++) {
            a[i][j] = 0.0;
            for (k = 0; k < 3; k++) a[i][j] += w[k][i] * w[k][j];
        }
    p1 = a[0][1] * a[0][1] + a[0][2] * a[0][2] + a[1][2] * a[1][2];
    q = (a[0][0] + a[1][1] + a[2][2]) / 3.0;
    p2 = (a[0][0] - q) * (a[0][0] - q) + (a[1][1] - q) * (a[1][1] - q) + (a[2][2] - q) * (a[2][2] - q) + 2.0 * p1;
    if (p2 == 0.0) {
        l1 = l3 = q;
    } else {
        p = sqrt(p2 / 6.0);
        for (i = 0; i < 3; i++)
            for (j = 0; j < 3; j++) b[i][j] = (a[i][j] - (i == j ? q : 0.0)) / p;
        det_b = b[0][0] * (b[1][1] * b[2][2] - b[1][2] * b[2][1]) - b[0][1] * (b[1][0] * b[2][2] - b[1][2] * b[2][0])
                + b[0][2] * (b[1][0] * b[2][1] - b[1][1] * b[2][0]);
        r = det_b / 2.0;
        if (r < -1.0) r = -1.0; /* rounding can put |det/2| past 1 */
        if (r > 1.0) r = 1.0;
        phi = acos(r) / 3.0;
        l1 = q + 2.0 * p * cos(phi);
        l3 = q + 2.0 * p * cos(phi + 2.0 * MAGCAL_PI_ / 3.0);
    }
    *largest = size * sqrt(l1 > 0.0 ? l1 : 0.0);
    *smallest = size * sqrt(l3 > 0.0 ? l3 : 0.0);
}

/* Coefficients no sensor can have (issue 25): MAGCAL_ERR_INVALID, else MAGCAL_OK. */
static int magcal_plausible_(const magcal_coeffs *c, double total_nT)
{
    double smax = c->scale[0], smin = c->scale[0], field_units, largest, smallest, limit, length;
    int i;
    for (i = 1; i < 3; i++) {
        if (c->scale[i] > smax) smax = c->scale[i];
        if (c->scale[i] < smin) smin = c->scale[i];
    }
    if (smax > 100.0 * smin) return MAGCAL_ERR_INVALID;
    field_units = smax;
    if (c->has_soft_iron) {
        magcal_singular_range_(c->soft_iron, &largest, &smallest);
        if (!(smallest > 0.0) || largest > 100.0 * smallest) return MAGCAL_ERR_INVALID;
        if (c->model == MAGCAL_MODEL_FULL) field_units = 1.0 / smallest;
    }
    limit = 100.0 * (total_nT > 0.0 ? total_nT : 70000.0) * field_units;
    length = hypot(hypot(c->bias[0], c->bias[1]), c->bias[2]);
    if (length > limit) return MAGCAL_ERR_INVALID;
    for (i = 0; i < 5; i++)
        if (fabs(c->swing_rad[i]) > MAGCAL_PI_) return MAGCAL_ERR_INVALID;
    return MAGCAL_OK;
}

/* "current_comp": {"<name>": {"raw_per_A": [3 numbers], "nominal_a": number}, ...}; null is as absent. */
static int magcal_currents_(magcal_scan_ *s, magcal_coeffs *c)
{
    int rc, ch, k, seen;
    const char *key, *name;
    size_t n, name_len;
    if (magcal_peek_(s) == 'n') return magcal_literal_(s, "null");
    if (magcal_peek_(s) != '{') return MAGCAL_ERR_INVALID;
    s->p++;
    if (magcal_peek_(s) == '}') { s->p++; return MAGCAL_OK; }
    for (;;) {
        if ((rc = magcal_string_(s, &name, &name_len)) != MAGCAL_OK) return rc;
        if ((rc = magcal_expect_(s, ':')) != MAGCAL_OK) return rc;
        if (name_len == 0 || name_len > MAGCAL_CURRENT_NAME_MAX || memchr(name, '\\', name_len) != NULL)
            return MAGCAL_ERR_INVALID;
        if (c->n_currents >= MAGCAL_MAX_CURRENTS) return MAGCAL_ERR_INVALID;
        for (k = 0; k < c->n_currents; k++)
            if (magcal_key_is_(name, name_len, c->current_name[k])) return MAGCAL_ERR_DUPLICATE;
        k = c->n_currents++;
        memcpy(c->current_name[k], name, name_len);
        c->current_name[k][name_len] = '\0';
        c->current_nominal_a[k] = 0.0;
        if (magcal_peek_(s) != '{') return MAGCAL_ERR_INVALID;
        s->p++;
        seen = 0;
        if (magcal_peek_(s) != '}') {
            for (;;) {
                if ((rc = magcal_string_(s, &key, &n)) != MAGCAL_OK) return rc;
                if ((rc = magcal_expect_(s, ':')) != MAGCAL_OK) return rc;
                if (magcal_key_is_(key, n, "raw_per_A")) {
                    if (seen & 1) return MAGCAL_ERR_DUPLICATE;
                    seen |= 1;
                    rc = magcal_array_(s, c->current_raw_per_A[k], 3);
                } else if (magcal_key_is_(key, n, "nominal_a")) {
                    if (seen & 2) return MAGCAL_ERR_DUPLICATE;
                    seen |= 2;
                    rc = magcal_number_(s, &c->current_nominal_a[k]);
                    if (rc != MAGCAL_OK) rc = MAGCAL_ERR_INVALID;
                } else {
                    rc = magcal_skip_(s);
                }
                if (rc != MAGCAL_OK) return rc;
                ch = magcal_peek_(s);
                s->p++;
                if (ch == '}') break;
                if (ch != ',') return MAGCAL_ERR_SYNTAX;
            }
        } else {
            s->p++;
        }
        if (!(seen & 1)) return MAGCAL_ERR_INVALID;
        ch = magcal_peek_(s);
        s->p++;
        if (ch == '}') return MAGCAL_OK;
        if (ch != ',') return MAGCAL_ERR_SYNTAX;
    }
}

MAGCAL_DEF int magcal_parse(const char *json, size_t len, magcal_coeffs *out)
{
    enum { F_MODEL = 1, F_BIAS = 2, F_SCALE = 4, F_SOFT = 8, F_SWING = 16, F_ID = 32, F_VERSION = 64,
           F_CURRENTS = 128, F_REFERENCE = 256 };
    double total_nT = 0.0;
    magcal_scan_ s;
    magcal_coeffs c;
    unsigned seen = 0, bit;
    int rc, i, j, ch;
    const char *key, *str;
    size_t n, slen;
    double x;

    if (json == NULL || out == NULL) return MAGCAL_ERR_ARG;
    memset(&c, 0, sizeof c);
    c.model = MAGCAL_MODEL_AXIS_ALIGNED;
    for (i = 0; i < 3; i++) c.soft_iron[i][i] = 1.0;
    s.p = json;
    s.end = json + len;
    if ((rc = magcal_expect_(&s, '{')) != MAGCAL_OK) return rc;
    if (magcal_peek_(&s) == '}') {
        s.p++;
    } else {
        for (;;) {
            if ((rc = magcal_string_(&s, &key, &n)) != MAGCAL_OK) return rc;
            if ((rc = magcal_expect_(&s, ':')) != MAGCAL_OK) return rc;
            bit = magcal_key_is_(key, n, "model") ? F_MODEL : magcal_key_is_(key, n, "bias") ? F_BIAS
                : magcal_key_is_(key, n, "scale") ? F_SCALE : magcal_key_is_(key, n, "soft_iron") ? F_SOFT
                : magcal_key_is_(key, n, "swing_rad") ? F_SWING : magcal_key_is_(key, n, "vehicle_id") ? F_ID
                : magcal_key_is_(key, n, "version") ? F_VERSION
                : magcal_key_is_(key, n, "current_comp") ? F_CURRENTS
                : magcal_key_is_(key, n, "reference_field") ? F_REFERENCE : 0u;
            if (bit & seen) return MAGCAL_ERR_DUPLICATE;
            seen |= bit;
            switch (bit) {
            case F_MODEL:
                if (magcal_peek_(&s) != '"') return MAGCAL_ERR_INVALID;
                if ((rc = magcal_string_(&s, &str, &slen)) != MAGCAL_OK) return rc;
                if (magcal_key_is_(str, slen, "axis-aligned")) c.model = MAGCAL_MODEL_AXIS_ALIGNED;
                else if (magcal_key_is_(str, slen, "full")) c.model = MAGCAL_MODEL_FULL;
                else c.model = 0; /* refused once the whole object has been scanned */
                break;
            case F_BIAS: rc = magcal_array_(&s, c.bias, 3); break;
            case F_SCALE: rc = magcal_array_(&s, c.scale, 3); break;
            case F_SOFT:
                if (magcal_peek_(&s) == 'n') {      /* "soft_iron": null is as absent */
                    rc = magcal_literal_(&s, "null");
                    seen &= ~(unsigned)F_SOFT;
                } else {
                    rc = magcal_matrix_(&s, c.soft_iron);
                }
                break;
            case F_SWING: rc = magcal_swing_(&s, c.swing_rad); break;
            case F_CURRENTS: rc = magcal_currents_(&s, &c); break;
            case F_REFERENCE: rc = magcal_reference_(&s, &total_nT); break;
            case F_ID:
                if (magcal_peek_(&s) != '"') return MAGCAL_ERR_INVALID;
                if ((rc = magcal_string_(&s, &str, &slen)) != MAGCAL_OK) return rc;
                if (slen > MAGCAL_VEHICLE_ID_MAX || memchr(str, '\\', slen) != NULL) return MAGCAL_ERR_INVALID;
                memcpy(c.vehicle_id, str, slen);
                c.vehicle_id[slen] = '\0';
                break;
            case F_VERSION:
                if ((rc = magcal_number_(&s, &x)) != MAGCAL_OK) return rc;
                if (x < 1.0 || x > 2147483647.0 || x != floor(x)) return MAGCAL_ERR_INVALID;
                c.version = (long)x;
                break;
            default: rc = magcal_skip_(&s); break;
            }
            if (rc != MAGCAL_OK) return rc;
            ch = magcal_peek_(&s);
            s.p++;
            if (ch == '}') break;
            if (ch != ',') return MAGCAL_ERR_SYNTAX;
        }
    }
    if (magcal_peek_(&s) != -1) return MAGCAL_ERR_SYNTAX; /* trailing bytes */
    if (c.model == 0) return MAGCAL_ERR_MODEL;
    if (!(seen & F_BIAS) || !(seen & F_SCALE)) return MAGCAL_ERR_MISSING;
    if (c.model == MAGCAL_MODEL_FULL && !(seen & F_SOFT)) return MAGCAL_ERR_MISSING;
    for (i = 0; i < 3; i++)
        if (!(c.scale[i] > 0.0)) return MAGCAL_ERR_INVALID;
    c.has_soft_iron = (seen & F_SOFT) != 0;
    if ((rc = magcal_plausible_(&c, total_nT)) != MAGCAL_OK) return rc;
    (void)j;
    *out = c;
    return MAGCAL_OK;
}

static double magcal_wrap_2pi_(double a)
{
    const double two_pi = 2.0 * MAGCAL_PI_;
    a = fmod(a, two_pi);
    if (a < 0.0) a += two_pi;
    if (a >= two_pi) a -= two_pi; /* a tiny negative a + 2π rounds to 2π */
    return a;
}

MAGCAL_DEF int magcal_current_index(const magcal_coeffs *c, const char *name)
{
    int k;
    if (c == NULL || name == NULL) return -1;
    for (k = 0; k < c->n_currents; k++)
        if (strcmp(c->current_name[k], name) == 0) return k;
    return -1;
}

MAGCAL_DEF int magcal_apply(const magcal_coeffs *c, const double raw[3], double roll_deg, double pitch_deg,
                            magcal_output *out)
{
    if (c == NULL || raw == NULL || out == NULL) return MAGCAL_ERR_ARG;
    if (c->n_currents != 0) return MAGCAL_ERR_CURRENTS;
    return magcal_apply_currents(c, raw, NULL, 0, roll_deg, pitch_deg, out);
}

MAGCAL_DEF int magcal_apply_currents(const magcal_coeffs *c, const double raw[3], const double *currents,
                                     int n_currents, double roll_deg, double pitch_deg, magcal_output *out)
{
    double d[3], h[3], r[3], phi, theta, cph, sph, cth, sth, m1, m2, psi_mag, psi, deg, di;
    const double *w;
    int i, k;
    if (c == NULL || raw == NULL || out == NULL || (n_currents > 0 && currents == NULL)) return MAGCAL_ERR_ARG;
    if (c->model != MAGCAL_MODEL_AXIS_ALIGNED && c->model != MAGCAL_MODEL_FULL) return MAGCAL_ERR_MODEL;
    if (n_currents != c->n_currents) return MAGCAL_ERR_CURRENTS;
    for (i = 0; i < 3; i++) r[i] = raw[i];
    for (k = 0; k < c->n_currents; k++) {
        if (!isfinite(currents[k])) return MAGCAL_ERR_INVALID;
        di = currents[k] - c->current_nominal_a[k];
        for (i = 0; i < 3; i++) r[i] -= c->current_raw_per_A[k][i] * di; /* thruster-current compensation */
    }
    for (i = 0; i < 3; i++) d[i] = r[i] - c->bias[i];
    if (c->model == MAGCAL_MODEL_FULL) {
        for (i = 0; i < 3; i++) {
            w = c->soft_iron[i];
            h[i] = w[0] * d[0] + w[1] * d[1] + w[2] * d[2];
        }
    } else {
        for (i = 0; i < 3; i++) h[i] = d[i] / c->scale[i]; /* (eq. 18) */
    }
    deg = MAGCAL_PI_ / 180.0;
    phi = roll_deg * deg;
    theta = pitch_deg * deg;
    cph = cos(phi); sph = sin(phi); cth = cos(theta); sth = sin(theta);
    m2 = cph * h[1] - sph * h[2];                       /* (eq. 8, M2) */
    m1 = cth * h[0] + sth * (sph * h[1] + cph * h[2]);  /* (eq. 7, M1) */
    psi_mag = magcal_wrap_2pi_(atan2(-m2, m1));         /* (eq. 8) */
    psi = magcal_wrap_2pi_(psi_mag + c->swing_rad[0] + c->swing_rad[1] * sin(psi_mag)
                           + c->swing_rad[2] * cos(psi_mag) + c->swing_rad[3] * sin(2.0 * psi_mag)
                           + c->swing_rad[4] * cos(2.0 * psi_mag)); /* (eq. 31) */
    for (i = 0; i < 3; i++) out->field_nT[i] = h[i];
    out->total_nT = sqrt(h[0] * h[0] + h[1] * h[1] + h[2] * h[2]);
    out->heading_mag_deg = psi_mag / deg;
    out->heading_deg = psi / deg;
    if (out->heading_mag_deg >= 360.0) out->heading_mag_deg = 0.0;
    if (out->heading_deg >= 360.0) out->heading_deg = 0.0;
    return MAGCAL_OK;
}

MAGCAL_DEF const char *magcal_strerror(int code)
{
    switch (code) {
    case MAGCAL_OK: return "ok";
    case MAGCAL_ERR_SYNTAX: return "the document is not a well-formed JSON object";
    case MAGCAL_ERR_MISSING: return "a required field is missing (bias, scale; soft_iron for model full)";
    case MAGCAL_ERR_INVALID: return "a field has the wrong type, shape or value";
    case MAGCAL_ERR_MODEL: return "unknown model: refusing to apply it";
    case MAGCAL_ERR_DUPLICATE: return "a key appears twice in the document";
    case MAGCAL_ERR_ARG: return "a NULL argument";
    case MAGCAL_ERR_CURRENTS: return "the document compensates thruster currents: give every channel's current "
                                     "(magcal_apply_currents)";
    default: return "unknown magcal error code";
    }
}

#endif /* MAGCAL_APPLY_IMPLEMENTED */
#endif /* MAGCAL_APPLY_IMPLEMENTATION */
