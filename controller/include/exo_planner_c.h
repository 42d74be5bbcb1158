/* exo_planner_c: the C ABI of the exo-lbd planner runtime (any language that calls C calls it;
 * pipeline/planner/native.py is the Python binding over it). Same semantics as exo_planner.h:
 * a loaded planner is immutable and may be shared between threads, each with its own workspace.
 * Every function returns an exo::Status code (0 = ok, 5 = integrity, ...; docs/artifact.md). */
#ifndef EXO_PLANNER_C_H
#define EXO_PLANNER_C_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

typedef struct exo_planner exo_planner;
typedef struct exo_workspace exo_workspace;

/* Version of this ABI; a binding checks it before any other call. */
#define EXO_PLANNER_ABI_VERSION 1
int exo_planner_abi_version(void);

/* Verify and load the description in `dir`. On failure *out is NULL and `error` (if not NULL,
 * `error_size` bytes) holds a NUL-terminated message naming the file, key or array. */
int exo_planner_open(const char* dir, exo_planner** out, char* error, size_t error_size);
void exo_planner_close(exo_planner* planner);

int64_t exo_planner_t_max(const exo_planner* planner);
int64_t exo_planner_n_subtasks(const exo_planner* planner);
double exo_planner_dt_s(const exo_planner* planner);

exo_workspace* exo_workspace_new(const exo_planner* planner);
void exo_workspace_free(exo_workspace* workspace);

/* Plan `batch` requests, one after the other. Inputs row-major: subtask_index (B), context
 * (B, 6) [m], arm_lengths (B, 2) [m], q_start (B, 5) [rad], qd_start (B, 5) [rad/s]. Outputs:
 * q, qd (B, T, 5) with T = exo_planner_t_max, n_valid (B), status (B). A refused row is NaN with
 * n_valid 0 and its status word says why. */
int exo_plan_batch(const exo_planner* planner, exo_workspace* workspace, int64_t batch,
                   const int64_t* subtask_index, const double* context, const double* arm_lengths,
                   const double* q_start, const double* qd_start, double* q, double* qd,
                   int64_t* n_valid, int64_t* status);

/* One line naming every reason, the joint and the sample of a status word (NUL-terminated,
 * cut to `size`). Returns the length it needed. */
size_t exo_planner_describe_status(const exo_planner* planner, int64_t status, char* out,
                                   size_t size);

#ifdef __cplusplus
}
#endif

#endif
