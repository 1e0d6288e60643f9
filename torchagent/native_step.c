/* The rollout step of torchagent/rollout.py in plain C, one agent at a time (MODEL.md sections 2-4).
 *
 * Built by torchagent/native.py with the system C compiler, once per REAL (float or double), and
 * called through ctypes (which releases the GIL, so several Python threads can each step a part of
 * the batch). The torch step is the reference: this mirrors rollout.derivative, water.py's
 * element forces and the integrators of integrators.py (tests/test_native.py), with one
 * difference in how it is computed: every agent runs all its steps while its element data
 * (a few kB) stays in the L1 cache, where torch writes every intermediate plane of the whole
 * batch to memory and reads it back.
 *
 * Per agent b the state is y = [x(3), q(4), P(3), L(3)] (13 numbers), body to world; the geometry
 * at a node is 10 planes of E values: centres (3), vector areas s n (3), area s (1), deformation
 * velocities xdot (3), body frame, relative to the rest centre of mass.
 */
#include <tgmath.h> /* sqrt, floor, fabs of the type given: float stays float */
#include <stddef.h>
#include <stdlib.h>
#include <string.h>

#ifndef REAL
#define REAL double
#endif
typedef REAL real;

/* The constants the torch step holds, passed by native.py as -D flags (their one source is
 * torchagent/water.py and native.py's INTEGRATORS), so the two steps cannot drift apart. */
#if !defined(TA_TINY) || !defined(TA_LIFT_CUTOFF) || !defined(TA_EULER) || !defined(TA_HEUN) || !defined(TA_RK4)
#error "built by torchagent/native.py, which defines TA_TINY, TA_LIFT_CUTOFF, TA_EULER, TA_HEUN and TA_RK4"
#endif
#if !defined(TA_NUMBERS) || !defined(TA_SHEAR) || !defined(TA_VORTEX) || !defined(TA_JET) || !defined(TA_GRID)
#error "built by torchagent/native.py, which defines the field's TA_NUMBERS and part codes"
#endif
#define TINY ((real)TA_TINY)               /* water.TINY: 1 / (s + TINY) */
#define LIFT_CUTOFF ((real)TA_LIFT_CUTOFF) /* water.LIFT_CUTOFF: lift dropped below |v_t| / |v| */

/* ta_steps' one argument: native.py's Args, field for field (native.py checks the size). Sizes,
 * the model's arrays (every pointer to real numbers of type real) and the batch's buffers. */
typedef struct {
    int U, integrator, D;           /* steps, integrator (TA_EULER, TA_HEUN, TA_RK4), nodes a step */
    int E, K2, R, facing_only;      /* elements, modal coefficients, table rows, facing_only */
    double dt, mass, half_rho, step; /* step, mass, rho / 2, the tables' grid step (radians) */
    const real *Iinv, *rest, *table; /* I0^-1 [9]; the geometry's rest [g_blocks * W]; [R, 4] */
    int g_blocks;                   /* the geometry's basis [K2, 9E] by blocks (Basis) */
    const int *g_start, *g_mode;
    const real *g_data;
    int c_blocks;                   /* the centres' basis [K2, 3E] by blocks */
    const int *c_start, *c_mode;
    const real *c_data;
    const real *g0, *z, *zdot, *v0, *y0, *scale; /* the batch in (see ta_steps) */
    int scale_cols;                               /* scale [B, scale_cols]: 1, or 2 with the lift's factor */
    real *states, *g_end;                         /* and out */
    int P;                          /* the field's parts that vary in space (0: none; field.Field.packed) */
    const int *part_info;           /* [P, 2]: the part's code (TA_SHEAR ...), its grid's first number */
    const real *part_numbers;       /* [P, TA_NUMBERS]: flowconfig.LAYOUT's numbers */
    const real *grid_data;          /* the grids' velocities [nx, ny, nz, 3], one after another */
    const real *strokes;            /* [B / repeats, K, 2] (a, b): z and zdot made here (NULL: given in z, zdot) */
    int repeats;                    /* agents a stroke row serves */
    double duration;                /* the cycle's length in seconds (the call is the whole cycle) */
    int v0_shared;                  /* 1: v0 is one row [1, U*D+1, 3 + P] that every agent reads */
} Args;

/* A basis [K2, N] (modes by outputs) kept by blocks of W = 2 vectors of outputs: for block j the
 * modes that move any of its outputs, mode[start[j]] ... mode[start[j+1] - 1], and their rows of
 * the block, data [., W]. A group swings only some patches, so most blocks are moved by few
 * modes (a quarter of the paper agent's basis is not zero). Built by native.py. */
typedef struct {
    int N, blocks;
    const int *start, *mode;
    const real *data;
} Basis;

/* The vector width in bytes: what the compiler targets (its predefined macros: 64 with AVX-512,
 * 32 with AVX or AVX2, 16 with SSE or NEON), unless native.py passes -DTA_VEC_BYTES=16|32|64 (its
 * TORCHAGENT_VEC_BYTES, for tests and benchmarks). GCC's and Clang's vector extension lowers any
 * width to what the CPU has, so every width runs everywhere; one wider than the registers is split
 * and spilled (a 64-byte vector on AVX2 ran 3.7x slower than a 32-byte one). */
#ifndef TA_VEC_BYTES
#if defined(__AVX512F__)
#define TA_VEC_BYTES 64
#elif defined(__AVX__)
#define TA_VEC_BYTES 32
#else
#define TA_VEC_BYTES 16
#endif
#endif
#if TA_VEC_BYTES != 16 && TA_VEC_BYTES != 32 && TA_VEC_BYTES != 64
#error "TA_VEC_BYTES must be 16, 32 or 64"
#endif

typedef real vec __attribute__((vector_size(TA_VEC_BYTES), aligned(sizeof(real)))); /* unaligned loads and stores */
#define VL ((int)(TA_VEC_BYTES / sizeof(real)))
#define W (2 * VL)
#define TA_PAIRS 4 /* the tables' rows held in registers: at most TA_PAIRS * 2 VL (table_rows) */
#if defined(__GNUC__) && !defined(__clang__)
#define TA_SHUFFLE 1 /* GCC's two-vector shuffle by variable lanes (Clang's takes constant lanes only) */
#else
#define TA_SHUFFLE 0
#endif

