/*
 * A stage integrated by the system's SUNDIALS CVODES (>= 6), called from C: the
 * right-hand side and its sparse Jacobian are the CasADi-generated C functions
 * dct_rhs and dct_jac compiled into the same library (dctctrl/sundials.py), so no
 * CasADi call (and no clock reading of CasADi's) is made per step.
 *
 * State y = [x; q]: the stage states and its energy quadratures, integrated
 * together under one error control. Time runs from 0 (the stage's chunk start,
 * passed in p). Linear solver: KLU on the Jacobian's sparsity, its diagonal included.
 *
 * dct_grid restarts CVODES at every call. dct_run can instead go on from where its
 * last call stopped (the same stage, state and parameters: no restart at order 1 per
 * output chunk) and stops at the first guard crossing, located by CVODES' own root
 * finding on its interpolant (dct_g, the stage's guards, each decreasing through zero
 * at its event), so no step is taken past an event.
 */
#include <stdlib.h>
#include <string.h>

#include <cvodes/cvodes.h>
#include <nvector/nvector_serial.h>
#include <sunlinsol/sunlinsol_klu.h>
#include <sunmatrix/sunmatrix_sparse.h>

/* the CasADi-generated functions (casadi_int is long long, casadi_real double) */
typedef long long int dct_int;
int dct_rhs(const double** arg, double** res, dct_int* iw, double* w, int mem);
int dct_rhs_work(dct_int* sz_arg, dct_int* sz_res, dct_int* sz_iw, dct_int* sz_w);
int dct_jac(const double** arg, double** res, dct_int* iw, double* w, int mem);
int dct_jac_work(dct_int* sz_arg, dct_int* sz_res, dct_int* sz_iw, dct_int* sz_w);
const dct_int* dct_jac_sparsity_out(dct_int i);
int dct_g(const double** arg, double** res, dct_int* iw, double* w, int mem);
int dct_g_work(dct_int* sz_arg, dct_int* sz_res, dct_int* sz_iw, dct_int* sz_w);

typedef struct {
    SUNContext ctx;
    void* cvode;
    N_Vector y;
    SUNMatrix A;
    SUNLinearSolver LS;
    int n, nnz, np, ng;
    double* p;
    int* dirs;   /* root directions: -1, a guard decreasing through zero */
    int* found;  /* CVodeGetRootInfo */
    double* dky; /* the interpolated state just past a root */
    const dct_int* sp; /* [nrow, ncol, colind[ncol + 1], row[nnz]] */
    const double** arg;
    double** res;
    dct_int* iw;
    double* w;
    int ready;    /* dct_run may go on from t_end */
    double t_end; /* where dct_run's last call ended */
} dct_mem;

static int rhs(sunrealtype t, N_Vector y, N_Vector ydot, void* user) {
    dct_mem* m = (dct_mem*)user;
    double tt = t;
    m->arg[0] = &tt;
    m->arg[1] = N_VGetArrayPointer(y);
    m->arg[2] = m->p;
    m->res[0] = N_VGetArrayPointer(ydot);
    return dct_rhs(m->arg, m->res, m->iw, m->w, 0) ? -1 : 0;
}

static int jac(sunrealtype t, N_Vector y, N_Vector fy, SUNMatrix J, void* user, N_Vector t1, N_Vector t2,
               N_Vector t3) {
    dct_mem* m = (dct_mem*)user;
    const dct_int* colind = m->sp + 2;
    const dct_int* row = colind + m->n + 1;
    sunindextype* ptr = SUNSparseMatrix_IndexPointers(J);
    sunindextype* idx = SUNSparseMatrix_IndexValues(J);
    double tt = t;
    (void)fy; (void)t1; (void)t2; (void)t3;
    if (SUNSparseMatrix_NNZ(J) < m->nnz) return -1;
    /* CVODES may have rebuilt the matrix in place: the structure is set on every call */
    for (int k = 0; k <= m->n; k++) ptr[k] = (sunindextype)colind[k];
    for (int k = 0; k < m->nnz; k++) idx[k] = (sunindextype)row[k];
    m->arg[0] = &tt;
    m->arg[1] = N_VGetArrayPointer(y);
    m->arg[2] = m->p;
    m->res[0] = SUNSparseMatrix_Data(J);
    return dct_jac(m->arg, m->res, m->iw, m->w, 0) ? -1 : 0;
}

static int roots(sunrealtype t, N_Vector y, sunrealtype* gout, void* user) {
    dct_mem* m = (dct_mem*)user;
    double tt = t;
    m->arg[0] = &tt;
    m->arg[1] = N_VGetArrayPointer(y);
    m->arg[2] = m->p;
    m->res[0] = gout;
    return dct_g(m->arg, m->res, m->iw, m->w, 0) ? -1 : 0;
}

