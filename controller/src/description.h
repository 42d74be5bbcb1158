// The planner description (data/planner/): reading it, verifying it, and the tables the
// runtime builds from it at load. Internal to the runtime; the public API is exo_planner.h.
#pragma once

#include <cstddef>
#include <cstdint>
#include <map>
#include <string>
#include <vector>

namespace exo {

// One array of planner.safetensors, copied out of the file (so every table is aligned and owned).
struct Array {
  bool is_int = false;
  std::vector<std::int64_t> shape;
  std::vector<double> f64;
  std::vector<std::int64_t> i64;
  std::size_t size() const { return is_int ? i64.size() : f64.size(); }
};

struct StatusCode {
  std::int64_t bit = 0;
  std::string name, meaning;
};

// Everything of manifest.json the runtime uses, checked, plus every array.
struct Description {
  std::string dir;
  std::string schema_version;
  std::vector<std::string> joints, subtasks;
  std::map<std::string, std::int64_t> dims;  // S, J, C, M, O, N, F
  double rate_hz = 0.0, dt_s = 0.0;
  std::int64_t t_max = 0;
  // rollout
  int substeps = 0;
  double forcing_end = 1.0;
  bool zero_start_acceleration = false, range_guard = true;
  // adaptation
  int loops = 0, swivel_grid = 0, swivel_levels = 0, swivel_points = 0;
  double reach_tolerance_m = 0.0;
  bool has_rest = false;
  double tie_rad = 0.0, orientation_slack_rad = 0.0, singular_first_rad = 0.0,
         singular_last_rad = 0.0, singular_cell_floor_rad = 0.0;
  int singular_steps = 0;
  // envelope scalars
  double end_speed = 0.0, start_tolerance = 0.0, tolerance = 0.0;
  std::vector<StatusCode> status_codes;
  std::map<std::string, Array> arrays;
  std::string example_request_json;  // "" when the manifest has none

  const double* f(const std::string& name) const { return arrays.at(name).f64.data(); }
  const std::int64_t* i(const std::string& name) const { return arrays.at(name).i64.data(); }
};

// Integrity first (SHA256SUMS strictly formed and listing manifest.json and planner.safetensors,
// every listed file's SHA-256; the arrays file also against the manifest), then the schema and
// every array's dtype and shape. false + `error` (naming the file, key or array) on any failure.
enum class LoadFailure { kNone, kIntegrity, kSchema };
bool load_description(const std::string& dir, Description* out, std::string* error,
                      LoadFailure* failure);

// Strict parse of a sha256sum(1) file: each line 64 lower/upper-case hex digits, two spaces
// (or space + '*'), a file name without '/'; no blank or duplicate entries. false + `error`
// naming the line otherwise.
bool parse_sums(const std::string& text, std::map<std::string, std::string>* out,
                std::string* error);

bool read_file(const std::string& path, std::string* out, std::string* error);

}  // namespace exo
