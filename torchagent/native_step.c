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
    real *states, *g_end;                         /* and out */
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

typedef struct {
    const Args *a;                  /* the call's argument: a water parameter is read there, as a->name */
    int E, R, facing_only;
    real mass, half_rho, step, inv_step;
    real scale;                     /* this agent's factor on all water forces (1: none) */
    real Iinv[9];                   /* I0^-1, row major */
    const real *rest;               /* [blocks * W] of the geometry's basis: 9E, zeros after */
    Basis basis;                    /* [K2, 9E]: centres and the two quad diagonals */
    Basis cbasis;                   /* [K2, 3E]: the centres alone, for the deformation velocities */
    const real *table;              /* [R, 4]: cd0, cd_slope, cl0, cl_slope */
} Model;

/* out[n] = (add ? add[n] : 0) + sum_k z[k] basis[k, n] for n < N, block by block, the sum held in
 * registers (GCC's and Clang's vector extension). add: blocks * W numbers. */
typedef real vec __attribute__((vector_size(64), aligned(sizeof(real)))); /* unaligned loads and stores */
#define VL ((int)(64 / sizeof(real)))
#define W (2 * VL)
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

/* dY/dt of eq. (4) with eq. (5) and the water forces: rollout.derivative, the per-element loop
 * water._element_forces and the sums water.total_forces. v0: [3] world. */
static void derivative(const Model *m, const real *g, const real *y, const real *v0, real *dy)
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
    const real *cx = g, *cy = g + E, *cz = g + 2 * E, *ax = g + 3 * E, *ay = g + 4 * E, *az = g + 5 * E;
    const real *s = g + 6 * E, *vx = g + 7 * E, *vy = g + 8 * E, *vz = g + 9 * E, *inv_s = g + 10 * E;
    const real half_rho = m->half_rho, inv_step = m->inv_step, step = m->step, last = (real)(m->R - 1);
    const real *tab = m->table;
    const int facing_only = m->facing_only;
    real Fx = 0, Fy = 0, Fz = 0, Tx = 0, Ty = 0, Tz = 0;
