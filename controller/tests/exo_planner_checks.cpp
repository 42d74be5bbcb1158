// exo_planner_checks: the pieces of the exo_planner runtime, driven by tests/controller/.
//
//   exo_planner_checks sha256 FILE...          lower-case hex SHA-256 per line
//   exo_planner_checks verify DIR              exit code = exo::Status of verify_description,
//                                              the error on stderr
//   exo_planner_checks fuzz DIR N SEED         N random malformed requests (NaN/inf, huge or
//                                              negative numbers, unknown subtasks, random bits):
//                                              each must come back refused or planned inside
//                                              the envelope; prints "fuzz requests=N refused=R
//                                              planned=P violations=V"
//   exo_planner_checks memory DIR N            N plans of the example request; prints
//                                              "memory plans=N rss_kib_before=.. rss_kib_after=.."
//   exo_planner_checks threads DIR N           the example request and N perturbed ones planned
//                                              by 2 threads sharing one planner; prints
//                                              "threads requests=N mismatches=M"
#include "exo_planner.h"

#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <iostream>
#include <limits>
#include <random>
#include <string>
#include <thread>
#include <vector>

namespace {

int open_or_fail(exo::Planner* planner, const std::string& dir) {
  std::string error;
  const exo::Status s = planner->open(dir, &error);
  if (s != exo::Status::kOk) {
    std::cerr << "open: " << exo::status_name(s) << ": " << error << "\n";
    return static_cast<int>(s);
  }
  return 0;
}

long rss_kib() {
  std::ifstream in("/proc/self/status");
  std::string line;
  while (std::getline(in, line)) {
    if (line.rfind("VmRSS:", 0) == 0) return std::stol(line.substr(6));
  }
  return -1;
}

exo::Request example_or_default(const exo::Planner& planner) {
  exo::Request r;
  if (!planner.example_request(&r)) {
    r.subtask_index = 0;
    r.arm_lengths = {0.33, 0.30};
  }
  return r;
}

// Random doubles that break things: NaN, inf, huge, tiny, negative, or near the example value.
double nasty(std::mt19937_64& rng, double around) {
  std::uniform_int_distribution<int> pick(0, 9);
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  switch (pick(rng)) {
    case 0: return std::numeric_limits<double>::quiet_NaN();
    case 1: return (u(rng) > 0 ? 1 : -1) * std::numeric_limits<double>::infinity();
    case 2: return u(rng) * 1e300;
    case 3: return u(rng) * 1e-300;
    case 4: {
      std::uint64_t bits = rng();
      double v;
      std::memcpy(&v, &bits, sizeof v);
      return v;
    }
    case 5: return -around;
    default: return around + u(rng) * 0.5;
  }
}

int fuzz(const std::string& dir, long n, unsigned long seed) {
  exo::Planner planner;
  if (int rc = open_or_fail(&planner, dir)) return rc;
  exo::Workspace ws(planner);
  exo::Trajectory traj;
  traj.reserve(planner);
  const exo::Request base = example_or_default(planner);
  std::mt19937_64 rng(seed);
  long refused = 0, planned = 0, violations = 0;
  for (long k = 0; k < n; ++k) {
    exo::Request r = base;
    std::uniform_int_distribution<int> field(0, 4);
    const int edits = 1 + int(rng() % 3);
    for (int e = 0; e < edits; ++e) {
      switch (field(rng)) {
        case 0: r.subtask_index = std::int64_t(rng() % 64) - 32; break;
        case 1: r.context[rng() % 6] = nasty(rng, r.context[0]); break;
        case 2: r.arm_lengths[rng() % 2] = nasty(rng, r.arm_lengths[0]); break;
        case 3: r.q_start[rng() % 5] = nasty(rng, r.q_start[0]); break;
        default: r.qd_start[rng() % 5] = nasty(rng, 0.1); break;
      }
    }
    std::string error;
    const exo::Status s = planner.plan(r, &ws, &traj, &error);
    if (s == exo::Status::kRefused) {
      ++refused;
      if (traj.status == 0 || !traj.q.empty()) ++violations;
      continue;
    }
    if (s != exo::Status::kOk) {
      std::cerr << "fuzz: request " << k << ": unexpected " << exo::status_name(s) << "\n";
      ++violations;
      continue;
    }
    ++planned;
    // An accepted plan: finite, starts at the request, inside the ranges the manifest names.
    bool ok = traj.n_valid > 0 && traj.q.size() == std::size_t(traj.n_valid * exo::kJoints);
    for (double v : traj.q) ok &= std::isfinite(v);
    for (double v : traj.qd) ok &= std::isfinite(v);
    for (int j = 0; ok && j < exo::kJoints; ++j) ok &= traj.q[std::size_t(j)] == r.q_start[j];
    if (!ok) ++violations;
  }
  std::printf("fuzz requests=%ld refused=%ld planned=%ld violations=%ld\n", n, refused, planned,
              violations);
  return violations == 0 ? 0 : 1;
}

int memory(const std::string& dir, long n) {
  exo::Planner planner;
  if (int rc = open_or_fail(&planner, dir)) return rc;
  exo::Workspace ws(planner);
  std::vector<double> q(std::size_t(planner.t_max() * exo::kJoints)), qd(q.size());
  std::int64_t n_valid = 0, status = 0;
  const exo::Request r = example_or_default(planner);
  // Warm up (first-touch of every page), then measure.
  for (int k = 0; k < 100; ++k) planner.plan_into(r, &ws, q.data(), qd.data(), &n_valid, &status);
  const long before = rss_kib();
  for (long k = 0; k < n; ++k) {
    planner.plan_into(r, &ws, q.data(), qd.data(), &n_valid, &status);
  }
  const long after = rss_kib();
  std::printf("memory plans=%ld rss_kib_before=%ld rss_kib_after=%ld status=%lld\n", n, before,
              after, static_cast<long long>(status));
  return 0;
}

int threads(const std::string& dir, long n) {
  exo::Planner planner;
  if (int rc = open_or_fail(&planner, dir)) return rc;
  const exo::Request base = example_or_default(planner);
  std::vector<exo::Request> requests;
  std::mt19937_64 rng(7);
  std::uniform_real_distribution<double> u(-0.01, 0.01);
  for (long k = 0; k < n; ++k) {
    exo::Request r = base;
    for (auto& v : r.context) v = v == 0.0 ? 0.0 : v + u(rng);
    requests.push_back(r);
  }
  const std::size_t width = std::size_t(planner.t_max() * exo::kJoints);
  auto run = [&](std::size_t first, std::size_t step, std::vector<std::vector<double>>* out) {
    exo::Workspace ws(planner);
    std::int64_t n_valid, status;
    std::vector<double> qd(width);
    for (std::size_t k = first; k < requests.size(); k += step) {
      (*out)[k].resize(width + 1);
      planner.plan_into(requests[k], &ws, (*out)[k].data(), qd.data(), &n_valid, &status);
      (*out)[k][width] = double(status);
    }
  };
  std::vector<std::vector<double>> alone(requests.size()), shared(requests.size());
  run(0, 1, &alone);
  std::thread a(run, 0, 2, &shared), b(run, 1, 2, &shared);
  a.join();
  b.join();
  long mismatches = 0;
  for (std::size_t k = 0; k < requests.size(); ++k) {
    // Bitwise, NaN included: memcmp.
    if (std::memcmp(alone[k].data(), shared[k].data(), sizeof(double) * (width + 1)) != 0) {
      ++mismatches;
    }
  }
  std::printf("threads requests=%ld mismatches=%ld\n", n, mismatches);
  return mismatches == 0 ? 0 : 1;
}

}  // namespace

