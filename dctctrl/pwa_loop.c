/* The grid loop of dctctrl.pwa.Propagator in C: the same algorithm as its Python methods
 * (_propagate, _in_step, _first_exit, _exit_root, _suspect), which document it.
 *
 * The state is z = [x; 1] (N entries), the nc contacts give nL = 4 nc contact functions
 * L z (rows s+, F+, s-, F-). A contact mode is one of +1, 0, -1 per contact, coded
 * base 3: code = sum_i (m_i + 1) 3^i. Python computes each mode's matrices (expm and the
 * sparse M dt); when a step needs a mode that is not in the table, pwa_run returns
 * PWA_NEED_MODE with its code, having undone the step, and Python calls again from it.
 * All matrices are row-major.
 */
#include <math.h>
#include <stdint.h>
#include <string.h>

#define PWA_DONE 0
#define PWA_NEED_MODE 1
#define PWA_NEED_SPACE 2
#define PWA_CHATTER 3

#define MAXC 16   /* contacts */
#define MAXN 128  /* states + 1 */
#define MAXK 64   /* Taylor terms */
#define MAXF 64   /* fine points */

typedef struct {
    int N, nc, nL, nmodes, fine, max_switches;
    const double *L;
    double dt, event_tol, probe_tols, graze_margin;
    const int64_t *codes;
    const double *const *phiT, *const *halfT, *const *LM;
    const int *const *Mp, *const *Mi; /* M dt in compressed rows */
    const double *const *Mx;
    const int *K;
} pwa_problem;

typedef struct {
    double *Z, *mids;
    uint8_t *regular;
    int cap_nodes, n_nodes, *node_j;
    double *node_s, *node_z; /* per node: z, z_mid, z_end (3 N) */
    int cap_events, n_events, *ev_contact, *ev_before, *ev_after;
    double *ev_tau;
} pwa_output;

static int64_t mode_code(const int *mode, int nc) {
    int64_t c = 0, w = 1;
    for (int i = 0; i < nc; i++, w *= 3) c += (mode[i] + 1) * w;
    return c;
}

static int find_mode(const pwa_problem *pr, const int *mode) {
    int64_t c = mode_code(mode, pr->nc);
    for (int i = 0; i < pr->nmodes; i++)
        if (pr->codes[i] == c) return i;
    return -1;
}

static void matvec(const double *A, const double *x, double *y, int rows, int cols) {
    for (int i = 0; i < rows; i++) {
        const double *a = A + (size_t)i * cols;
        double acc = 0.0;
        for (int j = 0; j < cols; j++) acc += a[j] * x[j];
        y[i] = acc;
    }
}

/* y = A x with A given by its transpose AT (n x n, row-major): column by column, which vectorises. */
static void matvec_t(const double *AT, const double *x, double *y, int n) {
    memset(y, 0, sizeof(double) * n);
    for (int j = 0; j < n; j++) {
        const double *a = AT + (size_t)j * n, xj = x[j];
        for (int i = 0; i < n; i++) y[i] += a[i] * xj;
    }
}

static void classify(const double *Lz, int nc, int *mode) {
    for (int i = 0; i < nc; i++) {
        const double *l = Lz + 4 * i;
        mode[i] = ((l[0] > 0) && (l[1] > 0)) - ((l[2] < 0) && (l[3] < 0));
    }
}

/* Exit function e of a mode: its two rows, sign, and whether it is their min (else max). */
static void exit_layout(int e, const int *mode, int *r0, int *r1, double *sign, int *is_min) {
    int i = e / 2, which = e % 2, m = mode[i];
    int upper = m > 0 || (m == 0 && which == 0);
    *r0 = upper ? 4 * i : 4 * i + 2;
    *r1 = *r0 + 1;
    *sign = (m > 0 || (m == 0 && which == 1)) ? 1.0 : -1.0;
    *is_min = m != 0;
}

static double exit_value(const double *Lz, const int *mode, int e) {
    int r0, r1, is_min;
    double s;
    exit_layout(e, mode, &r0, &r1, &s, &is_min);
    double a = s * Lz[r0], b = s * Lz[r1];
    return is_min ? (a < b ? a : b) : (a > b ? a : b);
}

