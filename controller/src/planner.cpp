// exo::Planner: networks -> anthropometry adaptation -> rollout -> safety envelope, one request
// at a time, exactly as pipeline.planner (Planner + SafePlanner) computes them in batches.
#include <nlohmann/json.hpp>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstring>
#include <limits>

#include "adaptation.h"
#include "description.h"
#include "dynamics.h"
#include "exo_planner.h"
#include "rollout.h"
#include "sha256.h"

namespace exo {

namespace {

// Status word layout (docs/artifact.md "Status word"); the bit names come from the manifest.
constexpr std::int64_t kReasonMask = 0xFFFF;
constexpr int kJointShift = 16, kSampleShift = 20;
constexpr std::int64_t kNoJoint = 15;
constexpr std::int64_t kNonFinite = 1, kUnknownSubtask = 2, kOutsideWorkspace = 4,
                       kPaddingNotZero = 8, kArmOutOfRange = 16, kStartFar = 32,
                       kPositionOut = 64, kVelocityOver = 128, kStartMismatch = 256,
                       kNotAtRest = 512, kAccelerationOver = 1024, kTorqueOver = 2048,
                       kUnreachable = 4096;

// The per-sample loops: baseline x86-64 code plus an x86-64-v3 clone glibc picks where the
// CPU has AVX2 (-ffp-contract=off keeps both clones' arithmetic the same).
#if defined(__x86_64__) && !defined(__SANITIZE_ADDRESS__)
#define EXO_HOT __attribute__((target_clones("arch=x86-64-v3", "default")))
#else
#define EXO_HOT
#endif

// First t < n with x[t] outside [lo, hi] (NaN is outside), else n: a branch-free scan that
// vectorises, and the scalar search only when something is outside.
EXO_HOT std::int64_t first_outside(const double* __restrict x, std::int64_t n, double lo,
                                   double hi) {
  int bad = 0;
  for (std::int64_t t = 0; t < n; ++t) bad |= !(x[t] >= lo && x[t] <= hi);
  if (!bad) return n;
  for (std::int64_t t = 0; t < n; ++t) {
    if (!(x[t] >= lo && x[t] <= hi)) return t;
  }
  return n;
}

// The largest scale in [0, 1] of `part` that keeps `fixed + scale * part` inside [lo, hi] at
// every sample (pipeline.planner.adaptation.range_scale). Only samples whose ratio room / f is
// below 1 can set the clamped minimum, and room / f < 1 exactly where room < f (f > 0) or
// room > f (f < 0), IEEE division being monotonic: so a vectorised scan finds whether any
// sample binds, and the divisions run only then, with the same result.
EXO_HOT double range_scale(const double* __restrict fixed, const double* __restrict part,
                           std::int64_t n, double lo, double hi) {
  int binds = 0;
  for (std::int64_t t = 0; t < n; ++t) {
    const double f = part[t];
    const double room = (f > 0) ? hi - fixed[t] : lo - fixed[t];
    binds |= (f > 0 && room < f) || (f < 0 && room > f);
  }
  if (!binds) return 1.0;
  double least = 1.0;
  for (std::int64_t t = 0; t < n; ++t) {
    const double f = part[t];
    const double room = (f > 0) ? hi - fixed[t] : lo - fixed[t];
    if ((f > 0 && room < f) || (f < 0 && room > f)) least = std::min(least, room / f);
  }
  return std::max(least, 0.0);
}

// Whether the zero-start base `bq` of joint `t` keeps inside [lo, hi] by a margin that makes the
// start guard's mu exactly 1 without eq. 1's base E1: range_scale(E1, fl(bq - E1)) binds only
// where fl(hi - E1) < fl(bq - E1) (or the same at lo), and the two roundings together move that
// comparison by at most 4 eps (|hi| + |bq| + 2 |E1|), with |E1| bounded by |q0| max|A1| +
// |g| max|B1| + |v0| max|E1 row| (eq1_abs_max). The margin is 1e-12 of that magnitude, ~2,000
// times the rounding. A non-finite bound or base fails the test (then mu is computed).
bool inside_by_rounding_margin(const JointRollout& t, double q0, double goal, double v0,
                               const double* bq, std::int64_t nv, double lo, double hi) {
  const double eq_bound = std::fabs(q0) * t.eq1_abs_max[0] + std::fabs(goal) * t.eq1_abs_max[1]
                          + std::fabs(v0) * t.eq1_abs_max[2];
  const double lo_f = std::isfinite(lo) ? std::fabs(lo) : 0.0;
  const double hi_f = std::isfinite(hi) ? std::fabs(hi) : 0.0;
  const double margin = 1e-12 * (1.0 + 2.0 * eq_bound + 2.0 * std::max(lo_f, hi_f));
  if (!std::isfinite(margin)) return false;
  return first_outside(bq, nv, lo + margin, hi - margin) == nv;
}

// The joint-major (5, T) plan into the caller's sample-major (T, 5) outputs, samples from n
// on held (positions) and at rest (velocities). Sample by sample: the stores stay contiguous
// and the five joints' rows are read as five sequential streams.
EXO_HOT void write_sample_major(const double* __restrict q, const double* __restrict qd,
                                std::int64_t n, std::int64_t T, double* __restrict q_out,
                                double* __restrict qd_out) {
  static_assert(kJoints == 5, "write_sample_major reads the five joints' rows by name");
  const double *q0 = q, *q1 = q + T, *q2 = q + 2 * T, *q3 = q + 3 * T, *q4 = q + 4 * T;
  const double *v0 = qd, *v1 = qd + T, *v2 = qd + 2 * T, *v3 = qd + 3 * T, *v4 = qd + 4 * T;
  for (std::int64_t t = 0; t < n; ++t) {
    double* qo = q_out + t * kJoints;
    double* vo = qd_out + t * kJoints;
    qo[0] = q0[t]; qo[1] = q1[t]; qo[2] = q2[t]; qo[3] = q3[t]; qo[4] = q4[t];
    vo[0] = v0[t]; vo[1] = v1[t]; vo[2] = v2[t]; vo[3] = v3[t]; vo[4] = v4[t];
  }
  const double last[kJoints] = {q0[n - 1], q1[n - 1], q2[n - 1], q3[n - 1], q4[n - 1]};
  for (std::int64_t t = n; t < T; ++t) {
    for (int j = 0; j < kJoints; ++j) {
      q_out[t * kJoints + j] = last[j];
      qd_out[t * kJoints + j] = 0.0;
    }
  }
}

// q = base + lambda forcing, qd = (base' + lambda forcing') / tau (as a multiply). Returns
// whether some q leaves [q_lo, q_hi] (bit 0) or some qd leaves [-qd_max, qd_max] (bit 1), NaN
// being outside, so the per-sample range and velocity checks search only where one fails.
EXO_HOT int combine(const double* __restrict bq, const double* __restrict bv,
                    const double* __restrict fq, const double* __restrict fv, std::int64_t n,
                    double lambda, double per_tau, double q_lo, double q_hi, double qd_max,
                    double* __restrict q, double* __restrict qd) {
  int q_bad = 0, qd_bad = 0;
  for (std::int64_t t = 0; t < n; ++t) {
    const double qt = bq[t] + fq[t] * lambda;
    const double vt = (bv[t] + fv[t] * lambda) * per_tau;
    q[t] = qt;
    qd[t] = vt;
    q_bad |= !(qt >= q_lo && qt <= q_hi);
    qd_bad |= !(vt >= -qd_max && vt <= qd_max);
  }
  return q_bad | (qd_bad << 1);
}

double elapsed_us(std::chrono::steady_clock::time_point since) {
  return std::chrono::duration<double, std::micro>(std::chrono::steady_clock::now() - since)
      .count();
}

}  // namespace

struct Planner::Impl {
  Description d;
  RolloutTables rollout;
  AdaptationModel adaptation;
  std::vector<double> swivel_table;  // the uniform swivel candidates' cos/sin, built at load
  DeviceModel device;
  std::int64_t S = 0, O = 0, F = 0, T = 0;
  double q_low[5], q_high[5], qd_max[5], qdd_max[5], torque_max[5];  // tolerance included
};

struct Workspace::Buffers {
  std::vector<double> adaptation_scratch, weights, kw;
  // Joint-major (5, T): the plan's two parts, then q, qd, qdd, torque.
  std::vector<double> base_q, base_v, eq1_q, eq1_v, force_q, force_v, q, qd, qdd, tau;
};

Workspace::Workspace(const Planner& planner) : buffers_(new Buffers), owner_(planner.impl()) {
  const Planner::Impl* p = planner.impl();
  if (!p) return;
  const std::size_t n = std::size_t(5 * p->T);
  buffers_->adaptation_scratch.assign(adaptation_scratch_doubles(p->adaptation), 0.0);
  buffers_->weights.assign(std::size_t(5 * (p->O - 1)), 0.0);
  buffers_->kw.assign(std::size_t(p->O), 0.0);
  for (auto* v : {&buffers_->base_q, &buffers_->base_v, &buffers_->eq1_q, &buffers_->eq1_v,
                  &buffers_->force_q, &buffers_->force_v,
                  &buffers_->q, &buffers_->qd, &buffers_->qdd, &buffers_->tau}) {
    v->assign(n, 0.0);
  }
}
Workspace::~Workspace() = default;

void Trajectory::reserve(const Planner& planner) {
  q.reserve(std::size_t(planner.t_max() * kJoints));
  qd.reserve(std::size_t(planner.t_max() * kJoints));
}

const char* status_name(Status s) {
  switch (s) {
    case Status::kOk: return "ok";
    case Status::kRuntimeError: return "runtime_error";
    case Status::kUsage: return "usage";
    case Status::kRefused: return "refused";
    case Status::kBadInput: return "bad_input";
    case Status::kIntegrity: return "integrity";
    case Status::kNotOpen: return "not_open";
  }
  return "unknown";
}

Planner::Planner() = default;
Planner::~Planner() = default;

bool Planner::is_open() const { return impl_ != nullptr; }

Status Planner::open(const std::string& dir, std::string* error) {
  impl_.reset();
  std::unique_ptr<Impl> p;
  try {
    p.reset(new Impl);
    LoadFailure failure = LoadFailure::kNone;
    if (!load_description(dir, &p->d, error, &failure)) return Status::kIntegrity;
    const Description& d = p->d;
    p->S = d.dims.at("S");
    p->O = d.dims.at("O");
    p->F = d.dims.at("F");
    p->T = d.t_max;
    p->rollout = build_rollout_tables(d);
    AdaptationModel& a = p->adaptation;
    a.n_subtasks = int(p->S);
    a.hidden = int(d.dims.at("M"));
    a.n_out = int(p->O);
    a.W1 = d.f("W1"); a.b1 = d.f("b1"); a.W2 = d.f("W2"); a.b2 = d.f("b2");
    a.x_mean = d.f("x_mean"); a.x_std = d.f("x_std");
    a.y_mean = d.f("y_mean"); a.y_std = d.f("y_std");
    a.target_sel = d.f("target_sel"); a.target_off = d.f("target_off");
    a.adapt = d.f("adapt"); a.palm_dir = d.f("palm_dir"); a.palm_fix = d.f("palm_fix");
    a.palm_axis = d.f("palm_axis");
    for (int j = 0; j < 5; ++j) {
      a.limits[j][0] = d.f("limits")[2 * j];
      a.limits[j][1] = d.f("limits")[2 * j + 1];
      a.rest_q[j] = d.f("rest_q")[j];
    }
    a.has_rest = d.has_rest;
    a.loops = d.loops;
    a.swivel_grid = d.swivel_grid;
    a.swivel_levels = d.swivel_levels;
    a.swivel_points = d.swivel_points;
    a.reach_tolerance_m = d.reach_tolerance_m;
    a.tie_rad = d.tie_rad;
    a.orientation_slack_rad = d.orientation_slack_rad;
    a.singular_steps = d.singular_steps;
    a.singular_first_rad = d.singular_first_rad;
    a.singular_last_rad = d.singular_last_rad;
    a.singular_cell_floor_rad = d.singular_cell_floor_rad;
    if (const char* bad = check_adaptation_model(a)) {
      if (error) *error = std::string(dir) + ": the adaptation settings: " + bad;
      return Status::kIntegrity;
    }
    p->swivel_table.assign(swivel_table_doubles(a), 0.0);
    fill_swivel_table(a, p->swivel_table.data());
    a.swivel_table = p->swivel_table.data();
    DeviceModel& m = p->device;
    for (int j = 0; j < 5; ++j) {
      m.exo_mass[j] = d.f("device.exo_mass")[j];
      m.exo_com_fraction[j] = d.f("device.exo_com_fraction")[j];
      for (int k = 0; k < 3; ++k) {
        m.exo_com_offset[j][k] = d.f("device.exo_com_offset")[3 * j + k];
        m.exo_inertia_diag[j][k] = d.f("device.exo_inertia_diag")[3 * j + k];
      }
    }
    for (int s = 0; s < 3; ++s) {
      m.segment_mass_fraction[s] = d.f("device.segment_mass_fraction")[s];
      m.segment_com_fraction[s] = d.f("device.segment_com_fraction")[s];
      for (int k = 0; k < 3; ++k) m.segment_gyration[s][k] = d.f("device.segment_gyration")[3 * s + k];
    }
    m.hand_length_ratio = d.f("device.hand_length_ratio")[0];
    m.body_mass_kg = d.f("device.body_mass_kg")[0];
    m.gravity = d.f("device.gravity")[0];
    const double tol = d.tolerance;
    for (int j = 0; j < 5; ++j) {
      p->q_low[j] = d.f("q_low")[j] - tol;
      p->q_high[j] = d.f("q_high")[j] + tol;
      p->qd_max[j] = d.f("qd_max")[j] + tol;
      p->qdd_max[j] = d.f("qdd_max")[j] + tol;
      p->torque_max[j] = d.f("torque_max")[j] + tol;
    }
  } catch (const std::exception& ex) {
    if (error) *error = std::string("open ") + dir + ": " + ex.what();
    return Status::kRuntimeError;
  }
  impl_ = std::move(p);
  return Status::kOk;
}

Status Planner::plan(const Request& r, Workspace* ws, Trajectory* out, std::string* error) const {
  if (!out) {
    if (error) *error = "plan: null trajectory";
    return Status::kBadInput;
  }
  out->q.clear();
  out->qd.clear();
  out->n_valid = 0;
  out->status = 0;
  if (!impl_) {
    if (error) *error = "plan: the planner is not open";
    return Status::kNotOpen;
  }
  out->dt_s = impl_->d.dt_s;
  // The plan lands in the trajectory's own storage (t_max x 5 once reserved), then is cut to
  // n_valid samples: no copy, and no allocation when reserve() was called.
  const std::size_t full = std::size_t(impl_->T * kJoints);
  out->q.resize(full);
  out->qd.resize(full);
  std::int64_t n_valid = 0, status = 0;
  Status s = plan_into(r, ws, out->q.data(), out->qd.data(), &n_valid, &status);
  out->status = status;
  if (s != Status::kOk || status != 0) {
    out->q.clear();
    out->qd.clear();
    if (s == Status::kOk) s = Status::kRefused;
    if (s == Status::kBadInput && error) *error = "plan: workspace missing or of another planner";
    return s;
  }
  out->n_valid = n_valid;
  out->q.resize(std::size_t(n_valid * kJoints));
  out->qd.resize(std::size_t(n_valid * kJoints));
  return Status::kOk;
}

Status Planner::plan_into(const Request& r, Workspace* ws, double* q_out, double* qd_out,
                          std::int64_t* n_valid_out, std::int64_t* status_out,
                          PartTimes* times) const {
  if (!impl_) return Status::kNotOpen;
  if (!ws || ws->owner() != impl_.get() || !q_out || !qd_out || !n_valid_out || !status_out) {
    return Status::kBadInput;
  }
  const Impl& p = *impl_;
  const Description& d = p.d;
  Workspace::Buffers& b = *ws->buffers();
  const std::int64_t T = p.T;
  auto t0 = std::chrono::steady_clock::now();

  // Inputs: a non-finite number or an unknown subtask is reported alone (SafePlanner).
  bool finite = true;
  for (double v : r.context) finite &= std::isfinite(v);
  for (double v : r.arm_lengths) finite &= std::isfinite(v);
  for (double v : r.q_start) finite &= std::isfinite(v);
  for (double v : r.qd_start) finite &= std::isfinite(v);
  const bool known = r.subtask_index >= 0 && r.subtask_index < p.S;
  const std::int64_t input_bits = (finite ? 0 : kNonFinite) | (known ? 0 : kUnknownSubtask);
  auto refuse = [&](std::int64_t status) {
    const double nan = std::numeric_limits<double>::quiet_NaN();
    std::fill(q_out, q_out + T * kJoints, nan);
    std::fill(qd_out, qd_out + T * kJoints, nan);
    *n_valid_out = 0;
    *status_out = status;
    return Status::kOk;
  };
  if (input_bits) return refuse(input_bits | (kNoJoint << kJointShift));
  const std::int64_t s = r.subtask_index;
  const double* ctx = r.context.data();
  const double* arm = r.arm_lengths.data();
  const double* q0 = r.q_start.data();
  const double* qd0 = r.qd_start.data();

  // The request against what the planner was trained for.
  std::int64_t checks = 0;
  {
    const double* used = d.f("context_used") + s * kContext;
    const double* lo = d.f("context_low") + s * kContext;
    const double* hi = d.f("context_high") + s * kContext;
    bool padding_ok = true, in_box = true, in_hull = true;
    for (int w = 0; w < kContext; ++w) {
      const bool pad = used[w] < 0.5;
      if (pad) padding_ok &= ctx[w] == 0.0;
      else in_box &= ctx[w] >= lo[w] && ctx[w] <= hi[w];
    }
    const double* normals = d.f("facet_normals") + s * p.F * kContext;
    const double* offsets = d.f("facet_offsets") + s * p.F;
    for (std::int64_t f = 0; f < p.F; ++f) {
      double dot = 0.0;
      for (int w = 0; w < kContext; ++w) dot += normals[f * kContext + w] * ctx[w];
      in_hull &= dot + offsets[f] <= d.tolerance;
    }
    bool arm_ok = true;
    for (int k = 0; k < 2; ++k) {
      arm_ok &= arm[k] >= d.f("arm_low")[k] && arm[k] <= d.f("arm_high")[k];
    }
    if (!(in_box && in_hull)) checks |= kOutsideWorkspace;
    if (!padding_ok) checks |= kPaddingNotZero;
    if (!arm_ok) checks |= kArmOutOfRange;
  }
  int box_joint = -1;
  {
    const double* lo = d.f("start_low") + s * kJoints;
    const double* hi = d.f("start_high") + s * kJoints;
    for (int j = 0; j < kJoints && box_joint < 0; ++j) {
      if (!(q0[j] >= lo[j] && q0[j] <= hi[j])) box_joint = j;
    }
    if (box_joint >= 0) checks |= kStartFar;
  }
  if (times) times->request_checks += elapsed_us(t0);
  t0 = std::chrono::steady_clock::now();

  // Networks and the anthropometry adaptation.
  double goals[kJoints];
  bool reachable = true;
  adapt_request(p.adaptation, int(s), ctx, arm, goals, b.weights.data(), &reachable,
                b.adaptation_scratch.data());
  if (!reachable) checks |= kUnreachable;
  if (times) times->networks_adaptation += elapsed_us(t0);
  t0 = std::chrono::steady_clock::now();

  // Rollout, per joint, and the range guard's lambda.
  const std::int64_t nv = d.i("n_valid")[s];
  const double tau = d.f("tau")[s];
  const int n_weights = int(p.O - 1);
  for (int j = 0; j < kJoints; ++j) {
    const JointRollout& jt = p.rollout.at(s, j);
    const bool goal_mode = d.f("goal_mode")[s * kJoints + j] > 0.5;
    const double k = goal_mode ? goals[j] - q0[j] : d.f("amplitude")[s * kJoints + j];
    const double* w = b.weights.data() + j * n_weights;
    for (int i = 0; i < jt.n_kernels; ++i) b.kw[std::size_t(i)] = k * w[i];
    double* bq = b.base_q.data() + j * T;
    double* bv = b.base_v.data() + j * T;
    double* fq = b.force_q.data() + j * T;
    double* fv = b.force_v.data() + j * T;
    rollout_joint(jt, q0[j], goals[j], qd0[j] * tau, b.kw.data(), bq, bv, fq, fv);
  }
  const JointRollout* tables[5];
  for (int j = 0; j < kJoints; ++j) tables[j] = &p.rollout.at(s, j);
  integrate_forcing(tables, nv, T, b.force_q.data(), b.force_v.data());
  const double* limits = d.f("limits");
  bool moving = false;
  for (int j = 0; j < kJoints; ++j) moving |= qd0[j] != 0.0;
  int outside[kJoints];  // per joint: bit 0 a position out of range, bit 1 a velocity over
  for (int j = 0; j < kJoints; ++j) {
    double* bq = b.base_q.data() + j * T;
    double* bv = b.base_v.data() + j * T;
    const double* fq = b.force_q.data() + j * T;
    const double* fv = b.force_v.data() + j * T;
    double lambda = 1.0;
    if (d.range_guard) {
      // The start-velocity guard first (Planner._start_guard): where the zero-start term
      // carries a moving start past the range, scale it towards eq. 1 as printed. Its mu is 1
      // (the base unchanged) wherever the base stays inside by more than the rounding of
      // range_scale's differences can move it, so eq. 1's base is only built otherwise.
      const JointRollout& jt = p.rollout.at(s, j);
      const double lo = limits[2 * j], hi = limits[2 * j + 1], v0 = qd0[j] * tau;
      if (!inside_by_rounding_margin(jt, q0[j], goals[j], v0, bq, nv, lo, hi)) {
        double* eq = b.eq1_q.data() + j * T;
        double* ev = b.eq1_v.data() + j * T;
        base_response(jt, Base::kEq1, q0[j], goals[j], v0, eq, ev);
        double* diff = b.qdd.data() + j * T;  // free until the accelerations are computed
        for (std::int64_t t = 0; t < nv; ++t) diff[t] = bq[t] - eq[t];
        const double mu = range_scale(eq, diff, nv, lo, hi);
        if (mu != 1.0) {
          for (std::int64_t t = 0; t < nv; ++t) {
            bq[t] = eq[t] + mu * (bq[t] - eq[t]);
            bv[t] = ev[t] + mu * (bv[t] - ev[t]);
          }
        }
      }
      lambda = range_scale(bq, fq, nv, limits[2 * j], limits[2 * j + 1]);
      // A replan (a moving start) keeps its velocities inside too (Planner._velocity_guard);
      // plans from rest are kept inside by the time scale.
      if (moving) {
        const double vmax = d.f("velocity_limits")[j] * tau;
        lambda = std::min(lambda, range_scale(bv, fv, nv, -vmax, vmax));
      }
    }
    double* qj = b.q.data() + j * T;
    double* vj = b.qd.data() + j * T;
    outside[j] = combine(bq, bv, fq, fv, nv, lambda, 1.0 / tau, p.q_low[j], p.q_high[j],
                         p.qd_max[j], qj, vj);
  }
  if (times) times->rollout += elapsed_us(t0);
  t0 = std::chrono::steady_clock::now();

  // Per-sample checks: the earliest failing sample (then the lowest joint) is the detail.
  std::int64_t sample_bits = 0;
  std::int64_t where = T * kJoints;  // sample * 5 + joint of the earliest failure
  auto fail_at = [&](std::int64_t t, int j, std::int64_t bit) {
    sample_bits |= bit;
    where = std::min(where, t * kJoints + j);
  };
  for (int j = 0; j < kJoints; ++j) {
    const double* qj = b.q.data() + j * T;
    const double* vj = b.qd.data() + j * T;
    if (outside[j] & 1) fail_at(first_outside(qj, nv, p.q_low[j], p.q_high[j]), j, kPositionOut);
    if (outside[j] & 2) {
      fail_at(first_outside(vj, nv, -p.qd_max[j], p.qd_max[j]), j, kVelocityOver);
    }
    const double start_err = std::max(std::fabs(qj[0] - q0[j]), std::fabs(vj[0] - qd0[j]));
    if (!(start_err <= d.start_tolerance)) fail_at(0, j, kStartMismatch);
    if (!(std::fabs(vj[nv - 1]) <= d.end_speed)) fail_at(nv - 1, j, kNotAtRest);
  }
  if (times) times->range_velocity_checks += elapsed_us(t0);
  t0 = std::chrono::steady_clock::now();
  // Accelerations by central differences of qd on the whole grid (qd = 0 past n_valid),
  // one-sided at both ends of it, as pipeline.planner.envelope.central_acceleration.
  const double dt = d.dt_s;
  for (int j = 0; j < kJoints; ++j) {
    const double* vj = b.qd.data() + j * T;
    double* aj = b.qdd.data() + j * T;
    const double per_dt = 1.0 / dt, per_2dt = 1.0 / (2.0 * dt);  // multiplies: ~1e-16 apart
    const double a_max = p.qdd_max[j];
    aj[0] = (vj[1] - vj[0]) * per_dt;
    int bad = !(aj[0] >= -a_max && aj[0] <= a_max);
    for (std::int64_t t = 1; t + 1 < nv; ++t) {
      const double a = (vj[t + 1] - vj[t - 1]) * per_2dt;
      aj[t] = a;
      bad |= !(a >= -a_max && a <= a_max);
    }
    // The last planned sample: central with qd = 0 after it, one-sided at the grid's end.
    if (nv < T) aj[nv - 1] = (0.0 - vj[nv - 2]) * per_2dt;
    else aj[T - 1] = (vj[T - 1] - vj[T - 2]) * per_dt;
    bad |= !(aj[nv - 1] >= -a_max && aj[nv - 1] <= a_max);
    if (bad) fail_at(first_outside(aj, nv, -a_max, a_max), j, kAccelerationOver);
  }
  if (times) times->acceleration += elapsed_us(t0);
  t0 = std::chrono::steady_clock::now();
  // SEA torques by inverse dynamics of the worn arm at every planned sample.
  const ArmDynamics worn = arm_dynamics(p.device, arm[0], arm[1]);
  inverse_dynamics(worn, std::size_t(nv), std::size_t(T), b.q.data(), b.qd.data(), b.qdd.data(),
                   b.tau.data());
  for (int j = 0; j < kJoints; ++j) {
    const double* tj = b.tau.data() + j * T;
    const std::int64_t over = first_outside(tj, nv, -p.torque_max[j], p.torque_max[j]);
    if (over < nv) fail_at(over, j, kTorqueOver);
  }
  if (times) times->torque += elapsed_us(t0);
  t0 = std::chrono::steady_clock::now();

  const std::int64_t reasons = checks | sample_bits;
  std::int64_t status = 0;
  if (reasons != 0) {
    std::int64_t joint, sample;
    if (where < T * kJoints) {
      joint = where % kJoints;
      sample = where / kJoints + 1;
    } else if (box_joint < 0) {
      joint = kNoJoint;
      sample = 0;
    } else {
      joint = box_joint;
      sample = 1;
    }
    status = reasons | (joint << kJointShift) | (sample << kSampleShift);
  }
  if (status != 0) {
    refuse(status);
  } else {
    write_sample_major(b.q.data(), b.qd.data(), nv, T, q_out, qd_out);
    *n_valid_out = nv;
    *status_out = 0;
  }
  if (times) times->outputs += elapsed_us(t0);
  return Status::kOk;
}

StatusDetail Planner::decode_status(std::int64_t status) const {
  StatusDetail out;
  const std::int64_t reasons = status & kReasonMask;
  std::int64_t known = 0;
  if (impl_) {
    for (const StatusCode& c : impl_->d.status_codes) {
      known |= c.bit;
      if (reasons & c.bit) out.reasons.push_back(c.name + ": " + c.meaning);
    }
  }
  if (reasons & ~known) {
    char buf[64];
    std::snprintf(buf, sizeof buf, "unknown_status_bits_0x%llx",
                  static_cast<unsigned long long>(reasons & ~known));
    out.reasons.push_back(buf);
  }
  const std::int64_t joint = (status >> kJointShift) & 0xF;
  const std::int64_t sample = status >> kSampleShift;
  out.joint = joint < kJoints ? int(joint) : -1;
  out.sample = sample > 0 ? sample - 1 : -1;
  return out;
}

std::string Planner::describe_status(std::int64_t status) const {
  const StatusDetail d = decode_status(status);
  std::string line;
  for (std::size_t k = 0; k < d.reasons.size(); ++k) line += (k ? "; " : "") + d.reasons[k];
  std::string where;
  if (d.joint >= 0 && impl_) where += "joint " + impl_->d.joints[std::size_t(d.joint)];
  if (d.sample >= 0) where += std::string(where.empty() ? "" : ", ") + "sample " +
                              std::to_string(d.sample);
  return where.empty() ? line : line + " (" + where + ")";
}

namespace {
const std::vector<std::string> kEmpty;
const std::string kEmptyString;
}  // namespace

const std::vector<std::string>& Planner::subtasks() const {
  return impl_ ? impl_->d.subtasks : kEmpty;
}
const std::vector<std::string>& Planner::joints() const { return impl_ ? impl_->d.joints : kEmpty; }
double Planner::dt_s() const { return impl_ ? impl_->d.dt_s : 0.0; }
std::int64_t Planner::t_max() const { return impl_ ? impl_->T : 0; }
const std::string& Planner::schema_version() const {
  return impl_ ? impl_->d.schema_version : kEmptyString;
}

std::int64_t Planner::subtask_index(const std::string& name) const {
  if (!impl_) return -1;
  const auto& s = impl_->d.subtasks;
  auto it = std::find(s.begin(), s.end(), name);
  return it == s.end() ? -1 : std::int64_t(it - s.begin());
}

bool Planner::example_request(Request* out) const {
  if (!impl_ || impl_->d.example_request_json.empty()) return false;
  try {
    const auto e = nlohmann::json::parse(impl_->d.example_request_json);
    Request r;
    r.subtask_index = e.at("subtask_index").get<std::int64_t>();
    const auto ctx = e.at("context").get<std::vector<double>>();
    const auto arm = e.at("arm_lengths").get<std::vector<double>>();
    const auto q0 = e.at("q_start").get<std::vector<double>>();
    const auto qd0 = e.at("qd_start").get<std::vector<double>>();
    if (ctx.size() != kContext || arm.size() != 2 || q0.size() != kJoints ||
        qd0.size() != kJoints) {
      return false;
    }
    std::copy(ctx.begin(), ctx.end(), r.context.begin());
    std::copy(arm.begin(), arm.end(), r.arm_lengths.begin());
    std::copy(q0.begin(), q0.end(), r.q_start.begin());
    std::copy(qd0.begin(), qd0.end(), r.qd_start.begin());
    *out = r;
    return true;
  } catch (const std::exception&) {
    return false;
  }
}

std::string sha256_file(const std::string& path, std::string* error) {
  std::string bytes;
  if (!read_file(path, &bytes, error)) return "";
  return sha256_hex(bytes);
}

std::string sha256_hex_of(const std::string& bytes) { return sha256_hex(bytes); }

Status verify_description(const std::string& dir, std::string* error) {
  Description d;
  LoadFailure failure = LoadFailure::kNone;
  try {
    if (!load_description(dir, &d, error, &failure)) return Status::kIntegrity;
  } catch (const std::exception& ex) {
    if (error) *error = ex.what();
    return Status::kRuntimeError;
  }
  return Status::kOk;
}

}  // namespace exo