typedef struct {
    const Args *a;                  /* the call's argument: a water parameter is read there, as a->name */
    int E, R, facing_only;
    real mass, half_rho, step, inv_step;
    real scale;                     /* this agent's factor on all water forces (1: none) */
    real lift;                      /* and on its lift alone (1: none) */
    real Iinv[9];                   /* I0^-1, row major */
    const real *rest;               /* [blocks * W] of the geometry's basis: 9E, zeros after */
    Basis basis;                    /* [K2, 9E]: centres and the two quad diagonals */
    Basis cbasis;                   /* [K2, 3E]: the centres alone, for the deformation velocities */
    const real *table;              /* [R, 4]: cd0, cd_slope, cl0, cl_slope */
    real *scratch;                  /* [6E]: world positions and the field's velocities there */
    real *flow;                     /* [8 Ep]: the element loop's planes (ELEMENT_FORCES), Ep: E in whole vectors */
    int pairs;                      /* pairs of vectors of the table's columns in cols (0: none, read by index) */
    vec cols[4][2 * TA_PAIRS];      /* the table's columns as vectors (table_columns) */
} Model;

/* out[n] = (add ? add[n] : 0) + sum_k z[k] basis[k, n] for n < N, block by block, the sum held in
 * registers (GCC's and Clang's vector extension). add: blocks * W numbers. */
static void combine(const Basis *b, const real *restrict z, const real *restrict add, real *restrict out)
{
    for (int j = 0; j < b->blocks; j++) {
        const int n0 = j * W;
        vec a0 = add ? *(const vec *)(add + n0) : (vec){0};
        vec a1 = add ? *(const vec *)(add + n0 + VL) : (vec){0};
        for (int i = b->start[j]; i < b->start[j + 1]; i++) {
            const real zk = z[b->mode[i]], *row = b->data + (size_t)i * W;
            a0 += zk * *(const vec *)row;
            a1 += zk * *(const vec *)(row + VL);
        }
        if (n0 + W <= b->N) {
            *(vec *)(out + n0) = a0;
            *(vec *)(out + n0 + VL) = a1;
        } else { /* the last, partial block */
            real tmp[W];
            *(vec *)tmp = a0;
            *(vec *)(tmp + VL) = a1;
            memcpy(out + n0, tmp, (size_t)(b->N - n0) * sizeof(real));
        }
    }
}

/* Plane 10 of a node: 1 / (s + TINY), read by both force passes that use the node. */
static void inverse_areas(int E, real *g)
{
    for (int e = 0; e < E; e++) g[10 * E + e] = 1 / (g[6 * E + e] + TINY);
}

/* The element geometry of modal coefficients z, zdot [K2] (deform.geometry): planes 0-9 as
 * torch's (centres, s n, s, xdot), plane 10 the inverse areas. */
static void geometry(const Model *m, const real *z, const real *zdot, real *restrict g /* [11E] */,
                     real *restrict acc /* [9E] scratch */)
{
    const int E = m->E;
    combine(&m->basis, z, m->rest, acc);
    memcpy(g, acc, 3 * E * sizeof(real)); /* centres */
    const real *d1x = acc + 3 * E, *d1y = acc + 4 * E, *d1z = acc + 5 * E;
    const real *d2x = acc + 6 * E, *d2y = acc + 7 * E, *d2z = acc + 8 * E;
    real *ax = g + 3 * E, *ay = g + 4 * E, *az = g + 5 * E, *s = g + 6 * E;
    for (int e = 0; e < E; e++) {
        real x = (real)0.5 * (d1y[e] * d2z[e] - d1z[e] * d2y[e]);
        real y = (real)0.5 * (d1z[e] * d2x[e] - d1x[e] * d2z[e]);
        real w = (real)0.5 * (d1x[e] * d2y[e] - d1y[e] * d2x[e]);
        ax[e] = x; ay[e] = y; az[e] = w;
        s[e] = sqrt(x * x + y * y + w * w);
    }
    inverse_areas(E, g);
    combine(&m->cbasis, zdot, NULL, g + 7 * E); /* deformation velocities */
}

/* |theta| = atan2(a, c) for a, c >= 0, vectorisable: the octant's angle k pi/8 (k = 0, 1, 2 for
 * num / den in [0, 1]) plus atan of the rest, |t| <= tan(pi/16), by its odd series (to t^21 in
 * double, t^9 in float: the truncation is below half a unit in the last place). t = (r - tan(k pi/8))
 * / (1 + r tan(k pi/8)) with r = num / den, written with one division. Within 4 units in the last
 * place (tests/test_native.py; a review measured 3.5 in float, 3.1 in double over 2e7 inputs),
 * from the rounded constants tan(pi/8), pi/8 and cancellation just above pi/16. */
static inline real abs_atan2(real a, real c)
{
    const int hi = a > c;
    const real num = hi ? c : a, den0 = hi ? a : c;
    const real den = den0 > 0 ? den0 : (real)1; /* no flow: t = 0, theta = 0 as atan2 gives */
    const real T1 = (real)0.41421356237309504880;  /* tan(pi/8) */
    const real L1 = (real)0.19891236737965800691;  /* tan(pi/16) */
    const real L3 = (real)0.66817863791929891999;  /* tan(3 pi/16) */
    const int k2 = num > L3 * den, k1 = num > L1 * den;
    const real ck = k2 ? (real)1 : (k1 ? T1 : (real)0);
    const real base = k2 ? (real)0.78539816339744830962 : (k1 ? (real)0.39269908169872415481 : (real)0);
    const real t = (num - ck * den) / (den + ck * num);
    const real t2 = t * t;
    real p;
    if (sizeof(real) == sizeof(double)) {
        p = (real)(-1.0 / 21);
        p = p * t2 + (real)(1.0 / 19); p = p * t2 - (real)(1.0 / 17); p = p * t2 + (real)(1.0 / 15);
        p = p * t2 - (real)(1.0 / 13); p = p * t2 + (real)(1.0 / 11); p = p * t2 - (real)(1.0 / 9);
        p = p * t2 + (real)(1.0 / 7); p = p * t2 - (real)(1.0 / 5); p = p * t2 + (real)(1.0 / 3);
        p = p * t2 - 1;
    } else {
        p = (real)(1.0 / 9);
        p = p * t2 - (real)(1.0 / 7); p = p * t2 + (real)(1.0 / 5); p = p * t2 - (real)(1.0 / 3);
        p = p * t2 + 1;
        p = -p;
    }
    const real th = base - t * p; /* base + atan(t) */
    return hi ? (real)1.57079632679489661923 - th : th;
}

