// exo_plan: plan one subtask with the frozen exo-lbd planner (AOTInductor package) and print the
// joint trajectory as CSV.
//
//   exo_plan PACKAGE --subtask 1-1 --context X Y Z [X Y Z] --arm UPPER FOREARM
//            --q-start SAA SFE SIE EFE WPS [--bench N]
//
// Units: metres, radians, seconds (base frame of docs/contracts.md). Output on stdout:
// t,sAA,...,wPS,sAA_vel,...,wPS_vel for the n_valid samples of the plan. The planner's safety
// envelope returns a status word; any non-zero status is printed as the reasons it names (from
// the package metadata) and the program exits with code 3 without printing a trajectory.
// Exit codes: 0 ok, 2 usage, 3 refused, 1 load/runtime error. With --bench N the plan is run N
// more times and the median cycle time (inputs -> trajectory tensors) goes to stderr.

#include <torch/csrc/inductor/aoti_package/model_package_loader.h>
#include <torch/torch.h>

#include <algorithm>
#include <chrono>
#include <cstdint>
#include <cstdio>
#include <iostream>
#include <map>
#include <sstream>
#include <string>
#include <vector>

namespace {

struct Request {
  std::string package;
  std::string subtask;
  long long subtask_index = -1;
  bool index_given = false;
  std::vector<double> context;
  std::vector<double> arm;
  std::vector<double> q_start;
  int bench = 0;
};

[[noreturn]] void usage(const std::string& why) {
  std::cerr << "exo_plan: " << why << "\n"
            << "usage: exo_plan PACKAGE (--subtask ID | --subtask-index I) --context X Y Z [X Y Z]"
               " --arm UPPER FOREARM --q-start Q1 Q2 Q3 Q4 Q5 [--bench N]\n";
  std::exit(2);
}

double parse_number(const std::string& text, const std::string& option) {
  // "nan" and "inf" are accepted on purpose: the planner, not the parser, refuses them.
  try {
    size_t used = 0;
    double value = std::stod(text, &used);
    if (used != text.size()) usage("bad number '" + text + "' for " + option);
    return value;
  } catch (const std::exception&) {
    usage("bad number '" + text + "' for " + option);
  }
}

Request parse(int argc, char** argv) {
  Request r;
  if (argc < 2) usage("missing PACKAGE");
  r.package = argv[1];
  auto take = [&](int& i, size_t n, const std::string& opt) {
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
    std::string opt = argv[i];
    if (opt == "--subtask" && i + 1 < argc) {
      r.subtask = argv[++i];
    } else if (opt == "--subtask-index" && i + 1 < argc) {
      r.subtask_index = std::stoll(argv[++i]);
      r.index_given = true;
    } else if (opt == "--context") {
      r.context = take(i, 6, opt);
    } else if (opt == "--arm") {
      r.arm = take(i, 2, opt);
    } else if (opt == "--q-start") {
      r.q_start = take(i, 5, opt);
    } else if (opt == "--bench" && i + 1 < argc) {
      r.bench = std::stoi(argv[++i]);
    } else {
      usage("unknown or incomplete option '" + opt + "'");
    }
  }
  if (r.subtask.empty() && !r.index_given) usage("give --subtask or --subtask-index");
  if (r.context.size() != 3 && r.context.size() != 6) usage("--context takes 3 or 6 numbers");
  if (r.arm.size() != 2) usage("--arm takes 2 numbers");
  if (r.q_start.size() != 5) usage("--q-start takes 5 numbers");
  return r;
}

std::vector<std::string> split(const std::string& text, char sep) {
  std::vector<std::string> out;
  std::stringstream stream(text);
  std::string item;
  while (std::getline(stream, item, sep)) out.push_back(item);
  return out;
}

std::string meta(const std::unordered_map<std::string, std::string>& m, const std::string& key) {
  auto it = m.find(key);
  if (it == m.end()) throw std::runtime_error("package metadata lacks '" + key + "'");
  return it->second;
}

}  // namespace

