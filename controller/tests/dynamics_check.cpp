// dynamics_check: controller/src/dynamics.{h,cpp} driven from JSON, for
// tests/controller/test_native_dynamics.py and for timing.
//
//   dynamics_check INPUT.json                  torques of INPUT's trajectory, as JSON on stdout
//   dynamics_check INPUT.json --sin-cos        sin and cos of INPUT's "x", as JSON on stdout
//   dynamics_check INPUT.json --bench N [--samples T]
//                                              N timed calls on T (default 1868) samples of
//                                              random motion with INPUT's device and arm;
//                                              prints target, median_us, p99_us, min_us
//
// INPUT: {"device": {DeviceModel member: number or nested lists}, "upper_arm": m,
// "forearm": m, "q", "qd", "qdd": 5 lists of n numbers (joint-major), optional "stride" (>= n:
// the driver lays the rows out that far apart, fills the gaps of the inputs with NaN and checks
// that the gaps of tau are left alone)}. Numbers may also be the strings "nan", "inf", "-inf"
// (JSON has neither), and non-finite outputs are written so too. Output numbers are written
// with round-trip precision. Exit 0 on success, 1 on a bad input or failed layout check.
#include <nlohmann/json.hpp>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <iostream>
#include <limits>
#include <random>
#include <stdexcept>
#include <string>
#include <vector>

#include "dynamics.h"