/* The tables' rows for every element: cd = cd0 + cd_slope dx, cl = cl0 + cl_slope dx at row
 * cell[e] (a whole number held as a real, 0 <= cell < R), dx[e] the angle into the row's cell;
 * written over cell (cd) and dx (cl). With GCC and a table of at most TA_PAIRS * 2 VL rows the
 * rows come from registers (each column is held as vectors, and a two-vector shuffle by the cell's
 * low bits picks a lane, one shuffle per pair of vectors and column: vpermi2ps with AVX-512,
 * vpermps and blends with AVX2), else by indexing the table (four gathers an element, which cost
 * a third of the element loop). With vectors of fewer than 8 numbers (double with AVX2; NEON) the
 * table is indexed: AVX2 has no shuffle of doubles by variable lanes across a register (cycles of
 * a rollout of 320 agents: 14,000-17,000 an agent-step indexed, 22,000 with shuffles).
 * The planes are padded to whole vectors. */
#define TA_IS_float 0
#define TA_IS_double 1
#define TA_CAT2(a, b) a##b
#define TA_CAT(a, b) TA_CAT2(a, b)
#if TA_CAT(TA_IS_, REAL)
typedef long long ireal;
#else
typedef int ireal;
#endif
typedef ireal ivec __attribute__((vector_size(TA_VEC_BYTES))); /* lanes of integers as wide as real's */

/* The table's columns as vectors for table_rows' shuffles, m->pairs pairs of them (0: the table
 * is read by indexing), made once a call. */
static void table_columns(Model *m)
{
    m->pairs = 0;
#if TA_SHUFFLE
    if (VL < 8 || m->R > TA_PAIRS * 2 * VL) return;
    m->pairs = (m->R + 2 * VL - 1) / (2 * VL);
    for (int c = 0; c < 4; c++)
        for (int v = 0; v < 2 * m->pairs; v++)
            for (int l = 0; l < VL; l++) {
                const int r = v * VL + l;
                m->cols[c][v][l] = r < m->R ? m->table[4 * r + c] : (real)0;
            }
#endif
}

static void table_rows(const Model *m, int E, real *restrict cell, real *restrict dx)
{
#if TA_SHUFFLE
    if (m->pairs) {
        const int pairs = m->pairs;
        /* the cell's bits: 2^(mantissa bits) + cell holds cell in its lowest bits */
        const real magic = sizeof(real) == sizeof(double) ? (real)4503599627370496.0 : (real)8388608.0;
        const ivec low = (ivec){0} + (2 * VL - 1);
        for (int j = 0; j < E; j += VL) {
            const vec cv = *(const vec *)(cell + j), d = *(const vec *)(dx + j);
            const ivec bits = (ivec)(cv + magic) & ((ivec){0} + 0xffff), lane = bits & low;
            vec out[4];
            for (int c = 0; c < 4; c++) {
                vec r = __builtin_shuffle(m->cols[c][0], m->cols[c][1], lane);
                for (int p = 1; p < pairs; p++) {
                    const vec t = __builtin_shuffle(m->cols[c][2 * p], m->cols[c][2 * p + 1], lane);
                    const ivec here = bits >= p * 2 * VL;
                    r = (vec)(((ivec)t & here) | ((ivec)r & ~here));
                }
                out[c] = r;
            }
            *(vec *)(cell + j) = out[0] + out[1] * d;
            *(vec *)(dx + j) = out[2] + out[3] * d;
        }
        return;
    }
#endif
    const real *tab = m->table;
#pragma omp simd
    for (int e = 0; e < E; e++) {
        const int i = (int)cell[e];
        const real d = dx[e];
        cell[e] = tab[4 * i] + tab[4 * i + 1] * d;
        dx[e] = tab[4 * i + 2] + tab[4 * i + 3] * d;
    }
}

/* The element loop of eq. (6)-(12): drag plus lift of every element, summed to force and torque
 * (Fx ... Tz), with (WX, WY, WZ) the water relative to the centre of mass at element e, body frame.
 * A macro so that the uniform water (one flow for all) and a field (each element its own) are the
 * same text; the names it reads are declared by ELEMENT_DATA. In three loops over the elements
 * (the flow and its angle, the tables' rows, the forces), whose results wait in the flow planes
 * (L1): one loop of it all ran at a fifth of the CPU's rate, each element a chain of two square
 * roots, two divisions and four gathers too long for the next elements to overlap it. */
#define ELEMENT_FORCES(WX, WY, WZ) \
_Pragma("omp simd")                                                                                                       \
    for (int e = 0; e < E; e++) {                                                                                         \
        const real ux = (WX) - vx[e] - (oy * cz[e] - oz * cy[e]); /* eq. (6) */                                           \
        const real uy = (WY) - vy[e] - (oz * cx[e] - ox * cz[e]);                                                         \
        const real uz = (WZ) - vz[e] - (ox * cy[e] - oy * cx[e]);                                                         \
        const real un = (ux * ax[e] + uy * ay[e] + uz * az[e]) * inv_s[e];                                                \
        const real uu = ux * ux + uy * uy + uz * uz;                                                                      \
        const real d = uu - un * un;                                                                                      \
        const real ut = sqrt(d > 0 ? d : (real)0);                                                                        \
        const real mag = abs_atan2(fabs(un), ut); /* |theta|, eq. (7) */                                                  \
        real cell = floor(mag * inv_step);                                                                                \
        cell = cell < last ? cell : last; /* a NaN reads the last row and stays NaN through dx */                         \
        fux[e] = ux; fuy[e] = uy; fuz[e] = uz; fun[e] = un; fuu[e] = uu; fut[e] = ut;                                     \
        fcd[e] = cell; fcl[e] = mag - cell * step;                                                                        \
    }                                                                                                                     \
    table_rows(m, E, fcd, fcl); /* cd and cl at every element's angle */                                                  \
