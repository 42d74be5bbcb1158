// exo_planner: see include/exo_planner.h. Sections: SHA-256, a small JSON reader (the manifest),
// CPU features by cpuid, artifact verification, loading, input checks, planning, status words.

#include "exo_planner.h"

#include <torch/csrc/inductor/aoti_package/model_package_loader.h>
#include <torch/torch.h>

#include <cpuid.h>
#include <stdlib.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <stdexcept>
#include <unordered_map>
#include <utility>

namespace exo {

namespace fs = std::filesystem;

const char* status_name(Status s) {
  switch (s) {
    case Status::kOk: return "ok";
    case Status::kRuntimeError: return "runtime_error";
    case Status::kUsage: return "usage";
    case Status::kRefused: return "refused";
    case Status::kBadInput: return "bad_input";
    case Status::kIntegrity: return "integrity";
    case Status::kUnsupportedCpu: return "unsupported_cpu";
    case Status::kNotOpen: return "not_open";
  }
  return "unknown";
}

namespace {

Status fail(std::string* error, Status code, const std::string& message) {
  if (error) *error = message;
  return code;
}

// ------------------------------------------------------------------------------- SHA-256
// FIPS 180-4, written out; checked against Python's hashlib by tests/controller.

class Sha256 {
 public:
  void update(const unsigned char* data, std::size_t n) {
    for (std::size_t i = 0; i < n; ++i) {
      block_[fill_++] = data[i];
      if (fill_ == 64) {
        compress();
        fill_ = 0;
      }
    }
    bits_ += static_cast<std::uint64_t>(n) * 8;
  }
  std::string hex() {
    std::uint64_t bits = bits_;
    unsigned char pad = 0x80;
    update(&pad, 1);
    unsigned char zero = 0;
    while (fill_ != 56) update(&zero, 1);
    unsigned char len[8];
    for (int i = 0; i < 8; ++i) len[i] = static_cast<unsigned char>(bits >> (56 - 8 * i));
    update(len, 8);
    char out[65];
    for (int i = 0; i < 8; ++i) std::snprintf(out + 8 * i, 9, "%08x", h_[i]);
    return std::string(out, 64);
  }

