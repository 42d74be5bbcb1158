// The planner's front half: the networks and the anthropometry adaptation in the "swivel" mode,
// i.e. everything `Planner.adapted_status` (pipeline/planner/runtime.py) computes for one row:
//
//   networks:   x = (context - x_mean) / x_std; per joint h = sigmoid(W1 x + b1),
//               y = (W2 h + b2) * y_std + y_mean; goal = y[0], DMP weights = y[1..]
//   target:     P_d = target_sel @ context + target_off
//   loops:      `loops` times the swivel search (pipeline/planner/adaptation.py: the first loop
//               sweeps the whole swivel circle, later ones refine around the last result)
//   finish:     wPS from the palm constraint (after >= 1 loop), the rest posture blend
//               (`adapt`, `has_rest`, `rest_q`), then `reach_status`.
//
// Plain C++17, standard library only. The tables are borrowed: the runtime points them at the
// arrays it loaded. adapt_request keeps no state and allocates nothing (the caller's scratch),
// so one model serves every planning thread.
//
// Parity with torch: the same candidates in the same order, the same lexicographic pick (ties
// within 1e-12, the first minimum, NaN as torch's amin/argmin treat it), the same clamps and the
// same order of operations; what remains is torch's elementary functions against libm's (an
// ulp here and there, see kinematics.h). The search leaves out the scores that cannot change
// its pick, by bounds with wide margins: its result is that of the plain transcription bit for
// bit (swivel_search's `plain`, which the tests compare it with).
#pragma once

#include <cstddef>

namespace exo {

// Row-major float64 arrays with the shapes of the Planner buffers (n = subtasks, M = hidden,
// O = n_out = N_max + 1 network outputs per joint).
struct AdaptationModel {
  int n_subtasks = 0, hidden = 0, n_out = 0;
  const double* W1 = nullptr;          // (n, 5, M, 6)
  const double* b1 = nullptr;          // (n, 5, M)
  const double* W2 = nullptr;          // (n, 5, O, M)
  const double* b2 = nullptr;          // (n, 5, O)
  const double* x_mean = nullptr;      // (n, 6)
  const double* x_std = nullptr;       // (n, 6)
  const double* y_mean = nullptr;      // (n, 5, O)
  const double* y_std = nullptr;       // (n, 5, O)
  const double* target_sel = nullptr;  // (n, 3, 6)
  const double* target_off = nullptr;  // (n, 3) [m]
  const double* adapt = nullptr;       // (n): 1 reach subtask (a wrist point), 0 rest (posture)
  const double* palm_dir = nullptr;    // (n, 3): direction of the constrained hand axis
  const double* palm_fix = nullptr;    // (n): 1 where the subtask fixes the hand orientation
  const double* palm_axis = nullptr;   // (n): 0 the palm normal, 1 the thumb side
  double limits[5][2] = {};            // mechanical ranges [rad] (+-inf: unbounded)
  double rest_q[5] = {};               // the rest posture [rad], used where has_rest
  bool has_rest = false;
  int loops = 2;
  int swivel_grid = 180, swivel_levels = 3, swivel_points = 21;
  double reach_tolerance_m = 0.010;
  // adaptation.search_constants(), the search's fixed numbers, as the description's
  // adaptation.constants carries them: their one home is pipeline/planner/adaptation.py, so
  // there are no defaults here (unset, check_adaptation_model refuses the model).
  double tie_rad = -1.0;
  double orientation_slack_rad = -1.0;
  int singular_steps = 0;
  double singular_first_rad = 0.0, singular_last_rad = 0.0;
  double singular_cell_floor_rad = -1.0;
  // Optional: what the sweep's candidates share across requests (the uniform swivel angles
  // with their cos and sin, the offsets around the singular swivel), swivel_table_doubles(*this)
  // doubles filled once by fill_swivel_table(*this, ...) after the fields above are set; null:
  // computed in every call. The same numbers either way (a cos and a sin fewer per uniform
  // candidate, 13 pow fewer per request).
  const double* swivel_table = nullptr;
};

std::size_t swivel_table_doubles(const AdaptationModel& m);
void fill_swivel_table(const AdaptationModel& m, double* table);

// nullptr if `m` can be run, else what is wrong with it (a static string). The shapes of the
// arrays cannot be checked here: that is the loader's part.
const char* check_adaptation_model(const AdaptationModel& m);

// Doubles of scratch one adapt_request call needs (a few tens of kB with the defaults).
std::size_t adaptation_scratch_doubles(const AdaptationModel& m);

// What adapt_request also knows about the row, for diagnosis.
struct AdaptationInfo {
  double target_m[3];       // P_d [m]
  double reach_error_m;     // |P_d - FK_patient(goals)| [m]
  double learnt_goals[5];   // the networks' goals Q [rad], before any adaptation
};

// One request: goals (5) [rad], weights (5 x (n_out - 1), row-major) and the 'reachable' flag,
// as Planner.adapted_status (mode swivel) returns them for that row; `info` may be null.
// Preconditions: check_adaptation_model(m) == nullptr, 0 <= subtask < m.n_subtasks, `scratch`
// holds adaptation_scratch_doubles(m) doubles, the context finite and the arm lengths finite and
// > 0 (the runtime's request checks; the bounds of the search assume finite postures).
// Thread-safe; no allocation.
void adapt_request(const AdaptationModel& m, int subtask, const double context[6],
                   const double arm_lengths[2], double goals[5], double* weights,
                   bool* reachable, double* scratch, AdaptationInfo* info = nullptr);

// adaptation.swivel_search for one row with m's ranges, swivel settings and constants (the
// planner's loops call it; exposed for the tests of the search on its own): NESM goal joints
// q4_out (4) [rad] reaching `target` [m] inside the ranges nearest `q_ref` (5) over the swivel
// angle. `scratch`: swivel_scratch_doubles(m). The search leaves out the scores that cannot
// change its pick (adaptation.cpp, score_and_pick); `plain` computes every score of every
// candidate instead, as the Python does: the same result bit for bit, slower (for the tests).
std::size_t swivel_scratch_doubles(const AdaptationModel& m);
void swivel_search(const AdaptationModel& m, const double q_ref[5], const double target[3],
                   const double arm_lengths[2], const double palm_dir[3], double palm_fix,
                   double palm_axis, bool sweep, double q4_out[4], double* scratch,
                   bool plain = false);

// adaptation._candidates for one row: the first level's swivel angles and each one's spacing
// (swivel_candidate_count(m) of each: the uniform grid, then 2 singular_steps + 1 around the
// singular swivel) for the shell-clipped target p [m]; `scratch`: 2 singular_steps doubles.
int swivel_candidate_count(const AdaptationModel& m);
int swivel_candidates(const AdaptationModel& m, const double p[3], double* gamma,
                      double* spacing, double* scratch);

}  // namespace exo