_Pragma("omp simd reduction(+ : Fx, Fy, Fz, Tx, Ty, Tz)")                                                                 \
    for (int e = 0; e < E; e++) {                                                                                         \
        const real ux = fux[e], uy = fuy[e], uz = fuz[e], un = fun[e], uu = fuu[e], ut = fut[e];                          \
        const real cd = fcd[e];                                                                                           \
        const real sg = un > 0 ? (real)1 : (un < 0 ? (real)-1 : (real)0);                                                 \
        const real cl = fcl[e] * sg * lift_k; /* lift_k 1: cl, bit for bit */                                             \
        const real speed = sqrt(uu);                                                                                      \
        const real lifted = cl * speed / (ut > 0 ? ut : (real)1);                                                         \
        const real lift_over = ut > LIFT_CUTOFF * speed ? lifted : (real)0; /* eq. (8)-(10) */                            \
        const real keep = (!facing_only || un < 0) ? (real)1 : (real)0; /* facing_only: the outer face meets the flow */  \
        const real k_u = keep * (half_rho * s[e] * (cd * speed - lift_over * un));                                        \
        const real k_a = keep * (half_rho * lift_over * uu);                                                              \
        const real gx = k_u * ux + k_a * ax[e], gy = k_u * uy + k_a * ay[e], gz = k_u * uz + k_a * az[e];                 \
        Fx += gx; Fy += gy; Fz += gz; /* eq. (11) */                                                                      \
        Tx += cy[e] * gz - cz[e] * gy; Ty += cz[e] * gx - cx[e] * gz; Tz += cx[e] * gy - cy[e] * gx; /* eq. (12) */       \
    }

#define ELEMENT_DATA(g) \
    const real *cx = g, *cy = g + E, *cz = g + 2 * E, *ax = g + 3 * E, *ay = g + 4 * E, *az = g + 5 * E;  \
    const real *s = g + 6 * E, *vx = g + 7 * E, *vy = g + 8 * E, *vz = g + 9 * E, *inv_s = g + 10 * E;    \
    const real half_rho = m->half_rho, inv_step = m->inv_step, step = m->step, last = (real)(m->R - 1);   \
    const real lift_k = m->lift;                                                                           \
    const int facing_only = m->facing_only;                                                              \
    const int Ep = (E + VL - 1) / VL * VL;                                                               \
    real *restrict fux = m->flow, *restrict fuy = fux + Ep, *restrict fuz = fux + 2 * Ep;                  \
    real *restrict fun = fux + 3 * Ep, *restrict fuu = fux + 4 * Ep, *restrict fut = fux + 5 * Ep;         \
    real *restrict fcd = fux + 6 * Ep, *restrict fcl = fux + 7 * Ep;

/* exp(x) for x <= 0, vectorisable (no call, no branch): x = k ln2 + r with |r| <= ln2 / 2, exp(r)
 * by its Taylor series (to r^13 in double, r^7 in float: the truncation is below half a unit in the
 * last place), times 2^k written into the exponent's bits. Below -700 (float: -87) it is exp(-700)
 * (-87), which the formulas that use it take for zero. Within a few units in the last place of exp. */
static inline real exp_neg(real x)
{
    const real lo = sizeof(real) == sizeof(double) ? (real)-700 : (real)-87;
    x = x > lo ? x : lo;
    const real k = floor(x * (real)1.44269504088896340736 + (real)0.5); /* round(x / ln2) */
    const real r = (x - k * (real)0.693145751953125) - k * (real)1.42860682030941723212e-6; /* ln2 in two parts */
    real p;
    if (sizeof(real) == sizeof(double)) {
        p = (real)(1.0 / 6227020800);
        const double inv[12] = {1.0 / 479001600, 1.0 / 39916800, 1.0 / 3628800, 1.0 / 362880, 1.0 / 40320,
                                1.0 / 5040, 1.0 / 720, 1.0 / 120, 1.0 / 24, 1.0 / 6, 1.0 / 2, 1.0};
        for (int i = 0; i < 12; i++) p = p * r + (real)inv[i];
        p = p * r + 1;
        /* 2^k without a float-to-integer conversion (AVX2 has none for 64 bits): k + 1023 lands in
         * the low bits of 2^52 + k + 1023, and a shift moves it into the exponent */
        const double t = (double)k + (4503599627370496.0 + 1023.0);
        unsigned long long bits;
        memcpy(&bits, &t, sizeof bits);
        bits <<= 52;
        double two_k;
        memcpy(&two_k, &bits, sizeof two_k);
        return p * (real)two_k;
    }
    p = (real)(1.0 / 5040);
    const float inv[6] = {1.0f / 720, 1.0f / 120, 1.0f / 24, 1.0f / 6, 1.0f / 2, 1.0f};
    for (int i = 0; i < 6; i++) p = p * r + (real)inv[i];
    p = p * r + 1;
    const float t = (float)k + (8388608.0f + 127.0f); /* as in double: 2^23 + k + 127, shifted */
    unsigned int bits;
    memcpy(&bits, &t, sizeof bits);
    bits <<= 23;
    float two_k;
    memcpy(&two_k, &bits, sizeof two_k);
    return p * (real)two_k;
}

/* (1 - exp(-u)) / u for u >= 0, the Lamb-Oseen factor (field._vortex's f), vectorisable: below 1/10
 * its series sum (-u)^k / (k+1)! (to k = 9 in double, 4 in float: the next term is below half a
 * unit in the last place), else from exp_neg (where 1 - exp(-u) loses at most a factor 10 of the
 * last place's precision). */
static inline real lamb_oseen(real u)
{
    const int n = sizeof(real) == sizeof(double) ? 10 : 5;
    real s = 0, term = 1;
    for (int k = 0; k < n; k++) { /* term = (-u)^k / (k+1)! */
        s += term;
        term = term * (-u) / (real)(k + 2);
    }
    const real big = u > (real)0.1 ? u : (real)1;
    const real f = (1 - exp_neg(-big)) / big;
    return u > (real)0.1 ? f : s;
}

/* Trilinear in one cell: vals[at] the component at the cell's first corner, sj and si the strides
 * to the next point along y and x (z's is 3), (tx, ty, tz) in [0, 1]: along z, then y, then x. */
static inline real trilinear(const real *vals, int at, int sj, int si, real tx, real ty, real tz)
{
    const real a = vals[at], b = vals[at + 3], c = vals[at + sj], d = vals[at + sj + 3];
    const real e = vals[at + si], f = vals[at + si + 3], g = vals[at + si + sj], h = vals[at + si + sj + 3];
    const real v00 = a + tz * (b - a), v01 = c + tz * (d - c), v10 = e + tz * (f - e), v11 = g + tz * (h - g);
    const real w0 = v00 + ty * (v01 - v00), w1 = v10 + ty * (v11 - v10);
    return w0 + tx * (w1 - w0);
}

