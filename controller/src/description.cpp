#include "description.h"

#include <nlohmann/json.hpp>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <fstream>
#include <limits>
#include <sstream>

#include "sha256.h"

namespace exo {
namespace {

using nlohmann::json;

constexpr const char* kSchema = "exo-lbd-planner-description";
constexpr const char* kSchemaMajor = "2";
constexpr const char* kManifest = "manifest.json";
constexpr const char* kArrays = "planner.safetensors";
constexpr const char* kSums = "SHA256SUMS";
// A safetensors header larger than this is not one of ours (ours is a few kB).
constexpr std::uint64_t kMaxHeaderBytes = 1u << 24;

// The arrays the runtime reads, with their shapes in the manifest's dims (an int: that size).
// pipeline/planner/description.py (ARRAY_SHAPES) writes the same set; the manifest's "arrays"
// section declares them, and both the declaration and the file are checked against this.
struct Spec {
  const char* name;
  bool is_int;
  std::vector<const char*> shape;
};
const std::vector<Spec>& specs() {
  static const std::vector<Spec> kSpecs = {
      {"W1", false, {"S", "J", "M", "C"}}, {"b1", false, {"S", "J", "M"}},
      {"W2", false, {"S", "J", "O", "M"}}, {"b2", false, {"S", "J", "O"}},
      {"x_mean", false, {"S", "C"}}, {"x_std", false, {"S", "C"}},
      {"y_mean", false, {"S", "J", "O"}}, {"y_std", false, {"S", "J", "O"}},
      {"target_sel", false, {"S", "3", "C"}}, {"target_off", false, {"S", "3"}},
      {"adapt", false, {"S"}}, {"palm_dir", false, {"S", "3"}}, {"palm_fix", false, {"S"}},
      {"palm_axis", false, {"S"}}, {"goal_mode", false, {"S", "J"}},
      {"amplitude", false, {"S", "J"}}, {"tau", false, {"S"}}, {"n_valid", true, {"S"}},
      {"limits", false, {"J", "2"}}, {"rest_q", false, {"J"}},
      {"velocity_limits", false, {"J"}},
      {"basis_centres", false, {"S", "J", "N"}}, {"basis_widths", false, {"S", "J", "N"}},
      {"basis_n_kernels", true, {"S", "J"}}, {"dmp_constants", false, {"S", "J", "3"}},
      {"context_low", false, {"S", "C"}}, {"context_high", false, {"S", "C"}},
      {"context_used", false, {"S", "C"}}, {"facet_normals", false, {"S", "F", "C"}},
      {"facet_offsets", false, {"S", "F"}}, {"arm_low", false, {"2"}},
      {"arm_high", false, {"2"}}, {"start_low", false, {"S", "J"}},
      {"start_high", false, {"S", "J"}}, {"q_low", false, {"J"}}, {"q_high", false, {"J"}},
      {"qd_max", false, {"J"}}, {"qdd_max", false, {"J"}}, {"torque_max", false, {"J"}},
      {"device.exo_mass", false, {"J"}}, {"device.exo_com_offset", false, {"J", "3"}},
      {"device.exo_com_fraction", false, {"J"}},
      {"device.exo_inertia_diag", false, {"J", "3"}},
      {"device.segment_mass_fraction", false, {"3"}},
      {"device.segment_com_fraction", false, {"3"}},
      {"device.segment_gyration", false, {"3", "3"}},
      {"device.hand_length_ratio", false, {}}, {"device.body_mass_kg", false, {}},
      {"device.gravity", false, {}},
  };
  return kSpecs;
}

// Messages may quote bytes of a corrupted file: anything but printable ASCII as \xNN, so a
// message is always safe to print or log.
std::string printable(const std::string& text) {
  static const char* kHex = "0123456789abcdef";
  std::string out;
  for (unsigned char c : text) {
    if (c >= 0x20 && c < 0x7f) {
      out += char(c);
    } else {
      out += "\\x";
      out += kHex[c >> 4];
      out += kHex[c & 15];
    }
  }
  return out;
}

bool fail(std::string* error, const std::string& what) {
  if (error) *error = printable(what);
  return false;
}

bool is_hex(char c) {
  return (c >= '0' && c <= '9') || (c >= 'a' && c <= 'f') || (c >= 'A' && c <= 'F');
}

std::string lower(std::string s) {
  for (char& c : s) c = (c >= 'A' && c <= 'F') ? char(c - 'A' + 'a') : c;
  return s;
}

// json accessors that name the key on failure (nlohmann's own messages do not).
template <typename T>
bool get(const json& node, const char* key, const std::string& where, T* out, std::string* e) {
  if (!node.is_object() || !node.contains(key)) {
    return fail(e, std::string(kManifest) + ": missing key '" + where + key + "'");
  }
  try {
    *out = node.at(key).get<T>();
  } catch (const std::exception&) {
    return fail(e, std::string(kManifest) + ": key '" + where + key + "' has the wrong type");
  }
  return true;
}

bool little_endian() {
  const std::uint16_t one = 1;
  std::uint8_t first;
  std::memcpy(&first, &one, 1);
  return first == 1;
}

bool read_arrays(const std::string& path, const std::string& bytes,
                 std::map<std::string, Array>* out, std::string* error) {
  if (bytes.size() < 8) return fail(error, path + ": shorter than a safetensors header");
  std::uint64_t n = 0;
  for (int k = 7; k >= 0; --k) n = (n << 8) | std::uint8_t(bytes[std::size_t(k)]);
  if (n > kMaxHeaderBytes || n > bytes.size() - 8) {
    return fail(error, path + ": header length " + std::to_string(n) + " out of range");
  }
  json header;
  try {
    header = json::parse(bytes.begin() + 8, bytes.begin() + 8 + std::ptrdiff_t(n));
  } catch (const std::exception& ex) {
    return fail(error, path + ": header is not JSON (" + ex.what() + ")");
  }
  if (!header.is_object()) return fail(error, path + ": header is not a JSON object");
  const std::size_t data = 8 + std::size_t(n);
  const std::size_t data_bytes = bytes.size() - data;
  std::vector<std::pair<std::uint64_t, std::uint64_t>> ranges;
  for (auto it = header.begin(); it != header.end(); ++it) {
    if (it.key() == "__metadata__") continue;
    const json& t = it.value();
    std::string dtype;
    std::vector<std::int64_t> shape;
    std::vector<std::uint64_t> offsets;
    try {
      dtype = t.at("dtype").get<std::string>();
      shape = t.at("shape").get<std::vector<std::int64_t>>();
      offsets = t.at("data_offsets").get<std::vector<std::uint64_t>>();
    } catch (const std::exception&) {
      return fail(error, path + ": tensor '" + it.key() + "' lacks dtype/shape/data_offsets");
    }
    if (dtype != "F64" && dtype != "I64") {
      return fail(error, path + ": tensor '" + it.key() + "' has dtype " + dtype +
                             " (the description uses F64 and I64 only)");
    }
    std::uint64_t count = 1;
    for (std::int64_t d : shape) {
      if (d < 0 || d > (1 << 24)) return fail(error, path + ": tensor '" + it.key() +
                                                         "' has a dimension out of range");
      count *= std::uint64_t(d);
    }
    if (offsets.size() != 2 || offsets[0] > offsets[1] || offsets[1] > data_bytes ||
        offsets[1] - offsets[0] != count * 8) {
      return fail(error, path + ": tensor '" + it.key() + "' byte range does not match its "
                             "shape or lies outside the file");
    }
    ranges.emplace_back(offsets[0], offsets[1]);
    Array a;
    a.is_int = dtype == "I64";
    a.shape = shape;
    const char* src = bytes.data() + data + offsets[0];
    if (a.is_int) {
      a.i64.resize(count);
      std::memcpy(a.i64.data(), src, count * 8);
    } else {
      a.f64.resize(count);
      std::memcpy(a.f64.data(), src, count * 8);
    }
    (*out)[it.key()] = std::move(a);
  }
  std::sort(ranges.begin(), ranges.end());
  for (std::size_t k = 1; k < ranges.size(); ++k) {
    if (ranges[k].first < ranges[k - 1].second) {
      return fail(error, path + ": tensors overlap");
    }
  }
  return true;
}

bool parse_manifest(const json& m, Description* d, std::string* e) {
  std::string schema;
  if (!get(m, "schema", "", &schema, e) || !get(m, "schema_version", "", &d->schema_version, e)) {
    return false;
  }
  if (schema != kSchema) {
    return fail(e, std::string(kManifest) + ": schema '" + schema + "', this runtime reads '" +
                       kSchema + "'");
  }
  if (d->schema_version.substr(0, d->schema_version.find('.')) != kSchemaMajor) {
    return fail(e, std::string(kManifest) + ": schema_version '" + d->schema_version +
                       "', this runtime reads " + kSchemaMajor + ".x");
  }
  if (!get(m, "joints", "", &d->joints, e) || !get(m, "subtasks", "", &d->subtasks, e) ||
      !get(m, "dims", "", &d->dims, e)) {
    return false;
  }
  for (const char* k : {"S", "J", "C", "M", "O", "N", "F"}) {
    auto it = d->dims.find(k);
    if (it == d->dims.end() || it->second < 1 || it->second > 100000) {
      return fail(e, std::string(kManifest) + ": dims." + k + " missing or out of range");
    }
  }
  if (d->dims["J"] != 5 || d->joints.size() != 5 || d->dims["C"] != 6) {
    return fail(e, std::string(kManifest) + ": this runtime plans 5 joints from a context of 6");
  }
  if (std::int64_t(d->subtasks.size()) != d->dims["S"]) {
    return fail(e, std::string(kManifest) + ": subtasks and dims.S disagree");
  }
  json grid, roll, adapt, swivel, consts, env;
  if (!get(m, "time_grid", "", &grid, e) || !get(grid, "rate_hz", "time_grid.", &d->rate_hz, e) ||
      !get(grid, "t_max_steps", "time_grid.", &d->t_max, e) ||
      !get(m, "rollout", "", &roll, e) ||
      !get(roll, "substeps_per_sample", "rollout.", &d->substeps, e) ||
      !get(roll, "forcing_end", "rollout.", &d->forcing_end, e) ||
      !get(roll, "zero_start_acceleration", "rollout.", &d->zero_start_acceleration, e) ||
      !get(roll, "range_guard", "rollout.", &d->range_guard, e) ||
      !get(m, "adaptation", "", &adapt, e) || !get(adapt, "loops", "adaptation.", &d->loops, e) ||
      !get(adapt, "reach_tolerance_m", "adaptation.", &d->reach_tolerance_m, e) ||
      !get(adapt, "has_rest", "adaptation.", &d->has_rest, e) ||
      !get(adapt, "swivel", "adaptation.", &swivel, e) ||
      !get(swivel, "grid", "adaptation.swivel.", &d->swivel_grid, e) ||
      !get(swivel, "levels", "adaptation.swivel.", &d->swivel_levels, e) ||
      !get(swivel, "points", "adaptation.swivel.", &d->swivel_points, e) ||
      !get(adapt, "constants", "adaptation.", &consts, e) ||
      !get(consts, "tie_rad", "adaptation.constants.", &d->tie_rad, e) ||
      !get(consts, "orientation_slack_rad", "adaptation.constants.",
           &d->orientation_slack_rad, e) ||
      !get(consts, "singular_steps", "adaptation.constants.", &d->singular_steps, e) ||
      !get(consts, "singular_first_rad", "adaptation.constants.", &d->singular_first_rad, e) ||
      !get(consts, "singular_last_rad", "adaptation.constants.", &d->singular_last_rad, e) ||
      !get(consts, "singular_cell_floor_rad", "adaptation.constants.",
           &d->singular_cell_floor_rad, e) ||
      !get(m, "envelope", "", &env, e) || !get(env, "end_speed", "envelope.", &d->end_speed, e) ||
      !get(env, "start_tolerance", "envelope.", &d->start_tolerance, e) ||
      !get(env, "tolerance", "envelope.", &d->tolerance, e)) {
    return false;
  }
  std::string integrator, mode;
  if (!get(roll, "integrator", "rollout.", &integrator, e) ||
      !get(adapt, "mode", "adaptation.", &mode, e)) {
    return false;
  }
  if (integrator != "rk4" || d->substeps < 1 || d->substeps > 64) {
    return fail(e, std::string(kManifest) + ": rollout.integrator must be rk4 with 1..64 "
                                            "substeps_per_sample");
  }
  if (mode != "swivel") {
    return fail(e, std::string(kManifest) + ": adaptation.mode '" + mode +
                       "': this runtime implements 'swivel'");
  }
  if (!(d->rate_hz > 0 && d->rate_hz <= 1e5) || d->t_max < 2 || d->t_max > 10000000 ||
      d->loops < 0 || d->loops > 20 || d->swivel_grid < 3 || d->swivel_grid > 100000 ||
      d->swivel_levels < 0 || d->swivel_levels > 16 || d->swivel_points < 3 ||
      d->swivel_points % 2 == 0 || d->swivel_points > 1001 || d->singular_steps < 2 ||
      d->singular_steps > 1000 || !(d->singular_first_rad > 0) ||
      !(d->singular_last_rad > d->singular_first_rad)) {
    return fail(e, std::string(kManifest) + ": a time_grid, adaptation or swivel setting is "
                                            "out of range");
  }
  d->dt_s = 1.0 / d->rate_hz;
  json codes;
  if (!get(m, "status_codes", "", &codes, e)) return false;
  for (auto it = codes.begin(); it != codes.end(); ++it) {
    StatusCode c;
    try {
      c.bit = std::stoll(it.key());
    } catch (const std::exception&) {
      return fail(e, std::string(kManifest) + ": status_codes key '" + it.key() +
                         "' is not a number");
    }
    if (!get(it.value(), "name", "status_codes.", &c.name, e) ||
        !get(it.value(), "meaning", "status_codes.", &c.meaning, e)) {
      return false;
    }
    d->status_codes.push_back(c);
  }
  if (m.contains("example_request") && !m.at("example_request").is_null()) {
    d->example_request_json = m.at("example_request").dump();
  }
  return true;
}

bool check_arrays(const json& declared, Description* d, std::string* e) {
  for (const Spec& s : specs()) {
    auto it = d->arrays.find(s.name);
    if (it == d->arrays.end()) return fail(e, std::string(kArrays) + ": array '" + s.name +
                                                  "' missing");
    std::vector<std::int64_t> want;
    for (const char* sym : s.shape) {
      auto dim = d->dims.find(sym);
      want.push_back(dim != d->dims.end() ? dim->second : std::stoll(sym));
    }
    const Array& a = it->second;
    if (a.is_int != s.is_int || a.shape != want) {
      return fail(e, std::string(kArrays) + ": array '" + s.name + "' has the wrong dtype or "
                                                                     "shape for the manifest's dims");
    }
    if (!declared.contains(s.name) ||
        declared.at(s.name).value("shape", std::vector<std::int64_t>{}) != want ||
        declared.at(s.name).value("dtype", std::string()) != (s.is_int ? "int64" : "float64")) {
      return fail(e, std::string(kManifest) + ": arrays." + s.name +
                         " does not declare the array the file holds");
    }
  }
  if (declared.size() != specs().size() || d->arrays.size() != specs().size()) {
    return fail(e, std::string(kArrays) + ": holds arrays this schema does not define");
  }
  // Values a plan is computed from must be numbers; the limits may be infinite (unchecked).
  for (auto& kv : d->arrays) {
    if (kv.second.is_int) continue;
    const bool may_be_inf = kv.first == "qd_max" || kv.first == "qdd_max" ||
                            kv.first == "torque_max" || kv.first == "limits" ||
                            kv.first == "velocity_limits";
    for (double v : kv.second.f64) {
      if (std::isnan(v) || (!may_be_inf && std::isinf(v))) {
        return fail(e, std::string(kArrays) + ": array '" + kv.first + "' holds NaN or inf");
      }
    }
  }
  const std::int64_t* nv = d->i("n_valid");
  const std::int64_t* nk = d->i("basis_n_kernels");
  for (std::int64_t s = 0; s < d->dims["S"]; ++s) {
    if (nv[s] < 2 || nv[s] > d->t_max) return fail(e, std::string(kArrays) + ": n_valid out "
                                                                            "of range");
    for (int j = 0; j < 5; ++j) {
      if (nk[s * 5 + j] < 1 || nk[s * 5 + j] > d->dims["N"] ||
          nk[s * 5 + j] + 1 > d->dims["O"]) {
        return fail(e, std::string(kArrays) + ": basis_n_kernels out of range");
      }
    }
    if (!(d->f("tau")[s] > 0)) return fail(e, std::string(kArrays) + ": tau must be > 0");
  }
  return true;
}

}  // namespace

bool read_file(const std::string& path, std::string* out, std::string* error) {
  std::ifstream in(path, std::ios::binary);
  if (!in) return fail(error, path + ": cannot be read");
  std::ostringstream ss;
  ss << in.rdbuf();
  if (in.bad()) return fail(error, path + ": read error");
  *out = ss.str();
  return true;
}

bool parse_sums(const std::string& text, std::map<std::string, std::string>* out,
                std::string* error) {
  std::size_t start = 0;
  int line_no = 0;
  if (text.empty()) return fail(error, std::string(kSums) + ": empty");
  if (text.back() != '\n') return fail(error, std::string(kSums) + ": truncated (no final "
                                                                     "newline)");
  while (start < text.size()) {
    std::size_t end = text.find('\n', start);
    std::string line = text.substr(start, end - start);
    start = end + 1;
    ++line_no;
    const std::string where = std::string(kSums) + ":" + std::to_string(line_no);
    if (line.size() < 67) return fail(error, where + ": malformed line");
    for (int k = 0; k < 64; ++k) {
      if (!is_hex(line[std::size_t(k)])) return fail(error, where + ": non-hex digit in hash");
    }
    if (line[64] != ' ' || (line[65] != ' ' && line[65] != '*')) {
      return fail(error, where + ": expected two spaces after the hash");
    }
    std::string name = line.substr(66);
    if (name.empty() || name.find('/') != std::string::npos || name == "." || name == "..") {
      return fail(error, where + ": bad file name");
    }
    if (out->count(name)) return fail(error, where + ": " + name + " listed twice");
    (*out)[name] = lower(line.substr(0, 64));
  }
  return true;
}

bool load_description(const std::string& dir, Description* d, std::string* e,
                      LoadFailure* failure) {
  *failure = LoadFailure::kIntegrity;
  if (!little_endian()) return fail(e, "this runtime reads little-endian arrays only");
  d->dir = dir;
  std::string sums_text;
  if (!read_file(dir + "/" + kSums, &sums_text, e)) return false;
  std::map<std::string, std::string> sums;
  if (!parse_sums(sums_text, &sums, e)) return false;
  for (const char* need : {kManifest, kArrays}) {
    if (!sums.count(need)) return fail(e, std::string(kSums) + ": does not list " + need);
  }
  std::map<std::string, std::string> contents;
  for (const auto& kv : sums) {
    std::string bytes;
    if (!read_file(dir + "/" + kv.first, &bytes, e)) return false;
    if (sha256_hex(bytes) != kv.second) {
      return fail(e, kv.first + ": SHA-256 does not match " + kSums);
    }
    contents[kv.first] = std::move(bytes);
  }
  json manifest;
  try {
    manifest = json::parse(contents[kManifest]);
  } catch (const std::exception& ex) {
    return fail(e, std::string(kManifest) + ": not JSON (" + ex.what() + ")");
  }
  json files;
  std::string listed;
  if (!get(manifest, "files", "", &files, e) ||
      !get(files.is_object() && files.contains(kArrays) ? files.at(kArrays) : json::object(),
           "sha256", "files.planner.safetensors.", &listed, e)) {
    return false;
  }
  if (lower(listed) != sums[kArrays]) {
    return fail(e, std::string(kArrays) + ": SHA-256 does not match the manifest");
  }
  *failure = LoadFailure::kSchema;
  if (!parse_manifest(manifest, d, e)) return false;
  if (!read_arrays(kArrays, contents[kArrays], &d->arrays, e)) return false;
  json declared;
  if (!get(manifest, "arrays", "", &declared, e)) return false;
  if (!check_arrays(declared, d, e)) return false;
  *failure = LoadFailure::kNone;
  return true;
}

}  // namespace exo