static double sgn(double v) { return (v > 0) - (v < 0); }

/* Whether contact function rows may cross zero and return within the step (Propagator._suspect). */
static int suspect(const pwa_problem *pr, const double *L0, const double *L1, const double *D0, const double *D1) {
    for (int r = 0; r < pr->nL; r++) {
        double l0 = L0[r], l1 = L1[r];
        if (!(((l0 > 0) == (l1 > 0)) && sgn(l0) * D0[r] < 0 && sgn(l1) * D1[r] > 0)) continue;
        double a = D0[r] * pr->dt, b = D1[r] * pr->dt;
        double c3 = a + b + 2 * (l0 - l1), c2 = 3 * (l1 - l0) - 2 * a - b;
        double disc = c2 * c2 - 3 * a * c3, sq = sqrt(disc > 0 ? disc : 0.0), x;
        if (fabs(c3) > 1e-12 * (fabs(c2) + fabs(a))) x = (-c2 + sgn(l0) * sq) / (3 * c3);
        else x = -a / (2 * c2);
        if (isnan(x)) x = 0.5;
        x = x < 0 ? 0 : (x > 1 ? 1 : x);
        double p = l0 + x * (a + x * (c2 + x * c3));
        double swing = fabs(l0) + fabs(l1) + fabs(a) + fabs(b);
        if (sgn(p) != sgn(l0) || fabs(p) < pr->graze_margin * swing) return 1;
    }
    return 0;
}

/* P[k] = (M dt)^k z / k!, k = 0 .. K: z(sigma dt) = sum_k sigma^k P[k]. M is sparse (a lumped chain). */
static void series(const pwa_problem *pr, int mi, const double *z, double *P) {
    int N = pr->N;
    const int *Mp = pr->Mp[mi], *Mi = pr->Mi[mi];
    const double *Mx = pr->Mx[mi];
    memcpy(P, z, sizeof(double) * N);
    for (int k = 1; k <= pr->K[mi]; k++) {
        const double *a = P + (size_t)(k - 1) * N;
        double *b = P + (size_t)k * N;
        for (int i = 0; i < N; i++) {
            double acc = 0.0;
            for (int q = Mp[i]; q < Mp[i + 1]; q++) acc += Mx[q] * a[Mi[q]];
            b[i] = acc / k;
        }
    }
}

static void eval_series(const double *P, int nk, int N, double sigma, double *out) {
    memset(out, 0, sizeof(double) * N);
    double w = 1.0;
    for (int k = 0; k < nk; k++, w *= sigma)
        for (int i = 0; i < N; i++) out[i] += w * P[(size_t)k * N + i];
}

static double poly(const double *c, int nk, int stride, double sign, double x) {
    double acc = 0.0;
    for (int k = nk - 1; k >= 0; k--) acc = acc * x + sign * c[(size_t)k * stride];
    return acc;
}

/* Brent's root of sign * sum_k c[k] x^k in [a, b], with f(a) > 0 >= f(b) (xtol absolute). */
static double brent(const double *c, int nk, int stride, double sign, double a, double b, double xtol) {
    double fa = poly(c, nk, stride, sign, a), fb = poly(c, nk, stride, sign, b);
    double cc = a, fc = fa, d = b - a, e = d;
    for (int it = 0; it < 200; it++) {
        if ((fb > 0) == (fc > 0) && fb != 0) { cc = a; fc = fa; d = e = b - a; }
        if (fabs(fc) < fabs(fb)) { a = b; b = cc; cc = a; fa = fb; fb = fc; fc = fa; }
        double tol = 2 * 2.220446049250313e-16 * fabs(b) + 0.5 * xtol, m = 0.5 * (cc - b);
        if (fabs(m) <= tol || fb == 0) return b;
        if (fabs(e) >= tol && fabs(fa) > fabs(fb)) {
            double s = fb / fa, p, q, r;
            if (a == cc) { p = 2 * m * s; q = 1 - s; }
            else {
                q = fa / fc; r = fb / fc;
                p = s * (2 * m * q * (q - r) - (b - a) * (r - 1));
                q = (q - 1) * (r - 1) * (s - 1);
            }
            if (p > 0) q = -q; else p = -p;
            if (2 * p < 3 * m * q - fabs(tol * q) && 2 * p < fabs(e * q)) { e = d; d = p / q; }
            else { d = m; e = m; }
        } else { d = m; e = m; }
        a = b; fa = fb;
        b += fabs(d) > tol ? d : (m > 0 ? tol : -tol);
        fb = poly(c, nk, stride, sign, b);
    }
    return b;
}