/* The velocity of the field's parts at the world points (px, py, pz) [E], each part scaled by
 * w [P], added into (vx, vy, vz) [E]: field.Field.velocity, formula for formula (field.py's
 * _shear, _vortex, _jet, _grid; MODEL.md section 4.1). */
static void field_velocity(const Args *a, const real *w, int E, const real *px, const real *py, const real *pz,
                           real *restrict vx, real *restrict vy, real *restrict vz)
{
    for (int e = 0; e < E; e++) vx[e] = vy[e] = vz[e] = 0;
    for (int p = 0; p < a->P; p++) {
        const real wp = w[p], *n = a->part_numbers + (size_t)p * TA_NUMBERS;
        const int code = a->part_info[2 * p];
        if (code == TA_SHEAR) { /* v0 + G x */
            for (int e = 0; e < E; e++) {
                vx[e] += wp * (n[0] + n[3] * px[e] + n[4] * py[e] + n[5] * pz[e]);
                vy[e] += wp * (n[1] + n[6] * px[e] + n[7] * py[e] + n[8] * pz[e]);
                vz[e] += wp * (n[2] + n[9] * px[e] + n[10] * py[e] + n[11] * pz[e]);
            }
        } else if (code == TA_VORTEX) { /* Lamb-Oseen: gamma / (2 pi rc^2) f(u) (a x r), f(u) = (1 - e^-u) / u */
            const real ax = n[3], ay = n[4], az = n[5], inv = (real)1 / (n[7] * n[7]);
            const real k0 = n[6] / ((real)(2 * 3.14159265358979323846) * n[7] * n[7]);
            for (int e = 0; e < E; e++) {
                const real rx = px[e] - n[0], ry = py[e] - n[1], rz = pz[e] - n[2];
                const real along = rx * ax + ry * ay + rz * az;
                const real qx = rx - along * ax, qy = ry - along * ay, qz = rz - along * az;
                const real u = (qx * qx + qy * qy + qz * qz) * inv;
                const real k = lamb_oseen(u) * k0;
                vx[e] += wp * (k * (ay * rz - az * ry));
                vy[e] += wp * (k * (az * rx - ax * rz));
                vz[e] += wp * (k * (ax * ry - ay * rx));
            }
        } else if (code == TA_JET) { /* speed exp(-rho^2 / w^2) d */
            const real dx = n[3], dy = n[4], dz = n[5], inv = (real)1 / (n[7] * n[7]);
            for (int e = 0; e < E; e++) {
                const real rx = px[e] - n[0], ry = py[e] - n[1], rz = pz[e] - n[2];
                const real along = rx * dx + ry * dy + rz * dz;
                const real qx = rx - along * dx, qy = ry - along * dy, qz = rz - along * dz;
                const real sp = n[6] * exp_neg(-(qx * qx + qy * qy + qz * qz) * inv);
                vx[e] += wp * (sp * dx);
                vy[e] += wp * (sp * dy);
                vz[e] += wp * (sp * dz);
            }
        } else if (code == TA_GRID) { /* trilinear, the coordinates clamped to the grid */
            const real *vals = a->grid_data + a->part_info[2 * p + 1];
            const int ny = (int)(n[7] + (real)0.5), nz = (int)(n[8] + (real)0.5);
            const real hx = n[6] - 1, hy = n[7] - 1, hz = n[8] - 1, ix = 1 / n[3], iy = 1 / n[4], iz = 1 / n[5];
            const real ox = n[0], oy = n[1], oz = n[2];
            const int sj = 3 * nz, si = 3 * ny * nz; /* numbers from one point to the next along y, x */
#pragma omp simd
            for (int e = 0; e < E; e++) {
                real fx = (px[e] - ox) * ix, fy = (py[e] - oy) * iy, fz = (pz[e] - oz) * iz;
                fx = fx > 0 ? (fx < hx ? fx : hx) : (real)0;
                fy = fy > 0 ? (fy < hy ? fy : hy) : (real)0;
                fz = fz > 0 ? (fz < hz ? fz : hz) : (real)0;
                real gx = floor(fx), gy = floor(fy), gz = floor(fz);
                gx = gx < hx - 1 ? gx : hx - 1;
                gy = gy < hy - 1 ? gy : hy - 1;
                gz = gz < hz - 1 ? gz : hz - 1;
                const real tx = fx - gx, ty = fy - gy, tz = fz - gz;
                const int at = 3 * (((int)gx * ny + (int)gy) * nz + (int)gz);
                vx[e] += wp * trilinear(vals, at, sj, si, tx, ty, tz);
                vy[e] += wp * trilinear(vals, at + 1, sj, si, tx, ty, tz);
                vz[e] += wp * trilinear(vals, at + 2, sj, si, tx, ty, tz);
            }
        }
    }
}

/* The sums of ELEMENT_FORCES in a field: the water at every element centre x + R x_i
 * (field_velocity at the world positions), turned into the body frame, less the body's velocity
 * (fl: R^T (v0 - v)). Writes F, tau to sums[0..5] (added). */
__attribute__((noinline)) static void field_forces(const Model *m, const real *g, const real *y, const real *R, const real *fl,
                         const real *om, const real *w, real *sums)
{
    const int E = m->E;
    const real ox = om[0], oy = om[1], oz = om[2];
    real *px = m->scratch, *py = px + E, *pz = px + 2 * E, *wx = px + 3 * E, *wy = px + 4 * E, *wz = px + 5 * E;
    for (int e = 0; e < E; e++) {
        px[e] = y[0] + (R[0] * g[e] + R[1] * g[E + e] + R[2] * g[2 * E + e]);
        py[e] = y[1] + (R[3] * g[e] + R[4] * g[E + e] + R[5] * g[2 * E + e]);
        pz[e] = y[2] + (R[6] * g[e] + R[7] * g[E + e] + R[8] * g[2 * E + e]);
    }
    field_velocity(m->a, w, E, px, py, pz, wx, wy, wz);
    for (int e = 0; e < E; e++) { /* R^T (v0 - v + field), into the position planes */
        const real a0 = wx[e], a1 = wy[e], a2 = wz[e];
        px[e] = fl[0] + (R[0] * a0 + R[3] * a1 + R[6] * a2);
        py[e] = fl[1] + (R[1] * a0 + R[4] * a1 + R[7] * a2);
        pz[e] = fl[2] + (R[2] * a0 + R[5] * a1 + R[8] * a2);
    }
    real Fx = 0, Fy = 0, Fz = 0, Tx = 0, Ty = 0, Tz = 0;
    ELEMENT_DATA(g)
    ELEMENT_FORCES(px[e], py[e], pz[e])
    sums[0] += Fx; sums[1] += Fy; sums[2] += Fz; sums[3] += Tx; sums[4] += Ty; sums[5] += Tz;
}

