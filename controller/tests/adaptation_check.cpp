// Driver of controller/src/adaptation.* for tests/controller/test_native_adaptation.py.
//
//   adaptation_check INPUT.json                      results as JSON on stdout
//   adaptation_check INPUT.json --bench N [--request I]
//                                                    median etc. of N timed adapt_request calls
//                                                    of request I (default 0), JSON on stdout
//   adaptation_check INPUT.json --bench-search N [--search I]
//                                                    the same of swivel_search (searches[I]),
//                                                    pruned and plain
//
// INPUT.json: {"model": {...the AdaptationModel fields, arrays flattened row-major, "limits"
// 5 x 2, "swivel" [grid, levels, points], "constants" (optional: adaptation.search_constants())
// ...}, "requests": [{"subtask", "context", "arm"}],
// "swivel_table" (default true: filled as the runtime does) "searches": [{"q_ref", "target",
// "arm", "palm_dir", "palm_fix", "palm_axis", "sweep"}] (swivel_search with the model's limits
// and settings, pruned and plain),
// "candidates": [{"p", "grid"}]}; every list is optional. A number may also be the string
// "inf", "-inf" or "nan" (JSON has no literal for them). Output: {"requests": [{"goals",
// "weights", "reachable", "reach_error_m", "target", "learnt_goals"}], "searches": [{"q4",
// "plain"}],
// "candidates": [{"gamma", "spacing"}]}; numbers print with enough digits to round-trip.

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <iostream>
#include <nlohmann/json.hpp>
#include <stdexcept>
#include <string>
#include <vector>

#include "../src/adaptation.h"

using nlohmann::json;

