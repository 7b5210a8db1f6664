/*
 * A stage integrated by the system's SUNDIALS CVODES (>= 6), called from C: the
 * right-hand side and its sparse Jacobian are the CasADi-generated C functions
 * dct_rhs and dct_jac compiled into the same library (dctctrl/sundials.py), so no
 * CasADi call (and no clock reading of CasADi's) is made per step.
 *
 * State y = [x; q]: the stage states and its energy quadratures, integrated
 * together under one error control. Time runs from 0 (the stage's chunk start,
 * passed in p). Linear solver: KLU on the Jacobian's sparsity, its diagonal included.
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

typedef struct {
    SUNContext ctx;
    void* cvode;
    N_Vector y;
    SUNMatrix A;
    SUNLinearSolver LS;
    int n, nnz, np;
    double* p;
    const dct_int* sp; /* [nrow, ncol, colind[ncol + 1], row[nnz]] */
    const double** arg;
    double** res;
    dct_int* iw;
    double* w;
    int ready; /* CVodeInit done */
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

void dct_free(void* mem) {
    dct_mem* m = (dct_mem*)mem;
    if (!m) return;
    if (m->cvode) CVodeFree(&m->cvode);
    if (m->LS) SUNLinSolFree(m->LS);
    if (m->A) SUNMatDestroy(m->A);
    if (m->y) N_VDestroy(m->y);
    if (m->ctx) SUNContext_Free(&m->ctx);
    free(m->p); free(m->arg); free(m->res); free(m->iw); free(m->w);
    free(m);
}

/* A solver for n states (states and quadratures) and np parameters; NULL on failure. */
void* dct_create(int n, int np, double rtol, double atol, long max_steps) {
    dct_int sz_arg[2], sz_res[2], sz_iw[2], sz_w[2];
    dct_mem* m = (dct_mem*)calloc(1, sizeof(dct_mem));
    if (!m) return NULL;
    m->n = n;
    m->np = np;
    m->sp = dct_jac_sparsity_out(0);
    m->nnz = (int)m->sp[2 + n];
    dct_rhs_work(&sz_arg[0], &sz_res[0], &sz_iw[0], &sz_w[0]);
    dct_jac_work(&sz_arg[1], &sz_res[1], &sz_iw[1], &sz_w[1]);
    m->arg = (const double**)calloc(sz_arg[0] > sz_arg[1] ? sz_arg[0] : sz_arg[1], sizeof(double*));
    m->res = (double**)calloc(sz_res[0] > sz_res[1] ? sz_res[0] : sz_res[1], sizeof(double*));
    m->iw = (dct_int*)calloc((sz_iw[0] > sz_iw[1] ? sz_iw[0] : sz_iw[1]) + 1, sizeof(dct_int));
    m->w = (double*)calloc((sz_w[0] > sz_w[1] ? sz_w[0] : sz_w[1]) + 1, sizeof(double));
    m->p = (double*)calloc(np + 1, sizeof(double));
    if (!m->arg || !m->res || !m->iw || !m->w || !m->p || SUNContext_Create(NULL, &m->ctx)) goto fail;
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
    long v;
    int flag = 0;
    memcpy(m->p, p, sizeof(double) * m->np);
    memcpy(N_VGetArrayPointer(m->y), y0, sizeof(double) * m->n);
    if (CVodeReInit(m->cvode, 0.0, m->y)) return -100;
    for (int j = 0; j < nb; j++) {
        flag = CVode(m->cvode, dt * (j + 1), m->y, &t, CV_NORMAL);
        if (flag < 0) break;
        memcpy(out + (size_t)j * m->n, N_VGetArrayPointer(m->y), sizeof(double) * m->n);
    }
    CVodeGetNumSteps(m->cvode, &v); stats[0] = v;
    CVodeGetNumRhsEvals(m->cvode, &v); stats[1] = v;
    CVodeGetNumJacEvals(m->cvode, &v); stats[2] = v;
    CVodeGetNumLinSolvSetups(m->cvode, &v); stats[3] = v;
    CVodeGetNumNonlinSolvIters(m->cvode, &v); stats[4] = v;
    CVodeGetNumErrTestFails(m->cvode, &v); stats[5] = v;
    *t_fail = t;
    return flag < 0 ? flag : 0;
}