/* dY/dt of eq. (4) with eq. (5) and the water forces: rollout.derivative, the per-element loop
 * water._element_forces and the sums water.total_forces. v0: [3] world, the water the same
 * everywhere, then (in a field) each part's scale [P]. */
static inline __attribute__((always_inline)) void derivative_of(const Model *m, const real *g, const real *y,
                                                               const real *v0, real *dy, const int field)
{
    const int E = m->E;
    const real *q = y + 3, *P = y + 7, *L = y + 10;
    const real qn_ = sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]);
    const real w = q[0] / qn_, x = q[1] / qn_, yy = q[2] / qn_, z = q[3] / qn_;
    const real R[9] = {
        1 - 2 * (yy * yy + z * z), 2 * (x * yy - w * z), 2 * (x * z + w * yy),
        2 * (x * yy + w * z), 1 - 2 * (x * x + z * z), 2 * (yy * z - w * x),
        2 * (x * z - w * yy), 2 * (yy * z + w * x), 1 - 2 * (x * x + yy * yy)};
    real v[3], RtL[3], om[3], fl[3];
    for (int i = 0; i < 3; i++) v[i] = P[i] / m->mass; /* eq. (5) */
    for (int j = 0; j < 3; j++) {
        RtL[j] = R[0 * 3 + j] * L[0] + R[1 * 3 + j] * L[1] + R[2 * 3 + j] * L[2];
        fl[j] = R[0 * 3 + j] * (v0[0] - v[0]) + R[1 * 3 + j] * (v0[1] - v[1]) + R[2 * 3 + j] * (v0[2] - v[2]);
    }
    /* om = I0^-1 R^T L, body axes: AgentModel.angular_velocity */
    for (int j = 0; j < 3; j++) om[j] = RtL[0] * m->Iinv[0 * 3 + j] + RtL[1] * m->Iinv[1 * 3 + j] + RtL[2] * m->Iinv[2 * 3 + j];
    const real fx = fl[0], fy = fl[1], fz = fl[2], ox = om[0], oy = om[1], oz = om[2];
    real Fx = 0, Fy = 0, Fz = 0, Tx = 0, Ty = 0, Tz = 0;
    if (field) {
        real sums[6] = {0};
        field_forces(m, g, y, R, fl, om, v0 + 3, sums);
        Fx = sums[0]; Fy = sums[1]; Fz = sums[2]; Tx = sums[3]; Ty = sums[4]; Tz = sums[5];
    } else {
        ELEMENT_DATA(g)
        ELEMENT_FORCES(fx, fy, fz)
    }
    const real sc = m->scale; /* the force scale, on the sums (rollout.derivative's order) */
    const real Fb[3] = {Fx * sc, Fy * sc, Fz * sc}, Tb[3] = {Tx * sc, Ty * sc, Tz * sc};
    real wo[3];
    for (int i = 0; i < 3; i++) {
        dy[i] = v[i];
        dy[7 + i] = R[3 * i] * Fb[0] + R[3 * i + 1] * Fb[1] + R[3 * i + 2] * Fb[2];
        dy[10 + i] = R[3 * i] * Tb[0] + R[3 * i + 1] * Tb[1] + R[3 * i + 2] * Tb[2];
        wo[i] = R[3 * i] * om[0] + R[3 * i + 1] * om[1] + R[3 * i + 2] * om[2];
    }
    /* 1/2 [0, omega] q, eq. (4), with q as it is (not normalised) */
    dy[3] = (real)0.5 * (-wo[0] * q[1] - wo[1] * q[2] - wo[2] * q[3]);
    dy[4] = (real)0.5 * (wo[0] * q[0] + wo[1] * q[3] - wo[2] * q[2]);
    dy[5] = (real)0.5 * (-wo[0] * q[3] + wo[1] * q[0] + wo[2] * q[1]);
    dy[6] = (real)0.5 * (wo[0] * q[2] - wo[1] * q[1] + wo[2] * q[0]);
}

/* derivative_of for the water the same everywhere and in a field, each its own function (not
 * inlined, so the uniform water's code and rounding are those it had before fields) */
typedef void (*derivative_fn)(const Model *, const real *, const real *, const real *, real *);
__attribute__((noinline)) static void derivative_uniform(const Model *m, const real *g, const real *y, const real *v0, real *dy)
{
    derivative_of(m, g, y, v0, dy, 0);
}
__attribute__((noinline)) static void derivative_in_field(const Model *m, const real *g, const real *y, const real *v0,
                                                         real *dy)
{
    derivative_of(m, g, y, v0, dy, 1);
}

/* sin x and cos x, vectorisable (no call, no branch): x = k pi/2 + r with |r| <= pi/4 (pi/2 in three
 * parts, exact products for |k| < 2^20 in double, 2^8 in float: the strokes' angles are a few
 * radians), the kernels' series of fdlibm (double) and Cephes (float) on r, the quadrant k mod 4
 * picking and signing them. Within 2 units in the last place of sin and cos on those angles
 * (tests/test_native.py). */