/* Where exit function e reaches zero in [lo, hi] (Propagator._exit_root). */
static double exit_root(const pwa_problem *pr, const int *mode, int e, const double *Lc, int nk, const double *va,
                        const double *vb, double lo, double hi) {
    int r0, r1, is_min;
    double sign;
    exit_layout(e, mode, &r0, &r1, &sign, &is_min);
    int rows[2] = {r0, r1}, n = 0;
    double roots[2];
    for (int t = 0; t < 2; t++) {
        int row = rows[t];
        double a = sign * va[row], b = sign * vb[row];
        if (is_min && b > 0) continue;
        if (a <= 0) { roots[n++] = lo; continue; }
        roots[n++] = b <= 0 ? brent(Lc + row, nk, pr->nL, sign, lo, hi, pr->event_tol / pr->dt) : hi;
    }
    if (n == 1) return roots[0];
    return is_min ? fmin(roots[0], roots[1]) : fmax(roots[0], roots[1]);
}

/* The first exit of mode mi within (0, span] from z (Propagator._first_exit): 1 and (s, contact, which),
 * or 0. P (the series from z) is filled either way. */
static int first_exit(const pwa_problem *pr, int mi, const int *mode, const double *z, double span,
                      const int *armed, double *P, double *s_out, int *contact, int *which) {
    int N = pr->N, nL = pr->nL, ne = 2 * pr->nc, nk = pr->K[mi] + 1, F = pr->fine;
    double Lc[MAXK * 4 * MAXC], V[MAXF * 4 * MAXC], E[2 * MAXC * MAXF], sig[MAXF];
    series(pr, mi, z, P);
    for (int k = 0; k < nk; k++) matvec(pr->L, P + (size_t)k * N, Lc + (size_t)k * nL, nL, N);
    for (int f = 0; f < F; f++) sig[f] = f == F - 1 ? span / pr->dt : f * (span / pr->dt) / (F - 1);
    for (int f = 0; f < F; f++)
        for (int r = 0; r < nL; r++) V[f * nL + r] = poly(Lc + r, nk, nL, 1.0, sig[f]);
    for (int e = 0; e < ne; e++) {
        int live = armed[e];
        for (int f = 0; f < F; f++) {
            double v = exit_value(V + f * nL, mode, e);
            live = live || v > 0; /* a disarmed exit is armed from its first positive fine point */
            E[e * F + f] = live ? v : INFINITY;
        }
    }
    int j = -1;
    for (int f = 1; f < F && j < 0; f++)
        for (int e = 0; e < ne; e++)
            if (E[e * F + f] <= 0) { j = f; break; }
    if (j < 0) return 0;
    double best = INFINITY;
    int best_e = -1;
    for (int e = 0; e < ne; e++) {
        if (!(E[e * F + j] <= 0)) continue;
        double root = exit_root(pr, mode, e, Lc, nk, V + (j - 1) * nL, V + j * nL, sig[j - 1], sig[j]);
        if (best_e < 0 || root < best) { best = root; best_e = e; }
    }
    double s = best * pr->dt;
    *s_out = s < span ? s : span;
    *contact = best_e / 2;
    *which = best_e % 2;
    return 1;
}

static double probe_time(const pwa_problem *pr, double rest) {
    double t = rest / 1e3, floor_ = pr->probe_tols * pr->event_tol;
    t = t > floor_ ? t : floor_;
    return rest < t ? rest : t;
}

