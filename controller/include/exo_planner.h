// exo_planner: the controller-side library around the frozen exo-lbd planner (data/planner/).
//
// One call sequence, no exceptions escaping:
//
//   exo::Planner planner;
//   std::string error;
//   exo::Status s = planner.open("data/planner", &error);   // CPU check, SHA-256, load
//   exo::Request req;  ...                                    // fill the five inputs
//   exo::Trajectory traj;
//   s = planner.plan(req, &traj, &error);                     // validate, run, decode
//
// open() checks, in this order and before the package's code is loaded: the manifest's schema,
// that the running CPU has every feature the package was compiled for (manifest cpu_baseline;
// a missing one would be SIGILL inside the loader), and the SHA-256 of every artifact file
// against both the manifest and SHA256SUMS. plan() checks every input (finite numbers are the
// envelope's business: a NaN is refused by the planner with status bit 1) and turns the
// planner's status word into reasons, joint and sample. docs/artifact.md is the guide.
//
// Threading: open() once, from a non-real-time thread (it reads ~20 MB and dlopens). plan() is
// not real-time either: call it from a planning thread with at least kPlanningStackBytes of
// stack, never from the 1 kHz loop; hand its Trajectory to the loop through a double buffer
// (controller/examples/double_buffer.cpp). One Planner serves one planning thread at a time.
#pragma once

#include <array>
#include <cstddef>
#include <cstdint>
#include <map>
#include <memory>
#include <string>
#include <vector>

namespace at {
class Tensor;
}

namespace exo {

// Return codes of every library call; exo_plan exits with the same numbers.
enum class Status : int {
  kOk = 0,
  kRuntimeError = 1,     // the package failed while running, or an unexpected exception
  kUsage = 2,            // (exo_plan only) bad command line
  kRefused = 3,          // the planner's safety envelope refused the request (see Trajectory)
  kBadInput = 4,         // an input of the wrong dtype, shape, batch, layout or device
  kIntegrity = 5,        // manifest missing/malformed, other schema, a file missing or changed
  kUnsupportedCpu = 6,   // this CPU lacks a feature the package was compiled for
  kNotOpen = 7,          // plan() before a successful open()
};

const char* status_name(Status s);

constexpr int kJoints = 5;                    // sAA, sFE, sIE, eFE, wPS
constexpr int kContext = 6;                   // two objects x (x, y, z), zero-padded
constexpr std::size_t kPlanningStackBytes = 2048 * 1024;  // real planner: 512 KiB crashes, 1 MiB runs

struct Request {
  std::int64_t subtask_index = -1;                // manifest subtask_table index
  std::array<double, kContext> context{};         // [m] base frame, context_columns order
  std::array<double, 2> arm_lengths{};            // upper arm, forearm [m]
  std::array<double, kJoints> q_start{};          // current joints [rad]
  std::array<double, kJoints> qd_start{};         // current joint velocities [rad/s]
};

struct Trajectory {
  std::int64_t status = 0;         // the planner's status word (0 = accepted)
  std::int64_t n_valid = 0;        // samples of the plan (0 when refused)
  double dt_s = 0.0;               // grid step: sample j is at t = j * dt_s
  std::vector<double> q;           // n_valid x 5, row-major [rad]
  std::vector<double> qd;          // n_valid x 5, row-major [rad/s]
};

// A decoded status word (docs/artifact.md "Status word").
struct StatusDetail {
  std::vector<std::string> reasons;  // "name: meaning" per set bit
  int joint = -1;                    // 0..4, -1 = none
  std::int64_t sample = -1;          // -1 = none
};

class Planner {
 public:
  Planner();
  ~Planner();
  Planner(const Planner&) = delete;
  Planner& operator=(const Planner&) = delete;

  // Verify and load `artifact_dir` (holding manifest.json, SHA256SUMS, planner_aoti.pt2).
  Status open(const std::string& artifact_dir, std::string* error);

  // Plan one request into `out`. kOk: out->q/qd hold n_valid samples; kRefused: out->status
  // says why (decode_status), q/qd are empty; other codes: `error` says what.
  Status plan(const Request& request, Trajectory* out, std::string* error);

  // The package's own call on caller-made tensors, every input checked first (dtype, shape,
  // batch 1, row-major strides, CPU). kOk: `outputs` = q, qd, n_valid, status, each a copy
  // the caller owns (the package reuses its output buffers on the next call).
  Status plan_tensors(const std::vector<at::Tensor>& inputs, std::vector<at::Tensor>* outputs,
                      std::string* error);

  StatusDetail decode_status(std::int64_t status) const;
  std::string describe_status(std::int64_t status) const;  // one line

  const std::vector<std::string>& subtasks() const;
  const std::vector<std::string>& joints() const;
  double dt_s() const;
  std::int64_t subtask_index(const std::string& name) const;  // -1 if unknown
  const std::string& cpu_baseline() const;
  // The manifest's example_request (an accepted request recorded at export), if it has one.
  bool example_request(Request* out) const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

// --- pieces, usable on their own (and tested on their own) ---------------------------------

// Lower-case hex SHA-256 of a file's bytes; empty string (and `error`) if unreadable.
std::string sha256_file(const std::string& path, std::string* error);
std::string sha256_hex(const std::string& bytes);

// Check `artifact_dir` without loading the package: schema, CPU features, SHA-256 of every file.
// On kOk fills `required_cpu_features` and `cpu_baseline` (may be null).
Status verify_artifact(const std::string& artifact_dir, std::string* error,
                       std::vector<std::string>* required_cpu_features = nullptr,
                       std::string* cpu_baseline = nullptr);

// Features (Linux /proc/cpuinfo names) of `required` this CPU lacks, by cpuid.
std::vector<std::string> missing_cpu_features(const std::vector<std::string>& required);

}  // namespace exo