namespace {

using nlohmann::json;

double number(const json& v) {
  if (v.is_number()) return v.get<double>();
  if (v.is_string()) {
    const std::string s = v.get<std::string>();
    if (s == "nan") return std::numeric_limits<double>::quiet_NaN();
    if (s == "inf") return std::numeric_limits<double>::infinity();
    if (s == "-inf") return -std::numeric_limits<double>::infinity();
  }
  throw std::runtime_error("not a number: " + v.dump());
}

json out_number(double x) {
  if (std::isnan(x)) return "nan";
  if (std::isinf(x)) return x > 0 ? "inf" : "-inf";
  return x;
}

void fill(const json& v, double* out, std::size_t count, const char* name) {
  if (!v.is_array() || v.size() != count) {
    throw std::runtime_error(std::string(name) + ": expected " + std::to_string(count) +
                             " entries");
  }
  for (std::size_t i = 0; i < count; ++i) out[i] = number(v[i]);
}

template <std::size_t R, std::size_t C>
void fill2(const json& v, double (&out)[R][C], const char* name) {
  if (!v.is_array() || v.size() != R) {
    throw std::runtime_error(std::string(name) + ": expected " + std::to_string(R) + " rows");
  }
  for (std::size_t r = 0; r < R; ++r) fill(v[r], out[r], C, name);
}

exo::DeviceModel device_of(const json& d) {
  exo::DeviceModel m{};
  fill(d.at("exo_mass"), m.exo_mass, 5, "exo_mass");
  fill2(d.at("exo_com_offset"), m.exo_com_offset, "exo_com_offset");
  fill(d.at("exo_com_fraction"), m.exo_com_fraction, 5, "exo_com_fraction");
  fill2(d.at("exo_inertia_diag"), m.exo_inertia_diag, "exo_inertia_diag");
  fill(d.at("segment_mass_fraction"), m.segment_mass_fraction, 3, "segment_mass_fraction");
  fill(d.at("segment_com_fraction"), m.segment_com_fraction, 3, "segment_com_fraction");
  fill2(d.at("segment_gyration"), m.segment_gyration, "segment_gyration");
  m.hand_length_ratio = number(d.at("hand_length_ratio"));
  m.body_mass_kg = number(d.at("body_mass_kg"));
  m.gravity = number(d.at("gravity"));
  return m;
}

json read_json(const char* path) {
  std::ifstream in(path);
  if (!in) throw std::runtime_error(std::string("cannot open ") + path);
  return json::parse(in);
}

int torques(const json& in) {
  const exo::ArmDynamics arm = exo::arm_dynamics(device_of(in.at("device")),
                                                 number(in.at("upper_arm")),
                                                 number(in.at("forearm")));
  const std::size_t n = in.at("q").at(0).size();
  const std::size_t stride = in.contains("stride") ? in["stride"].get<std::size_t>() : n;
  if (stride < n) throw std::runtime_error("stride < n");
  const double nan = std::numeric_limits<double>::quiet_NaN();
  const double sentinel = 12345.678;
  std::vector<double> q(5 * stride, nan), qd(5 * stride, nan), qdd(5 * stride, nan),
      tau(5 * stride, sentinel);
  const char* names[3] = {"q", "qd", "qdd"};
  std::vector<double>* arrays[3] = {&q, &qd, &qdd};
  for (int a = 0; a < 3; ++a) {
    const json& rows = in.at(names[a]);
    if (!rows.is_array() || rows.size() != 5) {
      throw std::runtime_error(std::string(names[a]) + ": expected 5 rows");
    }
    for (int j = 0; j < 5; ++j) fill(rows[j], arrays[a]->data() + j * stride, n, names[a]);
  }
  exo::inverse_dynamics(arm, n, stride, q.data(), qd.data(), qdd.data(), tau.data());
  for (int j = 0; j < 5; ++j) {
    for (std::size_t t = n; t < stride; ++t) {
      if (!(tau[j * stride + t] == sentinel)) {
        std::fprintf(stderr, "tau written outside its rows (joint %d, offset %zu)\n", j, t);
        return 1;
      }
    }
  }
  json out = json::array();
  for (int j = 0; j < 5; ++j) {
    json row = json::array();
    for (std::size_t t = 0; t < n; ++t) row.push_back(out_number(tau[j * stride + t]));
    out.push_back(row);
  }
  std::cout << json{{"tau", out},
                    {"target", exo::dynamics_target()},
                    {"zero_pattern", exo::zero_pattern_name(exo::zero_pattern(arm))}}
                   .dump()
            << "\n";
  return 0;
}

int sin_cos(const json& in) {
  const json& xs = in.at("x");
  std::vector<double> x(xs.size()), s(xs.size()), c(xs.size());
  fill(xs, x.data(), x.size(), "x");
  exo::sin_cos(x.size(), x.data(), s.data(), c.data());
  json js = json::array(), jc = json::array();
  for (std::size_t i = 0; i < x.size(); ++i) {
    js.push_back(out_number(s[i]));
    jc.push_back(out_number(c[i]));
  }
  std::cout << json{{"sin", js}, {"cos", jc}, {"target", exo::dynamics_target()}}.dump() << "\n";
  return 0;
}

int bench(const json& in, long iterations, std::size_t n) {
  const exo::ArmDynamics arm = exo::arm_dynamics(device_of(in.at("device")),
                                                 number(in.at("upper_arm")),
                                                 number(in.at("forearm")));
  std::mt19937_64 rng(7);
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  std::vector<double> q(5 * n), qd(5 * n), qdd(5 * n), tau(5 * n);
  for (std::size_t i = 0; i < 5 * n; ++i) {
    q[i] = 2.0 * u(rng);
    qd[i] = 3.0 * u(rng);
    qdd[i] = 20.0 * u(rng);
  }
  std::vector<double> us;
  us.reserve(static_cast<std::size_t>(iterations));
  double sink = 0.0;
  for (long r = -iterations / 10 - 1; r < iterations; ++r) {  // the first tenth warms up
    const auto t0 = std::chrono::steady_clock::now();
    exo::inverse_dynamics(arm, n, n, q.data(), qd.data(), qdd.data(), tau.data());
    const auto t1 = std::chrono::steady_clock::now();
    sink += tau[static_cast<std::size_t>(r + iterations) % tau.size()];
    if (r >= 0) us.push_back(std::chrono::duration<double, std::micro>(t1 - t0).count());
  }
  std::sort(us.begin(), us.end());
  const std::size_t count = us.size();
  std::printf("inverse_dynamics target=%s zero_pattern=%s samples=%zu iterations=%zu "
              "median_us=%.2f p99_us=%.2f min_us=%.2f (checksum %.6g)\n",
              exo::dynamics_target(), exo::zero_pattern_name(exo::zero_pattern(arm)), n, count,
              us[count / 2], us[count * 99 / 100], us[0], sink);
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  try {
    std::vector<std::string> args(argv + 1, argv + argc);
    if (args.size() == 2 && args[1] == "--sin-cos") return sin_cos(read_json(args[0].c_str()));
    if (args.size() == 1) return torques(read_json(args[0].c_str()));
    if ((args.size() == 3 || args.size() == 5) && args[1] == "--bench") {
      const long iterations = std::stol(args[2]);
      std::size_t n = 1868;
      if (args.size() == 5) {
        if (args[3] != "--samples") throw std::runtime_error("unknown option " + args[3]);
        n = std::stoul(args[4]);
      }
      if (iterations < 1 || n < 1) throw std::runtime_error("--bench N and --samples T >= 1");
      return bench(read_json(args[0].c_str()), iterations, n);
    }
    std::fprintf(stderr,
                 "usage: dynamics_check INPUT.json [--sin-cos | --bench N [--samples T]]\n");
    return 1;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "dynamics_check: %s\n", e.what());
    return 1;
  }
}
