// exo_plan: plan one subtask with the exo-lbd planner description and print the joint
// trajectory as CSV. A thin command line over the exo_planner library (include/exo_planner.h).
//
//   exo_plan ARTIFACT_DIR (--subtask ID | --subtask-index I) --context X Y Z [X Y Z]
//            --arm UPPER FOREARM --q-start SAA SFE SIE EFE WPS [--qd-start V1 .. V5]
//            [--bench N]
//   exo_plan ARTIFACT_DIR --example [--bench N]   (the manifest's example_request)
//
// ARTIFACT_DIR is data/planner/ (manifest.json, planner.safetensors, SHA256SUMS): every file's
// SHA-256, the schema and every array are checked before a number is used. --example takes the
// whole request from the manifest, so it cannot be combined with any request option (usage
// error, exit 2). Units: metres, radians, seconds (base frame of docs/contracts.md). stdout:
// t,sAA,...,wPS,sAA_vel,...,wPS_vel for the n_valid samples. Exit codes (exo::Status): 0
// planned, 1 runtime error, 2 usage, 3 refused by the safety envelope (stderr names the
// reasons, the joint and the sample), 5 description integrity (file, hash, schema, array).
// --bench N: N more plans of the same request; stderr gets
// cycle_us_median=... p99=... p999=... max=... iterations=N, then one line of the median
// time of each part of plan() (parts_us: request_checks=... torque=...).

#include "exo_planner.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <iostream>
#include <string>
#include <vector>

namespace {

struct Args {
  std::string artifact;
  std::string subtask;
  long long subtask_index = -1;
  bool index_given = false;
  bool example = false;
  std::vector<std::string> request_options;  // given besides --example: a conflict
  std::vector<double> context, arm, q_start, qd_start;
  long long bench = 0;
};

[[noreturn]] void usage(const std::string& why) {
  std::cerr << "exo_plan: " << why << "\n"
            << "usage: exo_plan ARTIFACT_DIR (--subtask ID | --subtask-index I) --context X Y Z "
               "[X Y Z] --arm UPPER FOREARM --q-start Q1..Q5 [--qd-start V1..V5] [--bench N]\n";
  std::exit(static_cast<int>(exo::Status::kUsage));
}

double parse_number(const std::string& text, const std::string& option) {
  // "nan" and "inf" are accepted on purpose: the planner, not the parser, refuses them.
  try {
    std::size_t used = 0;
    double value = std::stod(text, &used);
    if (used == text.size()) return value;
  } catch (const std::exception&) {
  }
  usage("bad number '" + text + "' for " + option);
}

long long parse_integer(const std::string& text, const std::string& option) {
  try {
    std::size_t used = 0;
    long long value = std::stoll(text, &used);
    if (used == text.size()) return value;
  } catch (const std::exception&) {
  }
  usage("bad integer '" + text + "' for " + option);
}

Args parse(int argc, char** argv) {
  Args a;
  if (argc < 2) usage("missing ARTIFACT_DIR");
  a.artifact = argv[1];
  auto take = [&](int& i, std::size_t n, const std::string& opt) {
    std::vector<double> out;
    while (out.size() < n && i + 1 < argc) {
      std::string next = argv[i + 1];
      if (next.rfind("--", 0) == 0) break;
      out.push_back(parse_number(next, opt));
      ++i;
    }
    return out;
  };
  for (int i = 2; i < argc; ++i) {
    const std::string opt = argv[i];
    if (opt == "--subtask" || opt == "--subtask-index" || opt == "--context" || opt == "--arm" ||
        opt == "--q-start" || opt == "--qd-start") {
      a.request_options.push_back(opt);
    }
    if (opt == "--subtask" && i + 1 < argc) {
      a.subtask = argv[++i];
    } else if (opt == "--subtask-index" && i + 1 < argc) {
      a.subtask_index = parse_integer(argv[++i], opt);
      a.index_given = true;
    } else if (opt == "--context") {
      a.context = take(i, 6, opt);
    } else if (opt == "--arm") {
      a.arm = take(i, 2, opt);
    } else if (opt == "--q-start") {
      a.q_start = take(i, 5, opt);
    } else if (opt == "--qd-start") {
      a.qd_start = take(i, 5, opt);
    } else if (opt == "--example") {
      a.example = true;
    } else if (opt == "--bench" && i + 1 < argc) {
      a.bench = parse_integer(argv[++i], opt);
      if (a.bench < 0 || a.bench > 100000000) usage("--bench takes 0..1e8");
    } else {
      usage("unknown or incomplete option '" + opt + "'");
    }
  }
  if (a.example) {
    if (!a.request_options.empty()) {
      std::string given;
      for (const auto& o : a.request_options) given += " " + o;
      usage("--example takes the whole request from the manifest; it conflicts with" + given);
    }
    return a;
  }
  if (!a.subtask.empty() && a.index_given) usage("give --subtask or --subtask-index, not both");
  if (a.subtask.empty() && !a.index_given) usage("give --subtask or --subtask-index");
  if (a.context.size() != 3 && a.context.size() != 6) usage("--context takes 3 or 6 numbers");
  if (a.arm.size() != 2) usage("--arm takes 2 numbers");
  if (a.q_start.size() != 5) usage("--q-start takes 5 numbers");
  if (!a.qd_start.empty() && a.qd_start.size() != 5) usage("--qd-start takes 5 numbers");
  return a;
}

double percentile(std::vector<double> v, double p) {
  std::sort(v.begin(), v.end());
  const std::size_t k = std::min(v.size() - 1, static_cast<std::size_t>(std::ceil(p * v.size())) -
                                                   (p > 0 ? 1 : 0));
  return v[k];
}

}  // namespace