 private:
  static std::uint32_t rotr(std::uint32_t x, int n) { return (x >> n) | (x << (32 - n)); }
  void compress() {
    static const std::uint32_t k[64] = {
        0x428a2f98, 0x71374491, 0xb5c0fbcf, 0xe9b5dba5, 0x3956c25b, 0x59f111f1, 0x923f82a4,
        0xab1c5ed5, 0xd807aa98, 0x12835b01, 0x243185be, 0x550c7dc3, 0x72be5d74, 0x80deb1fe,
        0x9bdc06a7, 0xc19bf174, 0xe49b69c1, 0xefbe4786, 0x0fc19dc6, 0x240ca1cc, 0x2de92c6f,
        0x4a7484aa, 0x5cb0a9dc, 0x76f988da, 0x983e5152, 0xa831c66d, 0xb00327c8, 0xbf597fc7,
        0xc6e00bf3, 0xd5a79147, 0x06ca6351, 0x14292967, 0x27b70a85, 0x2e1b2138, 0x4d2c6dfc,
        0x53380d13, 0x650a7354, 0x766a0abb, 0x81c2c92e, 0x92722c85, 0xa2bfe8a1, 0xa81a664b,
        0xc24b8b70, 0xc76c51a3, 0xd192e819, 0xd6990624, 0xf40e3585, 0x106aa070, 0x19a4c116,
        0x1e376c08, 0x2748774c, 0x34b0bcb5, 0x391c0cb3, 0x4ed8aa4a, 0x5b9cca4f, 0x682e6ff3,
        0x748f82ee, 0x78a5636f, 0x84c87814, 0x8cc70208, 0x90befffa, 0xa4506ceb, 0xbef9a3f7,
        0xc67178f2};
    std::uint32_t w[64];
    for (int i = 0; i < 16; ++i)
      w[i] = (std::uint32_t(block_[4 * i]) << 24) | (std::uint32_t(block_[4 * i + 1]) << 16) |
             (std::uint32_t(block_[4 * i + 2]) << 8) | std::uint32_t(block_[4 * i + 3]);
    for (int i = 16; i < 64; ++i) {
      std::uint32_t s0 = rotr(w[i - 15], 7) ^ rotr(w[i - 15], 18) ^ (w[i - 15] >> 3);
      std::uint32_t s1 = rotr(w[i - 2], 17) ^ rotr(w[i - 2], 19) ^ (w[i - 2] >> 10);
      w[i] = w[i - 16] + s0 + w[i - 7] + s1;
    }
    std::uint32_t a = h_[0], b = h_[1], c = h_[2], d = h_[3], e = h_[4], f = h_[5], g = h_[6],
                  h = h_[7];
    for (int i = 0; i < 64; ++i) {
      std::uint32_t t1 = h + (rotr(e, 6) ^ rotr(e, 11) ^ rotr(e, 25)) + ((e & f) ^ (~e & g)) +
                         k[i] + w[i];
      std::uint32_t t2 = (rotr(a, 2) ^ rotr(a, 13) ^ rotr(a, 22)) + ((a & b) ^ (a & c) ^ (b & c));
      h = g;
      g = f;
      f = e;
      e = d + t1;
      d = c;
      c = b;
      b = a;
      a = t1 + t2;
    }
    h_[0] += a;
    h_[1] += b;
    h_[2] += c;
    h_[3] += d;
    h_[4] += e;
    h_[5] += f;
    h_[6] += g;
    h_[7] += h;
  }
  std::uint32_t h_[8] = {0x6a09e667, 0xbb67ae85, 0x3c6ef372, 0xa54ff53a,
                         0x510e527f, 0x9b05688c, 0x1f83d9ab, 0x5be0cd19};
  unsigned char block_[64] = {};
  std::size_t fill_ = 0;
  std::uint64_t bits_ = 0;
};

// ------------------------------------------------------------------------------- JSON
// Enough of RFC 8259 for the manifest: objects, arrays, strings (escapes, \u to UTF-8),
// numbers, true/false/null. Throws std::runtime_error with the byte offset on bad input.

struct Json {
  enum class Type { kNull, kBool, kNumber, kString, kArray, kObject } type = Type::kNull;
  bool boolean = false;
  double number = 0.0;
  std::string string;
  std::vector<Json> array;
  std::map<std::string, Json> object;

  const Json* get(const std::string& key) const {
    if (type != Type::kObject) return nullptr;
    auto it = object.find(key);
    return it == object.end() ? nullptr : &it->second;
  }
};

class JsonParser {
 public:
  explicit JsonParser(const std::string& text) : s_(text) {}
  Json parse() {
    Json v = value();
    skip();
    if (i_ != s_.size()) error("trailing characters");
    return v;
  }

