// exo_planner: the runtime that executes the exo-lbd planner description (data/planner/).
//
// Standard C++17 and nothing else at run time (the manifest is parsed with the header-only
// nlohmann/json at load). One call sequence, no exceptions escaping:
//
//   exo::Planner planner;
//   std::string error;
//   exo::Status s = planner.open("data/planner", &error);   // SHA-256, schema, arrays, tables
//   exo::Workspace ws(planner);                              // per planning thread, once
//   exo::Trajectory traj;  traj.reserve(planner);            // capacity once
//   exo::Request req;  ...                                   // fill the five inputs
//   s = planner.plan(req, &ws, &traj);                       // networks -> adaptation ->
//                                                            // rollout -> envelope
//
// open() verifies, before it reads a number: SHA256SUMS strictly formed (a malformed line is an
// error, not a warning) and listing manifest.json and planner.safetensors, the SHA-256 of every
// listed file, the arrays file against the manifest too, the schema and its major version, and
// every array's dtype and shape against the manifest's dims. It then builds the rollout's step
// tables. A loaded Planner is immutable: plan() is const and may be called from several threads
// at once, each with its own Workspace. plan() allocates nothing once the Workspace exists and
// the Trajectory has its capacity (reserve()). docs/artifact.md is the integration guide.
#pragma once

#include <array>
#include <cstddef>
#include <cstdint>
#include <memory>
#include <string>
#include <vector>

namespace exo {

// Return codes of every library call; exo_plan exits with the same numbers.
enum class Status : int {
  kOk = 0,
  kRuntimeError = 1,  // an unexpected failure (out of memory at open, ...)
  kUsage = 2,         // (exo_plan only) bad command line
  kRefused = 3,       // the safety envelope refused the request (Trajectory::status says why)
  kBadInput = 4,      // a request the API cannot take (null pointer, workspace of another planner)
  kIntegrity = 5,     // a file missing, malformed or changed; another schema; a bad array
  kNotOpen = 7,       // plan() before a successful open()
};

const char* status_name(Status s);

constexpr int kJoints = 5;   // sAA, sFE, sIE, eFE, wPS
constexpr int kContext = 6;  // two objects x (x, y, z), zero-padded

struct Request {
  std::int64_t subtask_index = -1;          // manifest subtask_table index
  std::array<double, kContext> context{};   // [m] base frame, context_columns order
  std::array<double, 2> arm_lengths{};      // upper arm, forearm [m]
  std::array<double, kJoints> q_start{};    // current joints [rad]
  std::array<double, kJoints> qd_start{};   // current joint velocities [rad/s]
};

class Planner;

struct Trajectory {
  std::int64_t status = 0;   // the envelope's status word (0 = accepted)
  std::int64_t n_valid = 0;  // samples of the plan (0 when refused)
  double dt_s = 0.0;         // grid step: sample j is at t = j * dt_s
  std::vector<double> q;     // n_valid x 5, row-major [rad]
  std::vector<double> qd;    // n_valid x 5, row-major [rad/s]
  void reserve(const Planner& planner);  // capacity for the longest plan: plan() then never allocates
};

// A decoded status word (docs/artifact.md "Status word").
struct StatusDetail {
  std::vector<std::string> reasons;  // "name: meaning" per set bit
  int joint = -1;                    // 0..4, -1 = none
  std::int64_t sample = -1;          // -1 = none
};

// The buffers of one planning thread (a few hundred kB), allocated once.
class Workspace {
 public:
  explicit Workspace(const Planner& planner);
  ~Workspace();
  Workspace(const Workspace&) = delete;
  Workspace& operator=(const Workspace&) = delete;
  struct Buffers;
  Buffers* buffers() { return buffers_.get(); }
  const void* owner() const { return owner_; }

 private:
  std::unique_ptr<Buffers> buffers_;
  const void* owner_;
};

// Time spent in each part of plan() [us], summed over calls (for benchmarks; see plan_timed).
struct PartTimes {
  double request_checks = 0, networks_adaptation = 0, rollout = 0, range_velocity_checks = 0,
         acceleration = 0, torque = 0, outputs = 0;
};

class Planner {
 public:
  Planner();
  ~Planner();
  Planner(const Planner&) = delete;
  Planner& operator=(const Planner&) = delete;

  // Verify and load `dir` (manifest.json, planner.safetensors, SHA256SUMS).
  Status open(const std::string& dir, std::string* error);
  bool is_open() const;

  // Plan one request. kOk: out->q/qd hold n_valid samples; kRefused: out->status says why
  // (decode_status), q/qd are empty; kNotOpen / kBadInput: `error` (may be null) says what.
  Status plan(const Request& request, Workspace* ws, Trajectory* out,
              std::string* error = nullptr) const;

  // The runtime's raw form: q, qd are t_max() x 5 row-major [rad, rad/s] (samples from n_valid
  // on hold the last planned position, zero velocity; a refused row is NaN with n_valid 0).
  Status plan_into(const Request& request, Workspace* ws, double* q, double* qd,
                   std::int64_t* n_valid, std::int64_t* status, PartTimes* times = nullptr) const;

  StatusDetail decode_status(std::int64_t status) const;
  std::string describe_status(std::int64_t status) const;  // one line

  const std::vector<std::string>& subtasks() const;
  const std::vector<std::string>& joints() const;
  double dt_s() const;
  std::int64_t t_max() const;                                 // samples of the longest plan
  std::int64_t subtask_index(const std::string& name) const;  // -1 if unknown
  const std::string& schema_version() const;
  // The manifest's example_request (an accepted request recorded at export), if it has one.
  bool example_request(Request* out) const;

  struct Impl;
  const Impl* impl() const { return impl_.get(); }

 private:
  std::unique_ptr<Impl> impl_;
};

// --- pieces, usable on their own (and tested on their own) ---------------------------------

// Lower-case hex SHA-256 of a file's bytes; empty string (and `error`) if unreadable.
std::string sha256_file(const std::string& path, std::string* error);
std::string sha256_hex_of(const std::string& bytes);

// Check `dir` without building tables: SHA256SUMS, hashes, schema, arrays.
Status verify_description(const std::string& dir, std::string* error);

}  // namespace exo