static inline void sin_cos(real x, real *sin_x, real *cos_x)
{
    const real k = floor(x * (real)0.63661977236758134308 + (real)0.5); /* round(x / (pi/2)) */
    real r, ps, pc;
    const real q = k - 4 * floor(k * (real)0.25); /* the quadrant, 0 ... 3 */
    if (sizeof(real) == sizeof(double)) {
        r = ((x - k * (real)1.57079632673412561417e+00) - k * (real)6.07710050630396597660e-11)
            - k * (real)2.02226624879595063154e-21;
        const real z = r * r;
        ps = r + r * z * ((real)-1.66666666666666324348e-01 + z * ((real)8.33333333332248946124e-03 +
             z * ((real)-1.98412698298579493134e-04 + z * ((real)2.75573137070700676789e-06 +
             z * ((real)-2.50507602534068634195e-08 + z * (real)1.58969099521155010221e-10)))));
        pc = (1 - (real)0.5 * z) + z * z * ((real)4.16666666666666019037e-02 + z * ((real)-1.38888888888741095749e-03 +
             z * ((real)2.48015872894767294178e-05 + z * ((real)-2.75573143513906633035e-07 +
             z * ((real)2.08757232129817482790e-09 + z * (real)-1.13596475577881948265e-11)))));
    } else {
        r = ((x - k * (real)1.5703125) - k * (real)4.837512969970703125e-4) - k * (real)7.54978995489188216e-8;
        const real z = r * r;
        ps = r + r * z * ((real)-1.6666654611e-1 + z * ((real)8.3321608736e-3 + z * (real)-1.9515295891e-4));
        pc = (1 - (real)0.5 * z) + z * z * ((real)4.166664568298827e-2 + z * ((real)-1.388731625493765e-3 +
             z * (real)2.443315711809948e-5));
    }
    const real s1 = q == 0 ? ps : (q == 1 ? pc : (q == 2 ? -ps : -pc));
    const real c1 = q == 0 ? pc : (q == 1 ? -ps : (q == 2 ? -pc : ps));
    *sin_x = s1;
    *cos_x = c1;
}

/* The modal coefficients of strokes ab [K, 2] (a, b per group) at the nodes + 1 nodes of a whole
 * cycle (t = n / nodes) lasting duration seconds: deform.cycle_coefficients,
 * z [nodes + 1, 2K] = [cos phi - 1, sin phi] and zdot = d phi / dt [-sin phi, cos phi], phi of eq. (2)
 * (stroke.phi: a sin(pi t / 2b) up to t = b, then a cos(pi (t - b) / 2(1 - b))). */
static void stroke_nodes(const real *ab, int K, int nodes, real duration, real *restrict z, real *restrict zdot)
{
    const real pi = (real)3.14159265358979323846;
    for (int n = 0; n <= nodes; n++) {
        const real t = (real)n / (real)nodes;
        real *zn = z + (size_t)n * 2 * K, *dn = zdot + (size_t)n * 2 * K;
#pragma omp simd
        for (int k = 0; k < K; k++) {
            const real a = ab[2 * k], b = ab[2 * k + 1];
            const int rise = t <= b;
            const real x = rise ? pi * t / (2 * b) : pi * (t - b) / (2 * (1 - b));
            real sx, cx;
            sin_cos(x, &sx, &cx);
            const real ang = a * (rise ? sx : cx);
            const real rate = (rise ? a * (pi / (2 * b)) * cx : -a * (pi / (2 * (1 - b))) * sx) / duration;
            real sa, ca;
            sin_cos(ang, &sa, &ca);
            zn[k] = ca - 1;
            zn[K + k] = sa;
            dn[k] = -rate * sa;
            dn[K + k] = rate * ca;
        }
    }
}

/* out[i] = sin and cos of x[i] for i < n: for the tests. */
void ta_sin_cos(int n, const real *x, real *sin_x, real *cos_x)
{
    for (int i = 0; i < n; i++) sin_cos(x[i], sin_x + i, cos_x + i);
}

static void axpy(const real *y, real h, const real *k, real *out)
{
    for (int i = 0; i < 13; i++) out[i] = y[i] + h * k[i];
}

/* out[i] = |theta| of abs_atan2(a[i], c[i]) for i < n (a, c >= 0): for the tests. */
void ta_abs_atan2(int n, const real *a, const real *c, real *out)
{
    for (int i = 0; i < n; i++) out[i] = abs_atan2(a[i], c[i]);
}

/* W, the block of the bases in numbers (native.py reads it), and the vector width in bytes */
int ta_block(void) { return W; }
int ta_vec_bytes(void) { return TA_VEC_BYTES; }

/* combine for the tests: out [N] = (add ? add : 0) + z [K2] times the basis by blocks (native.py's
 * block_basis), blocks = ceil(N / W), the last one partial where W does not divide N. */
void ta_combine(int N, int blocks, const int *start, const int *mode, const real *data, const real *z,
                const real *add, real *out)
{
    const Basis b = {N, blocks, start, mode, data};
    combine(&b, z, add, out);
}

/* The size of Args, which native.py checks against its own declaration before any call. */
int ta_args_size(void) { return (int)sizeof(Args); }

/* Args field by field, in declaration order, for native.py to check against its own by name,
 * kind (i: int, d: double, p: pointer) and offset before any call: two fields swapped, or one
 * given another type, on one side alone would otherwise pass the size check. */
#define TA_FIELD(name) {#name, (int)offsetof(Args, name), _Generic(((Args *)0)->name, int: 'i', double: 'd', default: 'p')}
static const struct { const char *name; int offset; char kind; } ARGS_LAYOUT[] = {
    TA_FIELD(U), TA_FIELD(integrator), TA_FIELD(D), TA_FIELD(E), TA_FIELD(K2), TA_FIELD(R), TA_FIELD(facing_only),
    TA_FIELD(dt), TA_FIELD(mass), TA_FIELD(half_rho), TA_FIELD(step), TA_FIELD(Iinv), TA_FIELD(rest), TA_FIELD(table),
    TA_FIELD(g_blocks), TA_FIELD(g_start), TA_FIELD(g_mode), TA_FIELD(g_data), TA_FIELD(c_blocks), TA_FIELD(c_start),
    TA_FIELD(c_mode), TA_FIELD(c_data), TA_FIELD(g0), TA_FIELD(z), TA_FIELD(zdot), TA_FIELD(v0), TA_FIELD(y0),
    TA_FIELD(scale), TA_FIELD(scale_cols), TA_FIELD(states), TA_FIELD(g_end), TA_FIELD(P), TA_FIELD(part_info),
    TA_FIELD(part_numbers), TA_FIELD(grid_data), TA_FIELD(strokes), TA_FIELD(repeats),
    TA_FIELD(duration), TA_FIELD(v0_shared)};
int ta_args_fields(void) { return (int)(sizeof ARGS_LAYOUT / sizeof ARGS_LAYOUT[0]); }
const char *ta_args_field(int i, int *offset, char *kind)
{
    *offset = ARGS_LAYOUT[i].offset;
    *kind = ARGS_LAYOUT[i].kind;
    return ARGS_LAYOUT[i].name;
}