 private:
  [[noreturn]] void error(const std::string& what) {
    throw std::runtime_error("JSON: " + what + " at byte " + std::to_string(i_));
  }
  void skip() {
    while (i_ < s_.size() && std::strchr(" \t\r\n", s_[i_]) && s_[i_] != '\0') ++i_;
  }
  char peek() {
    skip();
    if (i_ >= s_.size()) error("unexpected end");
    return s_[i_];
  }
  void expect(char c) {
    if (peek() != c) error(std::string("expected '") + c + "'");
    ++i_;
  }
  Json value() {
    if (++depth_ > 64) error("nesting too deep");
    Json v;
    char c = peek();
    if (c == '{') {
      v.type = Json::Type::kObject;
      ++i_;
      if (peek() == '}') {
        ++i_;
      } else {
        while (true) {
          std::string key = str();
          expect(':');
          v.object[key] = value();
          if (peek() == ',') {
            ++i_;
            continue;
          }
          expect('}');
          break;
        }
      }
    } else if (c == '[') {
      v.type = Json::Type::kArray;
      ++i_;
      if (peek() == ']') {
        ++i_;
      } else {
        while (true) {
          v.array.push_back(value());
          if (peek() == ',') {
            ++i_;
            continue;
          }
          expect(']');
          break;
        }
      }
    } else if (c == '"') {
      v.type = Json::Type::kString;
      v.string = str();
    } else if (s_.compare(i_, 4, "true") == 0) {
      v.type = Json::Type::kBool;
      v.boolean = true;
      i_ += 4;
    } else if (s_.compare(i_, 5, "false") == 0) {
      v.type = Json::Type::kBool;
      i_ += 5;
    } else if (s_.compare(i_, 4, "null") == 0) {
      i_ += 4;
    } else if (c == '-' || (c >= '0' && c <= '9')) {
      std::size_t start = i_;
      while (i_ < s_.size() && std::strchr("+-0123456789.eE", s_[i_]) && s_[i_] != '\0') ++i_;
      const std::string text = s_.substr(start, i_ - start);
      char* end = nullptr;
      v.type = Json::Type::kNumber;
      v.number = std::strtod(text.c_str(), &end);
      if (end != text.c_str() + text.size()) error("bad number '" + text + "'");
    } else {
      error(std::string("unexpected '") + c + "'");
    }
    --depth_;
    return v;
  }
  std::string str() {
    expect('"');
    std::string out;
    while (true) {
      if (i_ >= s_.size()) error("unterminated string");
      char c = s_[i_++];
      if (c == '"') break;
      if (static_cast<unsigned char>(c) < 0x20) error("control character in string");
      if (c != '\\') {
        out += c;
        continue;
      }
      if (i_ >= s_.size()) error("unterminated escape");
      char e = s_[i_++];
      switch (e) {
        case '"': out += '"'; break;
        case '\\': out += '\\'; break;
        case '/': out += '/'; break;
        case 'b': out += '\b'; break;
        case 'f': out += '\f'; break;
        case 'n': out += '\n'; break;
        case 'r': out += '\r'; break;
        case 't': out += '\t'; break;
        case 'u': {
          unsigned code = hex4();
          if (code >= 0xD800 && code < 0xDC00) {  // surrogate pair
            if (s_.compare(i_, 2, "\\u") != 0) error("lone surrogate");
            i_ += 2;
            unsigned low = hex4();
            if (low < 0xDC00 || low > 0xDFFF) error("bad surrogate pair");
            code = 0x10000 + ((code - 0xD800) << 10) + (low - 0xDC00);
          }
          utf8(code, &out);
          break;
        }
        default: error(std::string("bad escape '\\") + e + "'");
      }
    }
    return out;
  }
  unsigned hex4() {
    if (i_ + 4 > s_.size()) error("short \\u escape");
    unsigned v = 0;
    for (int k = 0; k < 4; ++k) {
      char h = s_[i_++];
      v <<= 4;
      if (h >= '0' && h <= '9') v |= h - '0';
      else if (h >= 'a' && h <= 'f') v |= h - 'a' + 10;
      else if (h >= 'A' && h <= 'F') v |= h - 'A' + 10;
      else error("bad hex digit in \\u escape");
    }
    return v;
  }
  static void utf8(unsigned c, std::string* out) {
    if (c < 0x80) {
      *out += static_cast<char>(c);
    } else if (c < 0x800) {
      *out += static_cast<char>(0xC0 | (c >> 6));
      *out += static_cast<char>(0x80 | (c & 0x3F));
    } else if (c < 0x10000) {
      *out += static_cast<char>(0xE0 | (c >> 12));
      *out += static_cast<char>(0x80 | ((c >> 6) & 0x3F));
      *out += static_cast<char>(0x80 | (c & 0x3F));
    } else {
      *out += static_cast<char>(0xF0 | (c >> 18));
      *out += static_cast<char>(0x80 | ((c >> 12) & 0x3F));
      *out += static_cast<char>(0x80 | ((c >> 6) & 0x3F));
      *out += static_cast<char>(0x80 | (c & 0x3F));
    }
  }
  const std::string& s_;
  std::size_t i_ = 0;
  int depth_ = 0;
};

bool read_file(const std::string& path, std::string* out) {
  std::ifstream in(path, std::ios::binary);
  if (!in) return false;
  std::ostringstream buf;
  buf << in.rdbuf();
  *out = buf.str();
  return static_cast<bool>(in) || in.eof();
}

std::vector<std::string> split(const std::string& text, char sep) {
  std::vector<std::string> out;
  std::stringstream stream(text);
  std::string item;
  while (std::getline(stream, item, sep)) out.push_back(item);
  return out;
}

// ------------------------------------------------------------------------------- CPU

struct CpuId {
  unsigned l1_ecx = 0, l1_edx = 0, l7_ebx = 0, ext_ecx = 0;
  bool ymm_os = false, zmm_os = false;
  CpuId() {
    unsigned a, b, c, d;
    if (__get_cpuid(1, &a, &b, &c, &d)) {
      l1_ecx = c;
      l1_edx = d;
    }
    if (__get_cpuid_count(7, 0, &a, &b, &c, &d)) l7_ebx = b;
    if (__get_cpuid(0x80000001, &a, &b, &c, &d)) ext_ecx = c;
    if (l1_ecx & (1u << 27)) {  // OSXSAVE: the OS saves the extended registers it enabled
      unsigned lo, hi;
      __asm__ volatile("xgetbv" : "=a"(lo), "=d"(hi) : "c"(0));
      ymm_os = (lo & 0x6) == 0x6;
      zmm_os = (lo & 0xE6) == 0xE6;
    }
  }
  bool has(const std::string& f) const {
    auto l1c = [&](int bit) { return (l1_ecx >> bit) & 1u; };
    auto l1d = [&](int bit) { return (l1_edx >> bit) & 1u; };
    auto l7b = [&](int bit) { return (l7_ebx >> bit) & 1u; };
    static const std::map<std::string, int> edx = {{"fpu", 0},   {"cx8", 8},   {"cmov", 15},
                                                   {"mmx", 23},  {"fxsr", 24}, {"sse", 25},
                                                   {"sse2", 26}};
    static const std::map<std::string, int> ecx = {{"sse3", 0},    {"ssse3", 9},   {"fma", 12},
                                                   {"cx16", 13},   {"sse4_1", 19}, {"sse4_2", 20},
                                                   {"movbe", 22},  {"popcnt", 23}, {"xsave", 26},
                                                   {"avx", 28},    {"f16c", 29}};
    static const std::map<std::string, int> l7 = {{"bmi1", 3},      {"avx2", 5},
                                                  {"bmi2", 8},      {"avx512f", 16},
                                                  {"avx512dq", 17}, {"avx512cd", 28},
                                                  {"avx512bw", 30}, {"avx512vl", 31}};
    const bool ymm_feature = f == "avx" || f == "avx2" || f == "fma" || f == "f16c";
    if (auto it = edx.find(f); it != edx.end()) return l1d(it->second);
    if (auto it = ecx.find(f); it != ecx.end()) return l1c(it->second) && (!ymm_feature || ymm_os);
    if (auto it = l7.find(f); it != l7.end()) {
      if (f.rfind("avx512", 0) == 0) return l7b(it->second) && zmm_os;
      return l7b(it->second) && (!ymm_feature || ymm_os);
    }
    if (f == "lahf_lm") return ext_ecx & 1u;
    if (f == "abm") return (ext_ecx >> 5) & 1u;
    return false;  // a feature this consumer cannot test: treated as missing
  }
};

struct Manifest {
  std::string schema;
  std::vector<std::string> subtasks, joints, cpu_features;
  std::string cpu_baseline;
  double dt_s = 0.0;
  std::map<std::string, std::string> file_sha256;
  bool has_example = false;
  Request example;
};

Status read_manifest(const std::string& dir, Manifest* m, std::string* error) {
  const std::string path = (fs::path(dir) / "manifest.json").string();
  std::string text;
  if (!read_file(path, &text)) return fail(error, Status::kIntegrity, path + ": cannot read");
  Json root;
  try {
    root = JsonParser(text).parse();
  } catch (const std::exception& exc) {
    return fail(error, Status::kIntegrity, path + ": " + exc.what());
  }
  auto need = [&](const Json* v, Json::Type t, const std::string& key) {
    if (!v || v->type != t) throw std::runtime_error(path + ": missing or malformed '" + key + "'");
    return v;
  };
  try {
    if (root.type != Json::Type::kObject) throw std::runtime_error(path + ": not an object");
    m->schema = need(root.get("schema_version"), Json::Type::kString, "schema_version")->string;
    if (m->schema.substr(0, m->schema.find('.')) != "1")
      throw std::runtime_error(path + ": schema_version " + m->schema +
                               " is not readable by this consumer (1.x)");
    for (const auto& s : need(root.get("subtasks"), Json::Type::kArray, "subtasks")->array)
      m->subtasks.push_back(s.string);
    for (const auto& s : need(root.get("joints"), Json::Type::kArray, "joints")->array)
      m->joints.push_back(s.string);
    const Json* grid = need(root.get("time_grid"), Json::Type::kObject, "time_grid");
    m->dt_s = need(grid->get("dt_s"), Json::Type::kNumber, "time_grid.dt_s")->number;
    const Json* cpu = need(root.get("cpu_baseline"), Json::Type::kObject, "cpu_baseline");
    m->cpu_baseline = need(cpu->get("name"), Json::Type::kString, "cpu_baseline.name")->string;
    for (const auto& f : need(cpu->get("required_features"), Json::Type::kArray,
                              "cpu_baseline.required_features")->array)
      m->cpu_features.push_back(f.string);
    if (const Json* ex = root.get("example_request"); ex && ex->type == Json::Type::kObject) {
      auto fill = [&](const char* key, double* dst, std::size_t n) {
        const Json* v = need(ex->get(key), Json::Type::kArray, std::string("example_request.") + key);
        if (v->array.size() != n) throw std::runtime_error(path + ": example_request." + key);
        for (std::size_t k = 0; k < n; ++k) dst[k] = v->array[k].number;
      };
      m->example.subtask_index = static_cast<std::int64_t>(
          need(ex->get("subtask_index"), Json::Type::kNumber, "example_request.subtask_index")
              ->number);
      fill("context", m->example.context.data(), kContext);
      fill("arm_lengths", m->example.arm_lengths.data(), 2);
      fill("q_start", m->example.q_start.data(), kJoints);
      fill("qd_start", m->example.qd_start.data(), kJoints);
      m->has_example = true;
    }
    const Json* files = need(root.get("files"), Json::Type::kObject, "files");
    for (const auto& [name, info] : files->object)
      m->file_sha256[name] = need(info.get("sha256"), Json::Type::kString,
                                  "files." + name + ".sha256")->string;
  } catch (const std::exception& exc) {
    return fail(error, Status::kIntegrity, exc.what());
  }
  if (!m->file_sha256.count("planner_aoti.pt2"))
    return fail(error, Status::kIntegrity, path + ": lists no planner_aoti.pt2");
  return Status::kOk;
}

Status check_sums(const std::string& dir, const Manifest& m, std::string* error) {
  const std::string sums_path = (fs::path(dir) / "SHA256SUMS").string();
  std::string text;
  if (!read_file(sums_path, &text))
    return fail(error, Status::kIntegrity, sums_path + ": cannot read");
  std::map<std::string, std::string> sums;
  int line_no = 0;
  for (const auto& line : split(text, '\n')) {
    ++line_no;
    if (line.empty()) continue;
    const auto sep = line.find("  ");
    const std::string digest = line.substr(0, sep);
    if (sep != 64 || digest.find_first_not_of("0123456789abcdef") != std::string::npos)
      return fail(error, Status::kIntegrity,
                  sums_path + ":" + std::to_string(line_no) + ": not a 'sha256  file' line");
    sums[line.substr(sep + 2)] = digest;
  }
  // The manifest itself: SHA256SUMS is the only record of its hash.
  std::string err;
  const std::string manifest_path = (fs::path(dir) / "manifest.json").string();
  const std::string manifest_hash = sha256_file(manifest_path, &err);
  if (!sums.count("manifest.json") || sums["manifest.json"] != manifest_hash)
    return fail(error, Status::kIntegrity,
                manifest_path + ": SHA-256 does not match SHA256SUMS; changed after export");
  for (const auto& [name, digest] : m.file_sha256) {
    const std::string path = (fs::path(dir) / name).string();
    if (!sums.count(name) || sums[name] != digest)
      return fail(error, Status::kIntegrity,
                  sums_path + ": its hash of " + name + " differs from the manifest's");
    const std::string actual = sha256_file(path, &err);
    if (actual.empty()) return fail(error, Status::kIntegrity, path + ": " + err);
    if (actual != digest)
      return fail(error, Status::kIntegrity,
                  path + ": SHA-256 " + actual.substr(0, 16) + "... does not match the "
                  "manifest's " + digest.substr(0, 16) + "...; the file was changed after export");
  }
  return Status::kOk;
}

// Restores TMPDIR and removes the private extraction directory on every path out.
class PrivateTmpdir {
 public:
  PrivateTmpdir() {
    const char* old = std::getenv("TMPDIR");
    if (old) old_ = old, had_old_ = true;
    std::string base = (had_old_ ? old_ : std::string("/tmp")) + "/exo-planner-XXXXXX";
    std::vector<char> buf(base.begin(), base.end());
    buf.push_back('\0');
    if (::mkdtemp(buf.data())) {
      path_ = buf.data();
      ::setenv("TMPDIR", path_.c_str(), 1);
    }
  }
  ~PrivateTmpdir() {
    if (had_old_) ::setenv("TMPDIR", old_.c_str(), 1);
    else ::unsetenv("TMPDIR");
    if (!path_.empty()) {
      std::error_code ec;
      fs::remove_all(path_, ec);
    }
  }
  bool ok() const { return !path_.empty(); }

