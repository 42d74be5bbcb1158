// DMP rollout by the exact recurrence of the integrator the pipeline uses.
//
// pipeline.core.dmp.linear_rollout_maps integrates the transformation system
//   q'' = -alpha_q beta_q q - alpha_q q' + u(s),  u = alpha_q beta_q g + k sum_i phi_i(x(s)) w_i
// (s = t / tau; the zero-start term and the settle tail as there) with RK4 at `substeps` steps
// per controller sample. RK4 on a linear system is itself linear: one sample step is
//   y[k] = Phi y[k-1] + sum_c Gamma[k][c] coeff_c,      y = (q, q')
// with Phi the 2x2 step of the spring-damper and Gamma[k][c] the response over that step to a
// unit coefficient c, which is nonzero only for the kernels active near s_k. The runtime builds
// Phi and Gamma at load from the description's kernels and constants (exactly the RK4 stages the
// pipeline evaluates), and a plan costs a few multiply-adds per sample instead of a dense map.
//
// Split as the range guard needs it: the base (responses to q_start, the goal and the start
// velocity; dense tables, the same for every weight) and the forcing term (the kernels, by the
// recurrence). The plan is base + lambda * forcing, lambda per joint (the range guard).
#pragma once

#include <cstddef>
#include <cstdint>
#include <vector>

namespace exo {

struct JointRollout {
  std::int64_t n_valid = 0;
  int n_kernels = 0;
  // Base responses for k < n_valid: rows A, B, E (positions), dA, dB, dE (velocities per unit
  // s), then the same six of eq. 1 as printed (no zero-start term: the start-velocity guard
  // scales between the two), each n_valid long, row-major (12, n_valid).
  const double* base = nullptr;
  double phi[4] = {1, 0, 0, 1};  // Phi of one sample step, row-major (q, q') <- (q, q')
  // Kernel i is active (nonzero input) on steps [kernel_first[i], + kernel_count[i]); its (q, q')
  // gains over those steps at gain_q/gain_v[kernel_offset[i] ..]. The zero-start term's gain at
  // step k: fade[2 k], fade[2 k + 1].
  std::vector<std::int64_t> kernel_first, kernel_count, kernel_offset;
  std::vector<double> gain_q, gain_v, fade;
  std::vector<double> phi_start;  // kernels at s = 0 (x = 1): f(1) = phi_start . k w
  double eq1_abs_max[3] = {0, 0, 0};  // max |A|, |B|, |E| of eq. 1's rows (the guard's bound)
};

enum class Base { kZeroStart, kEq1 };

struct RolloutTables {
  std::int64_t n_subtasks = 0;
  std::vector<std::vector<double>> base_storage;  // shared between joints with equal constants
  std::vector<JointRollout> joints;               // (subtask, joint), row-major
  double max_active_kernels = 0;  // most kernels active per step, on average over a joint
  const JointRollout& at(std::int64_t subtask, int joint) const {
    return joints[std::size_t(subtask * 5 + joint)];
  }
};

struct Description;

// The tables of every (subtask, joint) of `d`.
RolloutTables build_rollout_tables(const Description& d);

// Joint `t`'s base `which` (positions, velocities per unit s), n_valid long: q0 A + g B + v0 E
// with the zero-start rows or eq. 1's as printed.
void base_response(const JointRollout& t, Base which, double q0, double goal, double v0,
                   double* out_q, double* out_v);

// Joint `t`'s zero-start base and the forcing term's per-step inputs, each n_valid long:
// force_q/force_v[k] = the forcing's increment over step k (`kw` holds n_kernels coefficients
// k * w_i). `integrate_forcing` then turns the increments into the forcing term itself.
void rollout_joint(const JointRollout& t, double q0, double goal, double v0, const double* kw,
                   double* base_q, double* base_v, double* force_q, double* force_v);

// y[k] = Phi y[k-1] + increment[k] for the five joints of one subtask at once, in place: the
// recurrence is a chain of dependent multiply-adds, so running the joints side by side keeps
// the FPU busy where one joint alone would wait on each step. force_q/force_v point at joint
// j's arrays at + j * stride.
void integrate_forcing(const JointRollout* const joints[5], std::int64_t n_valid,
                       std::int64_t stride, double* force_q, double* force_v);

}  // namespace exo
