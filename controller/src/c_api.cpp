#include <cstring>
#include <new>
#include <string>

#include "exo_planner.h"
#include "exo_planner_c.h"

struct exo_planner {
  exo::Planner planner;
};
struct exo_workspace {
  explicit exo_workspace(const exo::Planner& p) : ws(p) {}
  exo::Workspace ws;
};

namespace {
void copy_message(const std::string& msg, char* out, size_t size) {
  if (!out || size == 0) return;
  const size_t n = std::min(size - 1, msg.size());
  std::memcpy(out, msg.data(), n);
  out[n] = '\0';
}
}  // namespace

extern "C" {

int exo_planner_abi_version(void) { return EXO_PLANNER_ABI_VERSION; }

int exo_planner_open(const char* dir, exo_planner** out, char* error, size_t error_size) {
  if (!out) return int(exo::Status::kBadInput);
  *out = nullptr;
  if (!dir) {
    copy_message("exo_planner_open: null directory", error, error_size);
    return int(exo::Status::kBadInput);
  }
  auto* p = new (std::nothrow) exo_planner;
  if (!p) return int(exo::Status::kRuntimeError);
  std::string message;
  const exo::Status s = p->planner.open(dir, &message);
  if (s != exo::Status::kOk) {
    copy_message(message, error, error_size);
    delete p;
    return int(s);
  }
  *out = p;
  return 0;
}

void exo_planner_close(exo_planner* planner) { delete planner; }

int64_t exo_planner_t_max(const exo_planner* p) { return p ? p->planner.t_max() : 0; }
int64_t exo_planner_n_subtasks(const exo_planner* p) {
  return p ? int64_t(p->planner.subtasks().size()) : 0;
}
double exo_planner_dt_s(const exo_planner* p) { return p ? p->planner.dt_s() : 0.0; }

exo_workspace* exo_workspace_new(const exo_planner* p) {
  if (!p) return nullptr;
  return new (std::nothrow) exo_workspace(p->planner);
}
void exo_workspace_free(exo_workspace* w) { delete w; }

int exo_plan_batch(const exo_planner* p, exo_workspace* w, int64_t batch, const int64_t* index,
                   const double* context, const double* arm, const double* q_start,
                   const double* qd_start, double* q, double* qd, int64_t* n_valid,
                   int64_t* status) {
  if (!p) return int(exo::Status::kNotOpen);
  if (!w || batch < 0 || (batch > 0 && (!index || !context || !arm || !q_start || !qd_start ||
                                        !q || !qd || !n_valid || !status))) {
    return int(exo::Status::kBadInput);
  }
  const int64_t stride = p->planner.t_max() * exo::kJoints;
  for (int64_t b = 0; b < batch; ++b) {
    exo::Request r;
    r.subtask_index = index[b];
    std::memcpy(r.context.data(), context + b * exo::kContext, sizeof(double) * exo::kContext);
    std::memcpy(r.arm_lengths.data(), arm + b * 2, sizeof(double) * 2);
    std::memcpy(r.q_start.data(), q_start + b * exo::kJoints, sizeof(double) * exo::kJoints);
    std::memcpy(r.qd_start.data(), qd_start + b * exo::kJoints, sizeof(double) * exo::kJoints);
    const exo::Status s = p->planner.plan_into(r, &w->ws, q + b * stride, qd + b * stride,
                                               n_valid + b, status + b);
    if (s != exo::Status::kOk) return int(s);
  }
  return 0;
}

size_t exo_planner_describe_status(const exo_planner* p, int64_t status, char* out,
                                   size_t size) {
  const std::string line = p ? p->planner.describe_status(status) : std::string();
  copy_message(line, out, size);
  return line.size() + 1;
}

}  // extern "C"