/* Propagate span seconds from z in and across modes, the step ending at sample j (Propagator._in_step).
 * z, mode and *mi are updated; nodes and events appended; *events counts the events. */
static int in_step(const pwa_problem *pr, pwa_output *out, int *mi, int *mode, double *z, double span, int j,
                   double t0, long *events, int64_t *need, double *chatter_t, int *chatter_contact) {
    int N = pr->N, nc = pr->nc, ne = 2 * nc;
    int armed[2 * MAXC], new_mode[MAXC];
    double P[MAXK * MAXN], Pn[MAXK * MAXN], zmid[MAXN], zend[MAXN], probe[MAXN];
    double Lz[4 * MAXC], Lp[4 * MAXC], E_now[2 * MAXC];
    double done = 0.0;
    int c = 0, which = 0;
    for (int e = 0; e < ne; e++) armed[e] = 1;
    for (int sw = 0; sw < pr->max_switches; sw++) {
        double rest = span - done, s = rest;
        int found = 0;
        if (nc) found = first_exit(pr, *mi, mode, z, rest, armed, P, &s, &c, &which);
        else series(pr, *mi, z, P);
        int nk = pr->K[*mi] + 1;
        eval_series(P, nk, N, s / pr->dt, zend);
        eval_series(P, nk, N, 0.5 * s / pr->dt, zmid);
        if (out->n_nodes >= out->cap_nodes) return PWA_NEED_SPACE;
        int k = out->n_nodes++;
        out->node_j[k] = j;
        out->node_s[k] = s;
        double *nz = out->node_z + (size_t)k * 3 * N;
        memcpy(nz, z, sizeof(double) * N);
        memcpy(nz + N, zmid, sizeof(double) * N);
        memcpy(nz + 2 * N, zend, sizeof(double) * N);
        memcpy(z, zend, sizeof(double) * N);
        done += s;
        if (!found || done >= span - 1e-15 * span) return PWA_DONE;
        memcpy(new_mode, mode, sizeof(int) * nc);
        new_mode[c] = mode[c] != 0 ? 0 : (which == 0 ? 1 : -1);
        int back = 2 * c + (mode[c] > 0 ? 0 : 1);
        int ni = find_mode(pr, new_mode);
        if (ni < 0) { *need = mode_code(new_mode, nc); return PWA_NEED_MODE; }
        series(pr, ni, z, Pn);
        eval_series(Pn, pr->K[ni] + 1, N, probe_time(pr, span - done) / pr->dt, probe);
        matvec(pr->L, z, Lz, pr->nL, N);
        matvec(pr->L, probe, Lp, pr->nL, N);
        for (int e = 0; e < ne; e++) E_now[e] = exit_value(Lz, new_mode, e);
        if (E_now[back] <= 0 && exit_value(Lp, new_mode, back) <= 0) {
            /* a graze: stay in this mode until the exit that touched zero is positive again */
            for (int e = 0; e < ne; e++) armed[e] = exit_value(Lz, mode, e) > 0;
            if (mode[c] == 0) armed[2 * c + which] = 0;
            else armed[2 * c] = armed[2 * c + 1] = 0;
            continue;
        }
        if (out->n_events >= out->cap_events) return PWA_NEED_SPACE;
        int q = out->n_events++;
        out->ev_tau[q] = t0 + done;
        out->ev_contact[q] = c;
        out->ev_before[q] = mode[c];
        out->ev_after[q] = new_mode[c];
        (*events)++;
        memcpy(mode, new_mode, sizeof(int) * nc);
        *mi = ni;
        for (int e = 0; e < ne; e++) armed[e] = E_now[e] > 0;
    }
    *chatter_t = t0 + done;
    *chatter_contact = c;
    return PWA_CHATTER;
}

/* Samples j .. nb - 1 of the grid from z in mode (both updated); the last step last [s] long if last >= 0.
 * On PWA_NEED_MODE or PWA_NEED_SPACE, *j, z, mode and the output are those at the start of the step that
 * stopped, so that a call after the table or the buffers grew goes on from there. counters: steps examined
 * (suspect), events. */