#pragma omp simd reduction(+ : Fx, Fy, Fz, Tx, Ty, Tz)
    for (int e = 0; e < E; e++) {
        const real ux = fx - vx[e] - (oy * cz[e] - oz * cy[e]); /* eq. (6) */
        const real uy = fy - vy[e] - (oz * cx[e] - ox * cz[e]);
        const real uz = fz - vz[e] - (ox * cy[e] - oy * cx[e]);
        const real un = (ux * ax[e] + uy * ay[e] + uz * az[e]) * inv_s[e];
        const real uu = ux * ux + uy * uy + uz * uz;
        const real d = uu - un * un;
        const real ut = sqrt(d > 0 ? d : (real)0);
        const real mag = abs_atan2(fabs(un), ut); /* |theta|, eq. (7) */
        real cell = floor(mag * inv_step);
        cell = cell < last ? cell : last; /* a NaN reads the last row and stays NaN through dx */
        const int i = (int)cell;
        const real dx = mag - cell * step;
        const real cd = tab[4 * i] + tab[4 * i + 1] * dx;
        const real sg = un > 0 ? (real)1 : (un < 0 ? (real)-1 : (real)0);
        const real cl = (tab[4 * i + 2] + tab[4 * i + 3] * dx) * sg;
        const real speed = sqrt(uu);
        const real lifted = cl * speed / (ut > 0 ? ut : (real)1);
        const real lift_over = ut > LIFT_CUTOFF * speed ? lifted : (real)0; /* eq. (8)-(10) */
        const real keep = (!facing_only || un < 0) ? (real)1 : (real)0; /* facing_only: the outer face meets the flow */
        const real k_u = keep * (half_rho * s[e] * (cd * speed - lift_over * un));
        const real k_a = keep * (half_rho * lift_over * uu);
        const real gx = k_u * ux + k_a * ax[e], gy = k_u * uy + k_a * ay[e], gz = k_u * uz + k_a * az[e];
        Fx += gx; Fy += gy; Fz += gz; /* eq. (11) */
        Tx += cy[e] * gz - cz[e] * gy; Ty += cz[e] * gx - cx[e] * gz; Tz += cx[e] * gy - cy[e] * gx; /* eq. (12) */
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

static void axpy(const real *y, real h, const real *k, real *out)
{
    for (int i = 0; i < 13; i++) out[i] = y[i] + h * k[i];
}

/* out[i] = |theta| of abs_atan2(a[i], c[i]) for i < n (a, c >= 0): for the tests. */
void ta_abs_atan2(int n, const real *a, const real *c, real *out)
{
    for (int i = 0; i < n; i++) out[i] = abs_atan2(a[i], c[i]);
}

/* W, the block of the bases in numbers (native.py reads it) */
int ta_block(void) { return W; }

/* The size of Args, which native.py checks against its own declaration before any call. */
int ta_args_size(void) { return (int)sizeof(Args); }

/* Steps agents [b0, b1) of a batch through a->U steps of a->integrator (a->D nodes a step), as
 * rollout.make_step's step: g0 [B, 10, E] the geometry at the first step's start, z, zdot
 * [B, U*D, K2] the modal coefficients at every later node, v0 [B, U*D+1, 3] the current at
 * every node, y0 [B, 13] the state, scale [B] a factor on each agent's water forces (NULL: 1);
 * writes states [B, U, 13] (after every step, q normalised) and g_end [B, 10, E] (the geometry at
 * the last node). Returns 0, or 1 if out of memory. */
int ta_steps(const Args *a, int b0, int b1)
{
    const int E = a->E, K2 = a->K2, U = a->U, D = a->D, integrator = a->integrator, nodes = U * D;
    Model m = {a, E, a->R, a->facing_only, (real)a->mass, (real)a->half_rho, (real)a->step, (real)(1.0 / a->step),
               (real)1, {0}, a->rest, {9 * E, a->g_blocks, a->g_start, a->g_mode, a->g_data},
               {3 * E, a->c_blocks, a->c_start, a->c_mode, a->c_data}, a->table};
    for (int i = 0; i < 9; i++) m.Iinv[i] = a->Iinv[i];
    const real *g0 = a->g0, *z = a->z, *zdot = a->zdot, *v0 = a->v0, *y0 = a->y0, *scale = a->scale;
    real *states = a->states, *g_end = a->g_end;
    /* a node: the 10 planes given and returned, the inverse areas, 9 planes of scratch */
    const size_t G = (size_t)10 * E, stride = G + (size_t)E + 9 * (size_t)E;
    real *buf = malloc(sizeof(real) * stride * (D + 1));
    if (!buf) return 1;
    const real h = (real)a->dt;
    for (int b = b0; b < b1; b++) {
        m.scale = scale ? scale[b] : (real)1;
        real *gn[3] = {buf, buf + stride, buf + 2 * stride};
        memcpy(gn[0], g0 + (size_t)b * G, G * sizeof(real));
        inverse_areas(E, gn[0]);
        real y[13], k1[13], k2[13], k3[13], k4[13], t[13];
        memcpy(y, y0 + (size_t)b * 13, sizeof y);
        const real *zb = z + (size_t)b * nodes * K2, *zdb = zdot + (size_t)b * nodes * K2;
        const real *vb = v0 + (size_t)b * (nodes + 1) * 3;
        for (int u = 0; u < U; u++) {
            for (int j = 1; j <= D; j++)
                geometry(&m, zb + (size_t)(u * D + j - 1) * K2, zdb + (size_t)(u * D + j - 1) * K2, gn[j],
                         gn[j] + G + E);
            const real *vu = vb + (size_t)u * D * 3;
            derivative(&m, gn[0], y, vu, k1);
            if (integrator == TA_EULER) {
                for (int i = 0; i < 13; i++) y[i] = y[i] + h * k1[i];
            } else if (integrator == TA_HEUN) {
                axpy(y, h, k1, t);
                derivative(&m, gn[1], t, vu + 3, k2);
                for (int i = 0; i < 13; i++) y[i] = y[i] + ((real)0.5 * h) * (k1[i] + k2[i]);
            } else { /* TA_RK4 */
                axpy(y, (real)0.5 * h, k1, t);
                derivative(&m, gn[1], t, vu + 3, k2);
                axpy(y, (real)0.5 * h, k2, t);
                derivative(&m, gn[1], t, vu + 3, k3);
                axpy(y, h, k3, t);
                derivative(&m, gn[2], t, vu + 6, k4);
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
        memcpy(g_end + (size_t)b * G, gn[0], G * sizeof(real));
    }
    free(buf);
    return 0;
}