 private:
  std::string old_, path_;
  bool had_old_ = false;
};

struct InputSpec {
  const char* name;
  c10::ScalarType dtype;
  std::vector<int64_t> shape;
};

const InputSpec kInputs[5] = {
    {"subtask_index", c10::kLong, {1}},
    {"context", c10::kDouble, {1, kContext}},
    {"arm_lengths", c10::kDouble, {1, 2}},
    {"q_start", c10::kDouble, {1, kJoints}},
    {"qd_start", c10::kDouble, {1, kJoints}},
};

std::string shape_text(c10::IntArrayRef s) {
  std::string out = "[";
  for (std::size_t i = 0; i < s.size(); ++i) out += (i ? "," : "") + std::to_string(s[i]);
  return out + "]";
}

}  // namespace

std::string sha256_hex(const std::string& bytes) {
  Sha256 h;
  h.update(reinterpret_cast<const unsigned char*>(bytes.data()), bytes.size());
  return h.hex();
}

std::string sha256_file(const std::string& path, std::string* error) {
  std::ifstream in(path, std::ios::binary);
  if (!in) {
    if (error) *error = "cannot open";
    return "";
  }
  Sha256 h;
  std::vector<char> buf(1 << 20);
  while (in) {
    in.read(buf.data(), static_cast<std::streamsize>(buf.size()));
    h.update(reinterpret_cast<const unsigned char*>(buf.data()),
             static_cast<std::size_t>(in.gcount()));
  }
  if (in.bad()) {
    if (error) *error = "read error";
    return "";
  }
  return h.hex();
}

std::vector<std::string> missing_cpu_features(const std::vector<std::string>& required) {
  static const CpuId cpu;
  std::vector<std::string> missing;
  for (const auto& f : required)
    if (!cpu.has(f)) missing.push_back(f);
  return missing;
}

Status verify_artifact(const std::string& artifact_dir, std::string* error,
                       std::vector<std::string>* required_cpu_features,
                       std::string* cpu_baseline) {
  Manifest m;
  if (Status s = read_manifest(artifact_dir, &m, error); s != Status::kOk) return s;
  // The manifest's own hash first: a changed manifest could name other CPU features.
  if (Status s = check_sums(artifact_dir, m, error); s != Status::kOk) return s;
  const auto missing = missing_cpu_features(m.cpu_features);
  if (!missing.empty()) {
    std::string list;
    for (const auto& f : missing) list += (list.empty() ? "" : " ") + f;
    return fail(error, Status::kUnsupportedCpu,
                artifact_dir + "/planner_aoti.pt2: compiled for " + m.cpu_baseline +
                    "; this CPU lacks " + list +
                    " (export again with export.cpu_baseline set to a level this CPU has)");
  }
  if (required_cpu_features) *required_cpu_features = m.cpu_features;
  if (cpu_baseline) *cpu_baseline = m.cpu_baseline;
  return Status::kOk;
}

// ------------------------------------------------------------------------------- Planner

struct Planner::Impl {
  std::unique_ptr<torch::inductor::AOTIModelPackageLoader> loader;
  Manifest manifest;
  std::unordered_map<std::string, std::string> metadata;
  std::map<int, std::string> status_text;
};

Planner::Planner() : impl_(std::make_unique<Impl>()) {}
Planner::~Planner() = default;

Status Planner::open(const std::string& artifact_dir, std::string* error) {
  try {
    Manifest m;
    if (Status s = read_manifest(artifact_dir, &m, error); s != Status::kOk) return s;
    if (Status s = verify_artifact(artifact_dir, error); s != Status::kOk) return s;
    const std::string package = (fs::path(artifact_dir) / "planner_aoti.pt2").string();
    std::unique_ptr<torch::inductor::AOTIModelPackageLoader> loader;
    {
      PrivateTmpdir tmp;  // the extracted package is deleted once it is loaded
      if (!tmp.ok()) return fail(error, Status::kRuntimeError, "cannot create a temp directory");
      loader = std::make_unique<torch::inductor::AOTIModelPackageLoader>(package, "model", true);
    }
    auto metadata = loader->get_metadata();
    auto it = metadata.find("exo_lbd.cpu_baseline");
    if (it == metadata.end() || it->second != m.cpu_baseline)
      return fail(error, Status::kIntegrity,
                  package + ": package metadata disagrees with the manifest's cpu_baseline");
    std::map<int, std::string> text;
    for (int bit = 1; bit <= 0x8000; bit <<= 1) {
      auto t = metadata.find("exo_lbd.status." + std::to_string(bit));
      if (t != metadata.end()) text[bit] = t->second;
    }
    impl_->loader = std::move(loader);
    impl_->manifest = std::move(m);
    impl_->metadata = std::move(metadata);
    impl_->status_text = std::move(text);
    return Status::kOk;
  } catch (const std::exception& exc) {
    return fail(error, Status::kRuntimeError, artifact_dir + ": " + exc.what());
  }
}

Status Planner::plan_tensors(const std::vector<at::Tensor>& inputs,
                             std::vector<at::Tensor>* outputs, std::string* error) {
  if (!impl_->loader) return fail(error, Status::kNotOpen, "plan before a successful open");
  if (inputs.size() != 5)
    return fail(error, Status::kBadInput,
                "the planner takes 5 inputs (subtask_index, context, arm_lengths, q_start, "
                "qd_start), got " + std::to_string(inputs.size()));
  for (std::size_t k = 0; k < 5; ++k) {
    const auto& spec = kInputs[k];
    const at::Tensor& x = inputs[k];
    const std::string name = spec.name;
    if (!x.defined()) return fail(error, Status::kBadInput, name + ": undefined tensor");
    if (x.device().type() != c10::DeviceType::CPU)
      return fail(error, Status::kBadInput, name + ": not on the CPU");
    if (x.scalar_type() != spec.dtype)
      return fail(error, Status::kBadInput,
                  name + ": dtype " + std::string(c10::toString(x.scalar_type())) + ", expected " +
                      c10::toString(spec.dtype));
    if (x.sizes().vec() != spec.shape)
      return fail(error, Status::kBadInput,
                  name + ": shape " + shape_text(x.sizes()) + ", expected " +
                      shape_text(spec.shape) + " (batch 1)");
    // Row-major strides exactly, as the package checks them (a size-1 dim included).
    std::vector<int64_t> stride(spec.shape.size(), 1);
    for (int d = static_cast<int>(spec.shape.size()) - 2; d >= 0; --d)
      stride[d] = stride[d + 1] * spec.shape[d + 1];
    if (x.strides().vec() != stride || x.storage_offset() < 0)
      return fail(error, Status::kBadInput,
                  name + ": strides " + shape_text(x.strides()) + ", expected row-major " +
                      shape_text(stride) + " (pass x.contiguous() or a fresh tensor)");
  }
  try {
    torch::NoGradGuard no_grad;
    *outputs = impl_->loader->run(inputs);
  } catch (const std::exception& exc) {
    return fail(error, Status::kRuntimeError, exc.what());
  }
  if (outputs->size() != 4)
    return fail(error, Status::kRuntimeError, "the package returned " +
                std::to_string(outputs->size()) + " outputs, expected 4");
  // The AOTI runtime hands back views of buffers it reuses on the next run(): a caller that
  // keeps a plan while planning the next would see it change under it.
  for (auto& t : *outputs) t = t.clone();
  return Status::kOk;
}

Status Planner::plan(const Request& r, Trajectory* out, std::string* error) {
  if (!impl_->loader) return fail(error, Status::kNotOpen, "plan before a successful open");
  auto f64 = torch::TensorOptions().dtype(torch::kFloat64);
  std::vector<at::Tensor> inputs = {
      torch::full({1}, r.subtask_index, torch::TensorOptions().dtype(torch::kInt64)),
      torch::empty({1, kContext}, f64), torch::empty({1, 2}, f64),
      torch::empty({1, kJoints}, f64), torch::empty({1, kJoints}, f64)};
  std::memcpy(inputs[1].data_ptr<double>(), r.context.data(), sizeof(double) * kContext);
  std::memcpy(inputs[2].data_ptr<double>(), r.arm_lengths.data(), sizeof(double) * 2);
  std::memcpy(inputs[3].data_ptr<double>(), r.q_start.data(), sizeof(double) * kJoints);
  std::memcpy(inputs[4].data_ptr<double>(), r.qd_start.data(), sizeof(double) * kJoints);
  std::vector<at::Tensor> o;
  if (Status s = plan_tensors(inputs, &o, error); s != Status::kOk) return s;
  out->dt_s = impl_->manifest.dt_s;
  out->status = o[3].item<int64_t>();
  out->n_valid = o[2].item<int64_t>();
  out->q.clear();
  out->qd.clear();
  if (out->status != 0) {
    if (error) *error = "refused: " + describe_status(out->status);
    return Status::kRefused;
  }
  const at::Tensor q = o[0].contiguous(), qd = o[1].contiguous();
  if (out->n_valid <= 0 || out->n_valid > q.size(1))
    return fail(error, Status::kRuntimeError, "n_valid out of range");
  const std::size_t n = static_cast<std::size_t>(out->n_valid) * kJoints;
  out->q.assign(q.data_ptr<double>(), q.data_ptr<double>() + n);
  out->qd.assign(qd.data_ptr<double>(), qd.data_ptr<double>() + n);
  return Status::kOk;
}

StatusDetail Planner::decode_status(std::int64_t status) const {
  StatusDetail d;
  const std::int64_t reasons = status & 0xFFFF;
  for (int bit = 1; bit <= 0x8000; bit <<= 1) {
    if (!(reasons & bit)) continue;
    auto it = impl_->status_text.find(bit);
    d.reasons.push_back(it == impl_->status_text.end() ? "unknown status bit " + std::to_string(bit)
                                                       : it->second);
  }
  const int joint = static_cast<int>((status >> 16) & 0xF);
  const std::int64_t sample = status >> 20;
  d.joint = joint < kJoints ? joint : -1;
  d.sample = sample > 0 ? sample - 1 : -1;
  return d;
}

std::string Planner::describe_status(std::int64_t status) const {
  const StatusDetail d = decode_status(status);
  std::string out;
  for (const auto& r : d.reasons) out += (out.empty() ? "" : "; ") + r;
  if (d.joint >= 0 || d.sample >= 0) {
    out += " (";
    if (d.joint >= 0) {
      const auto& joints = impl_->manifest.joints;
      out += "joint " + (static_cast<std::size_t>(d.joint) < joints.size()
                             ? joints[d.joint] : std::to_string(d.joint));
    }
    if (d.sample >= 0) out += std::string(d.joint >= 0 ? ", " : "") + "sample " +
                              std::to_string(d.sample);
    out += ")";
  }
  return out;
}

const std::vector<std::string>& Planner::subtasks() const { return impl_->manifest.subtasks; }
const std::vector<std::string>& Planner::joints() const { return impl_->manifest.joints; }
double Planner::dt_s() const { return impl_->manifest.dt_s; }
const std::string& Planner::cpu_baseline() const { return impl_->manifest.cpu_baseline; }

bool Planner::example_request(Request* out) const {
  if (!impl_->manifest.has_example) return false;
  *out = impl_->manifest.example;
  return true;
}

std::int64_t Planner::subtask_index(const std::string& name) const {
  const auto& s = impl_->manifest.subtasks;
  auto it = std::find(s.begin(), s.end(), name);
  return it == s.end() ? -1 : static_cast<std::int64_t>(it - s.begin());
}

}  // namespace exo
