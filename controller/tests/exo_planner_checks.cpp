// exo_planner_checks: the pieces of the exo_planner library, driven by tests/controller/.
//
//   exo_planner_checks sha256 FILE...          lower-case hex SHA-256 per line
//   exo_planner_checks verify ARTIFACT_DIR     exit code = exo::Status of verify_artifact
//   exo_planner_checks malformed ARTIFACT_DIR  every malformed input, through the library's
//                                              plan_tensors and through the bare package
//   exo_planner_checks kept ARTIFACT_DIR       plans subtask 0, then subtask 1; prints
//                                              "kept unchanged=1" if the first outputs held
//   exo_planner_checks cpu FEATURE...          the listed features this CPU lacks
//
// `malformed` prints one line per case: "CASE library=STATUS package=refused|accepted|crash".

#include "exo_planner.h"

#include <torch/csrc/inductor/aoti_package/model_package_loader.h>
#include <torch/torch.h>

#include <filesystem>
#include <functional>
#include <iostream>
#include <string>
#include <vector>

namespace {

std::vector<at::Tensor> good_inputs() {
  auto f64 = torch::TensorOptions().dtype(torch::kFloat64);
  return {torch::zeros({1}, torch::kInt64), torch::zeros({1, 6}, f64),
          torch::full({1, 2}, 0.33, f64), torch::zeros({1, 5}, f64), torch::zeros({1, 5}, f64)};
}

int malformed(const std::string& dir) {
  exo::Planner planner;
  std::string error;
  exo::Status s = planner.open(dir, &error);
  if (s != exo::Status::kOk) {
    std::cerr << "open: " << exo::status_name(s) << ": " << error << "\n";
    return static_cast<int>(s);
  }
  auto f64 = torch::TensorOptions().dtype(torch::kFloat64);
  using Edit = std::function<void(std::vector<at::Tensor>&)>;
  const std::vector<std::pair<std::string, Edit>> cases = {
      {"non_contiguous_context",
       [&](auto& in) { in[1] = torch::zeros({6, 1}, f64).t(); }},  // shape [1,6], strides [1,6]
      {"strided_arm", [&](auto& in) { in[2] = torch::zeros({1, 4}, f64).slice(1, 0, 4, 2); }},
      {"batch_2", [&](auto& in) {
         for (auto& t : in) t = torch::cat({t, t}).contiguous();
       }},
      {"batch_0", [&](auto& in) {
         for (auto& t : in) t = t.slice(0, 0, 0).contiguous();
       }},
      {"float32_context", [&](auto& in) { in[1] = in[1].to(torch::kFloat32); }},
      {"float32_q_start", [&](auto& in) { in[3] = in[3].to(torch::kFloat32); }},
      {"context_1x3", [&](auto& in) { in[1] = torch::zeros({1, 3}, f64); }},
      {"int32_index", [&](auto& in) { in[0] = in[0].to(torch::kInt32); }},
      {"four_inputs", [&](auto& in) { in.pop_back(); }},
  };
  torch::inductor::AOTIModelPackageLoader raw(
      (std::filesystem::path(dir) / "planner_aoti.pt2").string(), "model", true);
  for (const auto& [name, edit] : cases) {
    std::vector<at::Tensor> in = good_inputs();
    edit(in);
    std::vector<at::Tensor> out;
    std::string why;
    exo::Status ls = planner.plan_tensors(in, &out, &why);
    std::string package;
    try {
      torch::NoGradGuard no_grad;
      auto o = raw.run(in);
      package = "accepted";
    } catch (const std::exception& exc) {
      package = "refused";
      why += " | package: " + std::string(exc.what()).substr(0, 160);
    }
    for (auto& c : why) if (c == '\n') c = ' ';
    std::cout << name << " library=" << exo::status_name(ls) << " package=" << package
              << " why=" << why << "\n";
  }
  // The good request passes both.
  std::vector<at::Tensor> out;
  std::string why;
  exo::Status ls = planner.plan_tensors(good_inputs(), &out, &why);
  std::cout << "good library=" << exo::status_name(ls) << "\n";
  return 0;
}

int kept(const std::string& dir) {
  exo::Planner planner;
  std::string error;
  if (exo::Status s = planner.open(dir, &error); s != exo::Status::kOk) {
    std::cerr << "open: " << exo::status_name(s) << ": " << error << "\n";
    return static_cast<int>(s);
  }
  // The manifest's example request (accepted), then the same from a start 0.01 rad away.
  exo::Request r;
  if (!planner.example_request(&r)) {
    std::cerr << "the manifest has no example_request\n";
    return 1;
  }
  auto f64 = torch::TensorOptions().dtype(torch::kFloat64);
  std::vector<at::Tensor> in = {
      torch::full({1}, r.subtask_index, torch::TensorOptions().dtype(torch::kInt64)),
      torch::from_blob(r.context.data(), {1, exo::kContext}, f64).clone(),
      torch::from_blob(r.arm_lengths.data(), {1, 2}, f64).clone(),
      torch::from_blob(r.q_start.data(), {1, exo::kJoints}, f64).clone(),
      torch::from_blob(r.qd_start.data(), {1, exo::kJoints}, f64).clone()};
  std::vector<at::Tensor> first, second;
  if (planner.plan_tensors(in, &first, &error) != exo::Status::kOk) {
    std::cerr << error << "\n";
    return 1;
  }
  std::vector<at::Tensor> snapshot;
  for (const auto& t : first) snapshot.push_back(t.clone());
  in[3] = in[3] + 0.01;
  if (planner.plan_tensors(in, &second, &error) != exo::Status::kOk) {
    std::cerr << error << "\n";
    return 1;
  }
  bool unchanged = true, differ = false;
  for (std::size_t k = 0; k < first.size(); ++k) {
    unchanged = unchanged && torch::allclose(first[k].to(torch::kFloat64),
                                             snapshot[k].to(torch::kFloat64), 0, 0, true);
    differ = differ || !torch::allclose(first[k].to(torch::kFloat64),
                                        second[k].to(torch::kFloat64), 0, 0, true);
  }
  std::cout << "kept unchanged=" << unchanged << " differ=" << differ << "\n";
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  if (argc < 2) {
    std::cerr << "usage: exo_planner_checks sha256|verify|malformed|cpu ...\n";
    return 2;
  }
  const std::string cmd = argv[1];
  if (cmd == "sha256") {
    for (int i = 2; i < argc; ++i) {
      std::string error;
      const std::string hex = exo::sha256_file(argv[i], &error);
      if (hex.empty()) {
        std::cerr << argv[i] << ": " << error << "\n";
        return 1;
      }
      std::cout << hex << "  " << argv[i] << "\n";
    }
    return 0;
  }
  if (cmd == "verify" && argc == 3) {
    std::string error;
    exo::Status s = exo::verify_artifact(argv[2], &error);
    std::cout << exo::status_name(s) << (error.empty() ? "" : ": " + error) << "\n";
    return static_cast<int>(s);
  }
  if (cmd == "malformed" && argc == 3) return malformed(argv[2]);
  if (cmd == "kept" && argc == 3) return kept(argv[2]);
  if (cmd == "cpu") {
    std::vector<std::string> features(argv + 2, argv + argc);
    for (const auto& f : exo::missing_cpu_features(features)) std::cout << f << "\n";
    return 0;
  }
  std::cerr << "exo_planner_checks: unknown command '" << cmd << "'\n";
  return 2;
}