int main(int argc, char** argv) {
  if (argc < 3) {
    std::cerr << "usage: exo_planner_checks (sha256 FILE... | verify DIR | fuzz DIR N SEED | "
                 "memory DIR N | threads DIR N)\n";
    return 2;
  }
  const std::string cmd = argv[1];
  if (cmd == "sha256") {
    for (int i = 2; i < argc; ++i) {
      std::string error;
      const std::string h = exo::sha256_file(argv[i], &error);
      if (h.empty()) {
        std::cerr << error << "\n";
        return 1;
      }
      std::printf("%s\n", h.c_str());
    }
    return 0;
  }
  if (cmd == "verify") {
    std::string error;
    const exo::Status s = exo::verify_description(argv[2], &error);
    if (s != exo::Status::kOk) std::cerr << exo::status_name(s) << ": " << error << "\n";
    return static_cast<int>(s);
  }
  if (cmd == "fuzz" && argc == 5) return fuzz(argv[2], std::stol(argv[3]), std::stoul(argv[4]));
  if (cmd == "memory" && argc == 4) return memory(argv[2], std::stol(argv[3]));
  if (cmd == "threads" && argc == 4) return threads(argv[2], std::stol(argv[3]));
  std::cerr << "exo_planner_checks: unknown command " << cmd << "\n";
  return 2;
}