int main(int argc, char** argv) {
  const Args args = parse(argc, argv);
  exo::Planner planner;
  std::string error;
  exo::Status s = planner.open(args.artifact, &error);
  if (s != exo::Status::kOk) {
    std::cerr << "exo_plan: " << exo::status_name(s) << ": " << error << "\n";
    return static_cast<int>(s);
  }
  exo::Request req;
  if (args.example && !planner.example_request(&req)) {
    std::cerr << "exo_plan: " << args.artifact << ": the manifest has no example_request\n";
    return static_cast<int>(exo::Status::kIntegrity);
  }
  if (!args.example)
    req.subtask_index = args.index_given ? args.subtask_index : planner.subtask_index(args.subtask);
  if (!args.example && !args.index_given && req.subtask_index < 0) {
    std::cerr << "exo_plan: refused: unknown subtask '" << args.subtask << "' (the planner plans";
    for (const auto& name : planner.subtasks()) std::cerr << " " << name;
    std::cerr << ")\n";
    return static_cast<int>(exo::Status::kRefused);
  }
  if (!args.example) {
    std::copy(args.context.begin(), args.context.end(), req.context.begin());  // rest stays 0
    std::copy(args.arm.begin(), args.arm.end(), req.arm_lengths.begin());
    std::copy(args.q_start.begin(), args.q_start.end(), req.q_start.begin());
    std::copy(args.qd_start.begin(), args.qd_start.end(), req.qd_start.begin());
  }

  exo::Workspace ws(planner);
  exo::Trajectory traj;
  traj.reserve(planner);
  s = planner.plan(req, &ws, &traj, &error);
  if (s == exo::Status::kRefused) {
    std::cerr << "exo_plan: refused (status " << traj.status << "): "
              << planner.describe_status(traj.status) << "\n";
    for (const auto& r : planner.decode_status(traj.status).reasons) std::cerr << "  " << r << "\n";
    return static_cast<int>(s);
  }
  if (s != exo::Status::kOk) {
    std::cerr << "exo_plan: " << exo::status_name(s) << ": " << error << "\n";
    return static_cast<int>(s);
  }
  if (args.bench > 0) {
    std::vector<double> us, parts[7];
    us.reserve(static_cast<std::size_t>(args.bench));
    for (auto& v : parts) v.reserve(static_cast<std::size_t>(args.bench));
    std::vector<double> q(static_cast<std::size_t>(planner.t_max() * exo::kJoints));
    std::vector<double> qd(q.size());
    std::int64_t n_valid = 0, status = 0;
    for (long long k = 0; k < args.bench; ++k) {
      auto t0 = std::chrono::steady_clock::now();
      planner.plan_into(req, &ws, q.data(), qd.data(), &n_valid, &status);
      auto t1 = std::chrono::steady_clock::now();
      us.push_back(std::chrono::duration<double, std::micro>(t1 - t0).count());
    }
    // The parts, timed in separate calls (the clock reads cost a little themselves).
    for (long long k = 0; k < args.bench; ++k) {
      exo::PartTimes t;
      planner.plan_into(req, &ws, q.data(), qd.data(), &n_valid, &status, &t);
      const double v[7] = {t.request_checks, t.networks_adaptation, t.rollout,
                           t.range_velocity_checks, t.acceleration, t.torque, t.outputs};
      for (int i = 0; i < 7; ++i) parts[i].push_back(v[i]);
    }
    std::cerr << "cycle_us_median=" << percentile(us, 0.5) << " p99=" << percentile(us, 0.99)
              << " p999=" << percentile(us, 0.999) << " max=" << percentile(us, 1.0)
              << " iterations=" << args.bench << "\n";
    const char* names[7] = {"request_checks", "networks_adaptation", "rollout",
                            "range_velocity_checks", "acceleration", "torque", "outputs"};
    std::cerr << "parts_us:";
    for (int i = 0; i < 7; ++i) std::cerr << " " << names[i] << "=" << percentile(parts[i], 0.5);
    std::cerr << "\n";
  }
  const auto& joints = planner.joints();
  std::printf("t");
  for (const auto& j : joints) std::printf(",%s", j.c_str());
  for (const auto& j : joints) std::printf(",%s_vel", j.c_str());
  std::printf("\n");
  for (std::int64_t t = 0; t < traj.n_valid; ++t) {
    std::printf("%.17g", t * traj.dt_s);
    for (int j = 0; j < exo::kJoints; ++j) std::printf(",%.17g", traj.q[t * exo::kJoints + j]);
    for (int j = 0; j < exo::kJoints; ++j) std::printf(",%.17g", traj.qd[t * exo::kJoints + j]);
    std::printf("\n");
  }
  return 0;
}