void dct_free(void* mem) {
    dct_mem* m = (dct_mem*)mem;
    if (!m) return;
    if (m->cvode) CVodeFree(&m->cvode);
    if (m->LS) SUNLinSolFree(m->LS);
    if (m->A) SUNMatDestroy(m->A);
    if (m->y) N_VDestroy(m->y);
    if (m->ctx) SUNContext_Free(&m->ctx);
    free(m->p); free(m->arg); free(m->res); free(m->iw); free(m->w);
    free(m->dirs); free(m->found); free(m->dky);
    free(m);
}

static dct_int most(const dct_int* v) { return v[0] > v[1] ? (v[0] > v[2] ? v[0] : v[2]) : (v[1] > v[2] ? v[1] : v[2]); }

/* A solver for n states (states and quadratures), np parameters and ng guards; NULL on failure. */
void* dct_create(int n, int np, int ng, double rtol, double atol, long max_steps) {
    dct_int sz_arg[3], sz_res[3], sz_iw[3], sz_w[3];
    dct_mem* m = (dct_mem*)calloc(1, sizeof(dct_mem));
    if (!m) return NULL;
    m->n = n;
    m->np = np;
    m->ng = ng;
    m->sp = dct_jac_sparsity_out(0);
    m->nnz = (int)m->sp[2 + n];
    dct_rhs_work(&sz_arg[0], &sz_res[0], &sz_iw[0], &sz_w[0]);
    dct_jac_work(&sz_arg[1], &sz_res[1], &sz_iw[1], &sz_w[1]);
    dct_g_work(&sz_arg[2], &sz_res[2], &sz_iw[2], &sz_w[2]);
    m->arg = (const double**)calloc(most(sz_arg), sizeof(double*));
    m->res = (double**)calloc(most(sz_res), sizeof(double*));
    m->iw = (dct_int*)calloc(most(sz_iw) + 1, sizeof(dct_int));
    m->w = (double*)calloc(most(sz_w) + 1, sizeof(double));
    m->p = (double*)calloc(np + 1, sizeof(double));
    m->dirs = (int*)calloc(ng + 1, sizeof(int));
    m->found = (int*)calloc(ng + 1, sizeof(int));
    m->dky = (double*)calloc(n, sizeof(double));
    if (!m->arg || !m->res || !m->iw || !m->w || !m->p || !m->dirs || !m->found || !m->dky
        || SUNContext_Create(NULL, &m->ctx)) goto fail;
    for (int i = 0; i < ng; i++) m->dirs[i] = -1;
    m->y = N_VNew_Serial(n, m->ctx);
    m->A = SUNSparseMatrix(n, n, m->nnz, CSC_MAT, m->ctx);
    if (!m->y || !m->A) goto fail;
    m->LS = SUNLinSol_KLU(m->y, m->A, m->ctx);
    m->cvode = CVodeCreate(CV_BDF, m->ctx);
    if (!m->LS || !m->cvode) goto fail;
    N_VConst(0.0, m->y);
    if (CVodeInit(m->cvode, rhs, 0.0, m->y) || CVodeSStolerances(m->cvode, rtol, atol)
        || CVodeSetUserData(m->cvode, m) || CVodeSetMaxNumSteps(m->cvode, max_steps)
        || CVodeSetLinearSolver(m->cvode, m->LS, m->A) || CVodeSetJacFn(m->cvode, jac))
        goto fail;
    return m;
fail:
    dct_free(m);
    return NULL;
}

static void counters(dct_mem* m, long* stats) {
    long v;
    CVodeGetNumSteps(m->cvode, &v); stats[0] = v;
    CVodeGetNumRhsEvals(m->cvode, &v); stats[1] = v;
    CVodeGetNumJacEvals(m->cvode, &v); stats[2] = v;
    CVodeGetNumLinSolvSetups(m->cvode, &v); stats[3] = v;
    CVodeGetNumNonlinSolvIters(m->cvode, &v); stats[4] = v;
    CVodeGetNumErrTestFails(m->cvode, &v); stats[5] = v;
}

/*
 * From y0 at t = 0 with parameters p, the state at t = dt, 2 dt, ..., nb dt into out
 * (n x nb, column-major). stats (6): steps, rhs evaluations, Jacobian evaluations,
 * linear setups, Newton iterations, error-test failures of this call. Returns 0, or
 * CVODES' flag (negative) with *t_fail the time it reached.
 */