namespace {

double number(const json& j) {
  if (j.is_number()) return j.get<double>();
  if (j.is_string()) {
    const std::string s = j.get<std::string>();
    if (s == "inf") return INFINITY;
    if (s == "-inf") return -INFINITY;
    if (s == "nan") return NAN;
  }
  throw std::runtime_error("not a number: " + j.dump());
}

std::vector<double> numbers(const json& j, std::size_t expect) {
  std::vector<double> out;
  for (const auto& v : j) out.push_back(number(v));
  if (expect != 0 && out.size() != expect) {
    throw std::runtime_error("expected " + std::to_string(expect) + " numbers, got " +
                             std::to_string(out.size()));
  }
  return out;
}

json out_number(double x) {
  if (std::isfinite(x)) return x;
  return std::isnan(x) ? "nan" : (x > 0 ? "inf" : "-inf");
}

json out_numbers(const double* x, std::size_t n) {
  json a = json::array();
  for (std::size_t i = 0; i < n; ++i) a.push_back(out_number(x[i]));
  return a;
}

// The tables the model borrows, owned here.
struct Tables {
  std::vector<double> W1, b1, W2, b2, x_mean, x_std, y_mean, y_std, target_sel, target_off,
      adapt, palm_dir, palm_fix, palm_axis, swivel_table;
};

exo::AdaptationModel load_model(const json& j, Tables* t) {
  exo::AdaptationModel m;
  m.n_subtasks = j.at("n_subtasks").get<int>();
  m.hidden = j.at("hidden").get<int>();
  m.n_out = j.at("n_out").get<int>();
  const std::size_t n = m.n_subtasks, nh = m.hidden, no = m.n_out;
  t->W1 = numbers(j.at("W1"), n * 5 * nh * 6);
  t->b1 = numbers(j.at("b1"), n * 5 * nh);
  t->W2 = numbers(j.at("W2"), n * 5 * no * nh);
  t->b2 = numbers(j.at("b2"), n * 5 * no);
  t->x_mean = numbers(j.at("x_mean"), n * 6);
  t->x_std = numbers(j.at("x_std"), n * 6);
  t->y_mean = numbers(j.at("y_mean"), n * 5 * no);
  t->y_std = numbers(j.at("y_std"), n * 5 * no);
  t->target_sel = numbers(j.at("target_sel"), n * 3 * 6);
  t->target_off = numbers(j.at("target_off"), n * 3);
  t->adapt = numbers(j.at("adapt"), n);
  t->palm_dir = numbers(j.at("palm_dir"), n * 3);
  t->palm_fix = numbers(j.at("palm_fix"), n);
  t->palm_axis = numbers(j.at("palm_axis"), n);
  m.W1 = t->W1.data();
  m.b1 = t->b1.data();
  m.W2 = t->W2.data();
  m.b2 = t->b2.data();
  m.x_mean = t->x_mean.data();
  m.x_std = t->x_std.data();
  m.y_mean = t->y_mean.data();
  m.y_std = t->y_std.data();
  m.target_sel = t->target_sel.data();
  m.target_off = t->target_off.data();
  m.adapt = t->adapt.data();
  m.palm_dir = t->palm_dir.data();
  m.palm_fix = t->palm_fix.data();
  m.palm_axis = t->palm_axis.data();
  const auto& limits = j.at("limits");
  for (int i = 0; i < 5; ++i) {
    const std::vector<double> range = numbers(limits.at(i), 2);
    m.limits[i][0] = range[0];
    m.limits[i][1] = range[1];
  }
  const std::vector<double> rest = numbers(j.at("rest_q"), 5);
  std::copy(rest.begin(), rest.end(), m.rest_q);
  m.has_rest = j.at("has_rest").get<bool>();
  m.loops = j.at("loops").get<int>();
  const auto& swivel = j.at("swivel");
  m.swivel_grid = swivel.at(0).get<int>();
  m.swivel_levels = swivel.at(1).get<int>();
  m.swivel_points = swivel.at(2).get<int>();
  m.reach_tolerance_m = number(j.at("reach_tolerance_m"));
  {  // adaptation.search_constants(): required, the model has no defaults
    const json& k = j.at("constants");
    m.tie_rad = number(k.at("tie_rad"));
    m.orientation_slack_rad = number(k.at("orientation_slack_rad"));
    m.singular_steps = k.at("singular_steps").get<int>();
    m.singular_first_rad = number(k.at("singular_first_rad"));
    m.singular_last_rad = number(k.at("singular_last_rad"));
    m.singular_cell_floor_rad = number(k.at("singular_cell_floor_rad"));
  }
  if (const char* why = exo::check_adaptation_model(m)) throw std::runtime_error(why);
  // As the runtime will: the table once at load (false: every call computes it).
  if (j.value("swivel_table", true)) {
    t->swivel_table.resize(exo::swivel_table_doubles(m));
    exo::fill_swivel_table(m, t->swivel_table.data());
    m.swivel_table = t->swivel_table.data();
  }
  return m;
}

struct Row {
  int subtask;
  std::vector<double> context, arm;
};

std::vector<Row> load_requests(const json& in, const exo::AdaptationModel& m) {
  std::vector<Row> rows;
  if (!in.contains("requests")) return rows;
  for (const auto& r : in.at("requests")) {
    Row row{r.at("subtask").get<int>(), numbers(r.at("context"), 6), numbers(r.at("arm"), 2)};
    if (row.subtask < 0 || row.subtask >= m.n_subtasks) {
      throw std::runtime_error("subtask index out of range: " + std::to_string(row.subtask));
    }
    rows.push_back(std::move(row));
  }
  return rows;
}

// Median, p99, min and max [us] of `iterations` timed calls of `call`, after 200 untimed ones
// (caches and branch predictors warm).
template <class Call>
json time_calls(int iterations, Call call) {
  for (int i = 0; i < 200; ++i) call();
  std::vector<double> us(iterations);
  for (int i = 0; i < iterations; ++i) {
    const auto t0 = std::chrono::steady_clock::now();
    call();
    const auto t1 = std::chrono::steady_clock::now();
    us[i] = std::chrono::duration<double, std::micro>(t1 - t0).count();
  }
  std::sort(us.begin(), us.end());
  auto at = [&](double f) { return us[std::min<std::size_t>(us.size() - 1, f * us.size())]; };
  return {{"median_us", at(0.5)}, {"p99_us", at(0.99)}, {"min_us", us.front()},
          {"max_us", us.back()}, {"iterations", iterations}};
}

int bench(const exo::AdaptationModel& m, const std::vector<Row>& rows, int iterations,
          int which) {
  if (which < 0 || which >= int(rows.size())) {
    std::fprintf(stderr, "--request %d: the input has %zu requests\n", which, rows.size());
    return 2;
  }
  std::vector<double> scratch(exo::adaptation_scratch_doubles(m));
  std::vector<double> weights(std::size_t(5) * (m.n_out - 1) + 1);
  double goals[5];
  bool reachable = false;
  const Row& r = rows[which];
  double sink = 0;  // the results are used: the calls cannot be optimised away
  json out = time_calls(iterations, [&] {
    exo::adapt_request(m, r.subtask, r.context.data(), r.arm.data(), goals, weights.data(),
                       &reachable, scratch.data());
    sink += goals[0];
  });
  out["request"] = which;
  out["checksum"] = sink;
  std::cout << out.dump() << "\n";
  return 0;
}

// swivel_search of searches[which], pruned and plain.
int bench_search(const json& in, const exo::AdaptationModel& m, int iterations, int which) {
  if (!in.contains("searches") || which < 0 || which >= int(in.at("searches").size())) {
    std::fprintf(stderr, "--search %d: no such entry in the input's searches\n", which);
    return 2;
  }
  const json& s = in.at("searches").at(which);
  const auto q_ref = numbers(s.at("q_ref"), 5), target = numbers(s.at("target"), 3);
  const auto arm = numbers(s.at("arm"), 2), palm = numbers(s.at("palm_dir"), 3);
  const double fix = number(s.at("palm_fix")), axis = number(s.at("palm_axis"));
  const bool sweep = s.at("sweep").get<bool>();
  std::vector<double> scratch(exo::swivel_scratch_doubles(m));
  json out = json::object();
  double sink = 0;
  for (const bool plain : {false, true}) {
    out[plain ? "plain" : "pruned"] = time_calls(iterations, [&] {
      double q4[4];
      exo::swivel_search(m, q_ref.data(), target.data(), arm.data(), palm.data(), fix, axis,
                         sweep, q4, scratch.data(), plain);
      sink += q4[0];
    });
  }
  out["search"] = which;
  out["checksum"] = sink;
  std::cout << out.dump() << "\n";
  return 0;
}

int run(const json& in, const exo::AdaptationModel& m, const std::vector<Row>& rows) {
  json out = json::object();
  std::vector<double> scratch(exo::adaptation_scratch_doubles(m));
  std::vector<double> weights(std::size_t(5) * (m.n_out - 1) + 1);
  out["requests"] = json::array();
  for (const Row& r : rows) {
    double goals[5];
    bool reachable = false;
    exo::AdaptationInfo info;
    exo::adapt_request(m, r.subtask, r.context.data(), r.arm.data(), goals, weights.data(),
                       &reachable, scratch.data(), &info);
    out["requests"].push_back({{"goals", out_numbers(goals, 5)},
                               {"weights", out_numbers(weights.data(), 5 * (m.n_out - 1))},
                               {"reachable", reachable},
                               {"reach_error_m", out_number(info.reach_error_m)},
                               {"target", out_numbers(info.target_m, 3)},
                               {"learnt_goals", out_numbers(info.learnt_goals, 5)}});
  }
  out["searches"] = json::array();
  if (in.contains("searches")) {
    std::vector<double> search_scratch(exo::swivel_scratch_doubles(m));
    for (const auto& s : in.at("searches")) {
      const auto q_ref = numbers(s.at("q_ref"), 5), target = numbers(s.at("target"), 3);
      const auto arm = numbers(s.at("arm"), 2), palm = numbers(s.at("palm_dir"), 3);
      json row = json::object();
      for (const bool plain : {false, true}) {
        double q4[4];
        exo::swivel_search(m, q_ref.data(), target.data(), arm.data(), palm.data(),
                           number(s.at("palm_fix")), number(s.at("palm_axis")),
                           s.at("sweep").get<bool>(), q4, search_scratch.data(), plain);
        row[plain ? "plain" : "q4"] = out_numbers(q4, 4);
      }
      out["searches"].push_back(row);
    }
  }
  out["candidates"] = json::array();
  if (in.contains("candidates")) {
    for (const auto& c : in.at("candidates")) {
      const auto p = numbers(c.at("p"), 3);
      exo::AdaptationModel with_grid = m;  // the table (if any) holds m's grid only
      with_grid.swivel_grid = c.at("grid").get<int>();
      with_grid.swivel_table = nullptr;
      std::vector<double> gamma(exo::swivel_candidate_count(with_grid)), spacing(gamma.size());
      std::vector<double> scratch(2 * std::size_t(with_grid.singular_steps));
      const int n = exo::swivel_candidates(with_grid, p.data(), gamma.data(), spacing.data(),
                                           scratch.data());
      out["candidates"].push_back(
          {{"gamma", out_numbers(gamma.data(), n)}, {"spacing", out_numbers(spacing.data(), n)}});
    }
  }
  std::cout << out.dump() << "\n";
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  if (argc < 2) {
    std::fprintf(stderr, "usage: %s INPUT.json [--bench N [--request I]]"
                         " [--bench-search N [--search I]]\n", argv[0]);
    return 2;
  }
  int iterations = 0, search_iterations = 0, which = 0, search = 0;
  for (int i = 2; i < argc; ++i) {
    if (std::strcmp(argv[i], "--bench") == 0 && i + 1 < argc) {
      iterations = std::atoi(argv[++i]);
    } else if (std::strcmp(argv[i], "--request") == 0 && i + 1 < argc) {
      which = std::atoi(argv[++i]);
    } else if (std::strcmp(argv[i], "--bench-search") == 0 && i + 1 < argc) {
      search_iterations = std::atoi(argv[++i]);
    } else if (std::strcmp(argv[i], "--search") == 0 && i + 1 < argc) {
      search = std::atoi(argv[++i]);
    } else {
      std::fprintf(stderr, "unknown argument %s\n", argv[i]);
      return 2;
    }
  }
  try {
    std::ifstream file(argv[1]);
    if (!file) {
      std::fprintf(stderr, "cannot read %s\n", argv[1]);
      return 2;
    }
    const json in = json::parse(file);
    Tables tables;
    const exo::AdaptationModel m = load_model(in.at("model"), &tables);
    const std::vector<Row> rows = load_requests(in, m);
    if (iterations > 0) return bench(m, rows, iterations, which);
    if (search_iterations > 0) return bench_search(in, m, search_iterations, search);
    return run(in, m, rows);
  } catch (const std::exception& e) {
    std::fprintf(stderr, "adaptation_check: %s\n", e.what());
    return 1;
  }
}