int main(int argc, char** argv) {
  Request req = parse(argc, argv);
  try {
    torch::NoGradGuard no_grad;
    torch::inductor::AOTIModelPackageLoader loader(req.package, "model", true);
    auto metadata = loader.get_metadata();
    const std::string schema = meta(metadata, "exo_lbd.schema_version");
    if (schema.substr(0, schema.find('.')) != "1") {
      std::cerr << "exo_plan: " << req.package << ": schema " << schema
                << " is not readable by this consumer (1.x)\n";
      return 1;
    }
    const auto subtasks = split(meta(metadata, "exo_lbd.subtasks"), ',');
    const auto joints = split(meta(metadata, "exo_lbd.joints"), ',');
    const double dt = std::stod(meta(metadata, "exo_lbd.dt_s"));
    long long index = req.subtask_index;
    if (!req.index_given) {
      auto it = std::find(subtasks.begin(), subtasks.end(), req.subtask);
      if (it == subtasks.end()) {
        std::cerr << "exo_plan: refused: unknown subtask '" << req.subtask << "' (the package plans";
        for (const auto& s : subtasks) std::cerr << " " << s;
        std::cerr << ")\n";
        return 3;
      }
      index = it - subtasks.begin();
    }
    req.context.resize(6, 0.0);  // zero padding for three-number contexts

    auto f64 = torch::TensorOptions().dtype(torch::kFloat64);
    std::vector<at::Tensor> inputs = {
        torch::tensor({static_cast<int64_t>(index)}, torch::kInt64),
        torch::tensor(req.context, f64).reshape({1, 6}),
        torch::tensor(req.arm, f64).reshape({1, 2}),
        torch::tensor(req.q_start, f64).reshape({1, 5}),
    };
    std::vector<at::Tensor> out = loader.run(inputs);
    if (req.bench > 0) {
      std::vector<double> us;
      us.reserve(req.bench);
      for (int k = 0; k < req.bench; ++k) {
        auto t0 = std::chrono::steady_clock::now();
        auto o = loader.run(inputs);
        auto t1 = std::chrono::steady_clock::now();
        us.push_back(std::chrono::duration<double, std::micro>(t1 - t0).count());
      }
      std::nth_element(us.begin(), us.begin() + us.size() / 2, us.end());
      std::cerr << "cycle_us_median=" << us[us.size() / 2] << " iterations=" << req.bench << "\n";
    }
    const at::Tensor q = out.at(0).contiguous();
    const at::Tensor qd = out.at(1).contiguous();
    const int64_t n_valid = out.at(2).item<int64_t>();
    const int64_t status = out.at(3).item<int64_t>();
    if (status != 0) {
      std::cerr << "exo_plan: refused (status " << status << "):";
      for (int64_t bit = 1; bit <= status; bit <<= 1) {
        if (!(status & bit)) continue;
        auto it = metadata.find("exo_lbd.status." + std::to_string(bit));
        std::cerr << "\n  " << (it == metadata.end() ? "unknown status bit " + std::to_string(bit)
                                                      : it->second);
      }
      std::cerr << "\n";
      return 3;
    }
    const double* qp = q.data_ptr<double>();
    const double* qdp = qd.data_ptr<double>();
    const int64_t n_joints = q.size(2);
    std::printf("t");
    for (const auto& j : joints) std::printf(",%s", j.c_str());
    for (const auto& j : joints) std::printf(",%s_vel", j.c_str());
    std::printf("\n");
    for (int64_t t = 0; t < n_valid; ++t) {
      std::printf("%.17g", t * dt);
      for (int64_t j = 0; j < n_joints; ++j) std::printf(",%.17g", qp[t * n_joints + j]);
      for (int64_t j = 0; j < n_joints; ++j) std::printf(",%.17g", qdp[t * n_joints + j]);
      std::printf("\n");
    }
    return 0;
  } catch (const std::exception& exc) {
    std::cerr << "exo_plan: " << req.package << ": " << exc.what() << "\n";
    return 1;
  }
}