/* Steps agents [b0, b1) of a batch through a->U steps of a->integrator (a->D nodes a step), as
 * rollout.make_step's step: g0 [B, 10, E] the geometry at the first step's start, z, zdot
 * [B, U*D, K2] the modal coefficients at every later node, v0 [B, U*D+1, 3 + P] the current at
 * every node (the water the same everywhere, then each field part's scale; [1, U*D+1, 3 + P] for
 * every agent where a->v0_shared), y0 [B, 13] the state,
 * scale [B, scale_cols] a factor on each agent's water forces (NULL: 1) and, in a second column,
 * one on its lift alone;
 * writes states [B, U, 13] (after every step, q normalised) and g_end [B, 10, E] (the geometry at
 * the last node; not where g_end is NULL). With a->strokes the call is a whole cycle: the modal
 * coefficients of its U*D + 1 nodes and the first node's geometry are made here from each agent's
 * strokes, and g0, z and zdot are not read. Returns 0, or 1 if out of
 * memory. */
int ta_steps(const Args *a, int b0, int b1)
{
    const int E = a->E, K2 = a->K2, U = a->U, D = a->D, integrator = a->integrator, nodes = U * D;
    Model m = {a, E, a->R, a->facing_only, (real)a->mass, (real)a->half_rho, (real)a->step, (real)(1.0 / a->step),
               (real)1, (real)1, {0}, a->rest, {9 * E, a->g_blocks, a->g_start, a->g_mode, a->g_data},
               {3 * E, a->c_blocks, a->c_start, a->c_mode, a->c_data}, a->table, NULL, NULL};
    for (int i = 0; i < 9; i++) m.Iinv[i] = a->Iinv[i];
    table_columns(&m);
    const real *g0 = a->g0, *z = a->z, *zdot = a->zdot, *v0 = a->v0, *y0 = a->y0, *scale = a->scale;
    real *states = a->states, *g_end = a->g_end;
    /* a node: the 10 planes given and returned, the inverse areas, 9 planes of scratch */
    const size_t G = (size_t)10 * E, stride = G + (size_t)E + 9 * (size_t)E;
    const size_t S = 3 + (size_t)a->P; /* numbers of v0 a node: the water the same everywhere, the parts' scales */
    const size_t Ep = (size_t)(E + VL - 1) / VL * VL;
    const size_t Z = a->strokes ? (size_t)(nodes + 1) * K2 : 0; /* the modal coefficients made here */
    real *buf = malloc(sizeof(real) * (stride * (D + 1) + 6 * (size_t)E + 8 * Ep + 2 * Z));
    if (!buf) return 1;
    real *zbuf = buf + stride * (D + 1) + 6 * (size_t)E + 8 * Ep, *zdbuf = zbuf + Z;
    m.scratch = buf + stride * (D + 1);
    m.flow = m.scratch + 6 * (size_t)E;
    memset(m.flow, 0, 8 * Ep * sizeof(real)); /* the padding: row 0, never used */
    const real h = (real)a->dt;
    const derivative_fn derivative = a->P ? derivative_in_field : derivative_uniform;
    for (int b = b0; b < b1; b++) {
        m.scale = scale ? scale[(size_t)b * a->scale_cols] : (real)1;
        m.lift = scale && a->scale_cols == 2 ? scale[(size_t)b * 2 + 1] : (real)1;
        real *gn[3] = {buf, buf + stride, buf + 2 * stride};
        const real *zb, *zdb;
        if (a->strokes) { /* the call's nodes from the strokes, the first node's geometry from them */
            stroke_nodes(a->strokes + (size_t)(b / a->repeats) * K2, K2 / 2, nodes, (real)a->duration, zbuf, zdbuf);
            geometry(&m, zbuf, zdbuf, gn[0], gn[0] + G + E);
            zb = zbuf + K2;
            zdb = zdbuf + K2;
        } else {
            memcpy(gn[0], g0 + (size_t)b * G, G * sizeof(real));
            inverse_areas(E, gn[0]);
            zb = z + (size_t)b * nodes * K2;
            zdb = zdot + (size_t)b * nodes * K2;
        }
        real y[13], k1[13], k2[13], k3[13], k4[13], t[13];
        memcpy(y, y0 + (size_t)b * 13, sizeof y);
        const real *vb = v0 + (a->v0_shared ? 0 : (size_t)b * (nodes + 1) * S);
        for (int u = 0; u < U; u++) {
            for (int j = 1; j <= D; j++)
                geometry(&m, zb + (size_t)(u * D + j - 1) * K2, zdb + (size_t)(u * D + j - 1) * K2, gn[j],
                         gn[j] + G + E);
            const real *vu = vb + (size_t)u * D * S;
            derivative(&m, gn[0], y, vu, k1);
            if (integrator == TA_EULER) {
                for (int i = 0; i < 13; i++) y[i] = y[i] + h * k1[i];
            } else if (integrator == TA_HEUN) {
                axpy(y, h, k1, t);
                derivative(&m, gn[1], t, vu + S, k2);
                for (int i = 0; i < 13; i++) y[i] = y[i] + ((real)0.5 * h) * (k1[i] + k2[i]);
            } else { /* TA_RK4 */
                axpy(y, (real)0.5 * h, k1, t);
                derivative(&m, gn[1], t, vu + S, k2);
                axpy(y, (real)0.5 * h, k2, t);
                derivative(&m, gn[1], t, vu + S, k3);
                axpy(y, h, k3, t);
                derivative(&m, gn[2], t, vu + 2 * S, k4);
                for (int i = 0; i < 13; i++)
                    y[i] = y[i] + (h / 6) * (k1[i] + 2 * k2[i] + 2 * k3[i] + k4[i]);
            }
            const real n = sqrt(y[3] * y[3] + y[4] * y[4] + y[5] * y[5] + y[6] * y[6]);
            for (int i = 3; i < 7; i++) y[i] = y[i] / n;
            memcpy(states + ((size_t)b * U + u) * 13, y, sizeof y);
            real *first = gn[0]; /* the step's end is the next one's start */
            gn[0] = gn[D];
            gn[D] = first;
        }
        if (g_end) memcpy(g_end + (size_t)b * G, gn[0], G * sizeof(real));
    }
    free(buf);
    return 0;
}