int pwa_run(int N, int nc, const double *L, double dt, double event_tol, double probe_tols, double graze_margin,
            int fine, int max_switches, int nmodes, const int64_t *codes, const double *const *phiT,
            const double *const *halfT, const double *const *LM, const int *const *Mp, const int *const *Mi,
            const double *const *Mx, const int *K,
            double *z, int *mode, int *j_io, int nb, double last, double *Z, double *mids, uint8_t *regular,
            int cap_nodes, int *n_nodes, int *node_j, double *node_s, double *node_z, int cap_events,
            int *n_events, double *ev_tau, int *ev_contact, int *ev_before, int *ev_after, long *counters,
            int64_t *need, double *chatter_t, int *chatter_contact) {
    if (nc > MAXC || N > MAXN || fine > MAXF || fine < 2) return -1;
    for (int i = 0; i < nmodes; i++)
        if (K[i] + 1 > MAXK) return -1;
    pwa_problem pr = {N, nc, 4 * nc, nmodes, fine, max_switches, L, dt, event_tol, probe_tols, graze_margin,
                      codes, phiT, halfT, LM, Mp, Mi, Mx, K};
    pwa_output out = {Z, mids, regular, cap_nodes, *n_nodes, node_j, node_s, node_z, cap_events, *n_events,
                      ev_contact, ev_before, ev_after, ev_tau};
    int nL = 4 * nc, j = *j_io, mi = find_mode(&pr, mode), st = PWA_DONE, have_start = 0;
    double z1[MAXN], zm[MAXN], L0[4 * MAXC], L1[4 * MAXC], D0[4 * MAXC], D1[4 * MAXC];
    double z_save[MAXN];
    int mode_save[MAXC], m1[MAXC];
    if (mi < 0) { *need = mode_code(mode, nc); return PWA_NEED_MODE; }
    while (j < nb) {
        int nodes0 = out.n_nodes, events0 = out.n_events;
        long ev = 0;
        int examine = last >= 0 && j == nb - 1;
        if (!examine) {
            matvec_t(phiT[mi], z, z1, N);
            if (nc) {
                if (!have_start) { matvec(L, z, L0, nL, N); matvec(LM[mi], z, D0, nL, N); have_start = 1; }
                matvec(L, z1, L1, nL, N);
                matvec(LM[mi], z1, D1, nL, N);
                classify(L1, nc, m1);
                examine = memcmp(m1, mode, sizeof(int) * nc) != 0 || suspect(&pr, L0, L1, D0, D1);
            }
            if (!examine) {
                matvec_t(halfT[mi], z, zm, N);
                memcpy(mids + (size_t)j * N, zm, sizeof(double) * N);
                memcpy(Z + (size_t)j * N, z1, sizeof(double) * N);
                regular[j] = 1;
                memcpy(z, z1, sizeof(double) * N);
                if (nc) { memcpy(L0, L1, sizeof(double) * nL); memcpy(D0, D1, sizeof(double) * nL); }
                j++;
                continue;
            }
            counters[0]++;
        }
        memcpy(z_save, z, sizeof(double) * N);
        memcpy(mode_save, mode, sizeof(int) * nc);
        st = in_step(&pr, &out, &mi, mode, z, (last >= 0 && j == nb - 1) ? last : dt, j, j * dt, &ev,
                     need, chatter_t, chatter_contact);
        if (st != PWA_DONE) {
            if (st != PWA_CHATTER) {
                /* undo the step: it is taken again once Python has grown the table or the buffers */
                memcpy(z, z_save, sizeof(double) * N);
                memcpy(mode, mode_save, sizeof(int) * nc);
                out.n_nodes = nodes0;
                out.n_events = events0;
                if (!(last >= 0 && j == nb - 1)) counters[0]--;
            }
            break;
        }
        counters[1] += ev;
        memcpy(Z + (size_t)j * N, z, sizeof(double) * N);
        have_start = 0;
        j++;
    }
    *j_io = j;
    *n_nodes = out.n_nodes;
    *n_events = out.n_events;
    return st;
}