int dct_grid(void* mem, const double* y0, const double* p, int nb, double dt, double* out, long* stats,
             double* t_fail) {
    dct_mem* m = (dct_mem*)mem;
    sunrealtype t = 0.0;
    int flag = 0;
    memcpy(m->p, p, sizeof(double) * m->np);
    memcpy(N_VGetArrayPointer(m->y), y0, sizeof(double) * m->n);
    /* no root finding, and a stop time of an earlier dct_run (it outlives CVodeReInit) out of the way */
    if (CVodeReInit(m->cvode, 0.0, m->y) || CVodeRootInit(m->cvode, 0, NULL) || CVodeSetStopTime(m->cvode, 1e300))
        return -100;
    m->ready = 0; /* dct_run cannot go on from here */
    for (int j = 0; j < nb; j++) {
        flag = CVode(m->cvode, dt * (j + 1), m->y, &t, CV_NORMAL);
        if (flag < 0) break;
        memcpy(out + (size_t)j * m->n, N_VGetArrayPointer(m->y), sizeof(double) * m->n);
    }
    counters(m, stats);
    *t_fail = t;
    return flag < 0 ? flag : 0;
}

/*
 * Up to the output times tout[0 .. nb-1] (increasing, from the call's start), each
 * sample's state into out (n x nb, column-major), stopping at the first guard that
 * decreases through zero. restart: start anew from y0 at time 0 with parameters p;
 * otherwise go on from the end of the last call of dct_run (y0 and p are not read;
 * the call's times count from that end). CVODES may step past tout[nb-1] and
 * interpolate back (its root search stops at each tout), unless the call ends at a
 * profile breakpoint t_break (NaN: none), where the right-hand side jumps or kinks:
 * then no step goes past it, and the next call starts anew.
 *
 * Returns 0 and sets *done to the samples written and *which to the guard that fired
 * (-1: none): then info[0] is the zero's time from the call's start and yroot the
 * state interpolated at info[1] = info[0] + eps (just past the zero; info[0] itself
 * if CVODES' last step ended before that). On failure, CVODES' flag
 * (negative) and info[0] the time from the call's start it reached. stats as dct_grid's
 * (for the calls since the last restart).
 */
int dct_run(void* mem, int restart, const double* y0, const double* p, int nb, const double* tout, double eps,
            double t_break, double* out, double* yroot, long* stats, double* info, int* done, int* which) {
    dct_mem* m = (dct_mem*)mem;
    sunrealtype t = 0.0;
    int flag = 0;
    *done = 0;
    *which = -1;
    if (restart || !m->ready) {
        memcpy(m->p, p, sizeof(double) * m->np);
        memcpy(N_VGetArrayPointer(m->y), y0, sizeof(double) * m->n);
        if (CVodeReInit(m->cvode, 0.0, m->y) || CVodeRootInit(m->cvode, m->ng, roots)) return -100;
        if (m->ng && CVodeSetRootDirection(m->cvode, m->dirs)) return -100;
        CVodeSetNoInactiveRootWarn(m->cvode);
        /* a stop time of an earlier call outlives CVodeReInit: move it out of the way */
        if (CVodeSetStopTime(m->cvode, 1e300)) return -100;
        m->t_end = 0.0;
        m->ready = 1;
    }
    double t0 = m->t_end;
    if (t_break == t_break) {
        /* the call ends at a profile breakpoint t_break [s, the stage functions' clock, p[np - 1] + t]: no
           evaluation may read the next segment, whose value the breakpoint itself already takes */
        double origin = m->p[m->np - 1], ts = t_break - origin;
        while (origin + ts >= t_break) ts = nextafter(ts, -INFINITY);
        if (CVodeSetStopTime(m->cvode, ts)) return -100;
    }
    for (int j = 0; j < nb; j++) {
        flag = CVode(m->cvode, t0 + tout[j], m->y, &t, CV_NORMAL);
        if (flag < 0) break;
        if (flag == CV_ROOT_RETURN) {
            CVodeGetRootInfo(m->cvode, m->found);
            for (int i = 0; i < m->ng; i++)
                if (m->found[i]) { *which = i; break; }
            N_Vector d = N_VMake_Serial(m->n, m->dky, m->ctx);
            sunrealtype tn;
            CVodeGetCurrentTime(m->cvode, &tn);
            /* just past the zero, within the step CVODES took (else the zero itself) */
            double te = t + eps <= tn ? t + eps : t;
            if (!d || CVodeGetDky(m->cvode, te, 0, d)) flag = -101;
            else memcpy(yroot, m->dky, sizeof(double) * m->n);
            if (d) N_VDestroy(d);
            info[0] = t - t0;
            info[1] = te - t0;
            m->ready = 0; /* the stage ends here */
            break;
        }
        memcpy(out + (size_t)j * m->n, N_VGetArrayPointer(m->y), sizeof(double) * m->n);
        *done = j + 1;
        if (flag == CV_TSTOP_RETURN) break; /* the breakpoint's sample, a rounding short of it */
    }
    if (t_break == t_break) m->ready = 0; /* the next segment starts anew */
    counters(m, stats);
    if (flag < 0) {
        info[0] = t - t0;
        m->ready = 0;
        return flag;
    }
    m->t_end = t0 + tout[nb - 1];
    return 0;
}
