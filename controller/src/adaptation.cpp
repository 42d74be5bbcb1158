// See adaptation.h. The sections follow pipeline/planner/adaptation.py (the swivel search) and
// Planner.networks / adapted_status / _finish / _palm_correction of pipeline/planner/runtime.py.

#include "adaptation.h"

#include <cmath>
#include <limits>

#include "kinematics.h"

namespace exo {

namespace {

using kin::clamp;
using kin::clamp_min;
using kin::dot3;
using kin::sum3;

constexpr double kPi = 3.141592653589793;  // math.pi
constexpr double kInf = std::numeric_limits<double>::infinity();
constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
constexpr double kTieRad = 1e-12;                              // adaptation._TIE_RAD
constexpr double kOrientationSlackRad = 0x1.657184ae74487p-4;  // math.radians(5.0)
constexpr double kRangeSlackRad = 1e-9;                        // reach_status's range slack

// torch.logspace(-6, log10(0.3), 12) and the cells h (ratio - 1) + 1e-7 of `_candidates`, as
// torch computes them (its own pow split at the half-way point); a test holds swivel_candidates
// to `_candidates` bit for bit.
constexpr double kSingularH[kSwivelSingularSteps] = {
    0x1.0c6f7a0b5ed8dp-20, 0x1.a667ea6caf4f1p-19, 0x1.4c588295d02acp-17, 0x1.057cb18e10a0ep-15,
    0x1.9b78d98bdd363p-14, 0x1.43be39f9bdd5fp-12, 0x1.fd6fe84939a89p-11, 0x1.90d23ca1fde1cp-9,
    0x1.3b5cf2c32beeap-7,  0x1.f040216845fe2p-6,  0x1.867233934879dp-4,  0x1.3333333333332p-2};
constexpr double kSingularCell[kSwivelSingularSteps] = {
    0x1.2d9c26b45e3aap-19, 0x1.cc330c9bf7d90p-18, 0x1.667aa0fae4f7cp-16, 0x1.1925e08f3fd80p-14,
    0x1.b9f5b712c28abp-13, 0x1.5b9e3745a81b5p-11, 0x1.11799d8e02cf9p-9,  0x1.ae5274b482982p-8,
    0x1.529213667a71ap-6,  0x1.0a62461129953p-4,  0x1.a32d5a08bb76bp-3,  0x1.49ce25d075fa1p-1};

// `(points - 1) // 2`; a refinement level scores 2 half + 1 angles (also for an even `points`,
// as torch.arange(-half, half + 1) does).
int half_of(int points) { return (points - 1) / 2; }

int level_count(int points) { return 2 * half_of(points) + 1; }

int max_candidates(int grid, int points) {
  const int sweep = grid + kSwivelSingularCandidates;
  const int level = level_count(points);
  return sweep > level ? sweep : level;
}

// Per scored candidate: gamma, the three scores, sAA/sFE/sIE, the 4 cos/sin and the forearm's
// 2 components swivel_sie made, the elbow, and a flag.
constexpr int kPerCandidate = 1 + 3 + 3 + 4 + 2 + 3 + 1;

// What every loop of one request shares: the shell-clipped target p and its circles, the arm,
// the ranges and the hand-orientation constraint.
struct SearchTarget {
  double p[3];
  double d3, d5;
  kin::SwivelCircle circle;  // swivel_postures' frame of p
  double n[3], u[3], v[3];   // _circle_frame(p)
  double lo[3], hi[3];       // sAA, sFE, sIE ranges
  double wps_lo, wps_hi;
  double palm_dir[3], palm_fix, palm_axis;
  double c4, s4;  // cos q4, -sin q4 of _hand_components (eFE is the same at every swivel)
  // The wPS range as centre and half width (cos, sin of the centre; cos of the half width), for
  // orientation_bound's test that a wPS lies inside it; wps_free: the range holds every angle.
  double wps_cos_c, wps_sin_c, wps_cos_w;
  bool wps_free;
};

struct Candidates {
  double *gamma, *v1, *v2, *dd, *q, *trig, *local, *elbow, *flag;
};

Candidates candidate_views(double* scratch, int n) {
  Candidates c;
  c.gamma = scratch;
  c.v1 = c.gamma + n;
  c.v2 = c.v1 + n;
  c.dd = c.v2 + n;
  c.q = c.dd + n;
  c.trig = c.q + 3 * n;
  c.local = c.trig + 4 * n;
  c.elbow = c.local + 2 * n;
  c.flag = c.elbow + 3 * n;
  return c;
}

void prepare_target(const double target[3], const double arm[2], const double limits[5][2],
                    const double palm_dir[3], double palm_fix, double palm_axis,
                    SearchTarget* t) {
  t->d3 = arm[0];
  t->d5 = arm[1];
  double r_min, r_max;
  kin::reach_shell(t->d3, t->d5, limits[3][0], limits[3][1], &r_min, &r_max);
  const double dist = kin::norm3(target);
  const double scale = clamp(dist, r_min, r_max) / clamp_min(dist, 1e-9);
  for (int k = 0; k < 3; ++k) t->p[k] = target[k] * scale;
  kin::swivel_circle(t->p, t->d3, t->d5, &t->circle);
  kin::circle_frame(t->p, t->n, t->u, t->v);
  for (int j = 0; j < 3; ++j) {
    t->lo[j] = limits[j][0];
    t->hi[j] = limits[j][1];
  }
  t->wps_lo = limits[4][0];
  t->wps_hi = limits[4][1];
  for (int k = 0; k < 3; ++k) t->palm_dir[k] = palm_dir[k];
  t->palm_fix = palm_fix;
  t->palm_axis = palm_axis;
  t->c4 = std::cos(t->circle.q4);
  t->s4 = -std::sin(t->circle.q4);
  t->wps_free = t->wps_lo <= -kPi && t->wps_hi >= kPi;
  const double centre = 0.5 * (t->wps_lo + t->wps_hi), half = 0.5 * (t->wps_hi - t->wps_lo);
  // A range reaching past +-pi wraps in cos(angle - centre) >= cos(half): no such test then
  // (NaN never passes it).
  const bool plain = t->wps_lo >= -kPi && t->wps_hi <= kPi;
  t->wps_cos_c = plain ? std::cos(centre) : kNaN;
  t->wps_sin_c = plain ? std::sin(centre) : kNaN;
  t->wps_cos_w = plain ? std::cos(half) : kNaN;
}

// The uniform part of `_candidates` (wrapped as there).
double uniform_candidate(int i, int grid) {
  const double step = 2 * kPi / grid;
  return kin::remainder((((i + 0.5) * step - kPi) + 0.0) + kPi, 2 * kPi) - kPi;
}

// `_candidates` given gamma_s = atan2(v_x, u_x) of the circle frame.
int fill_candidates(double g_s, int grid, double* gamma) {
  int k = 0;
  for (int i = 0; i < grid; ++i) gamma[k++] = uniform_candidate(i, grid);
  for (int i = kSwivelSingularSteps - 1; i >= 0; --i) gamma[k++] = g_s + -kSingularH[i];
  gamma[k++] = g_s + 0.0;
  for (int i = 0; i < kSwivelSingularSteps; ++i) gamma[k++] = g_s + kSingularH[i];
  for (int i = grid; i < k; ++i) gamma[i] = kin::remainder(gamma[i] + kPi, 2 * kPi) - kPi;
  return k;
}

// The spacing of candidate k of fill_candidates (its `cells`).
double candidate_spacing(int k, int grid) {
  if (k < grid) return 2 * kPi / grid;
  // cat([h.flip(0), h[:1], h]): h[11] .. h[0], h[0], h[0] .. h[11]
  const int i = k - grid - kSwivelSingularSteps;  // -12 .. 12
  return kSingularCell[i < 0 ? -i - 1 : i > 0 ? i - 1 : 0];
}

// `_hand_components`: (R_04 e_x . d, R_04 e_y . d) from the cos/sin of the four joints
// (c3 = cos q3, s3 = -sin q3; c4, s4 likewise of q4, the target's).
void hand_components(const SearchTarget& t, const double trig[4], double c3, double s3,
                     double* da, double* db) {
  const double c1 = trig[0], s1 = trig[1], c2 = trig[2], s2 = trig[3];
  const double dx = t.palm_dir[0], dy = t.palm_dir[1], dz = t.palm_dir[2];
  const double a0 = c2 * dx + s1 * s2 * dy - c1 * s2 * dz;
  const double a1 = c1 * dy + s1 * dz;
  const double a2 = s2 * dx - s1 * c2 * dy + c1 * c2 * dz;
  const double b0 = c3 * a0 + s3 * a1;
  const double b1 = c3 * a1 - s3 * a0;
  *da = t.c4 * b0 - t.s4 * a2;
  *db = b1;
}

// The second score of `_scores` for one posture: the hand-axis error beyond the slack with the
// best wPS inside its range (`_wps_from_components`, its clamp and acos).
double orientation_score(const SearchTarget& t, const double q[3], const double trig[4]) {
  double da, db;
  hand_components(t, trig, std::cos(q[2]), -std::sin(q[2]), &da, &db);
  const double axis = t.palm_axis;
  // An axis of exactly 0 or 1 (what the planner stores) selects one term of torch's blend
  // (1 - a) palm + a thumb; the other is multiplied by 0 and adds a zero.
  double wps;
  if (axis == 0.0) {
    wps = std::atan2(da, db);
  } else if (axis == 1.0) {
    wps = std::atan2(-db, da);
  } else {
    wps = (1 - axis) * std::atan2(da, db) + axis * std::atan2(-db, da);
  }
  wps = clamp(wps, t.wps_lo, t.wps_hi);
  const double sw = std::sin(wps), cw = std::cos(wps);
  const double palm_dot = sw * da + cw * db;
  const double thumb_dot = cw * da - sw * db;
  double dot;
  if (axis == 0.0) {
    dot = palm_dot;
  } else if (axis == 1.0) {
    dot = thumb_dot;
  } else {
    dot = (1 - axis) * palm_dot + axis * thumb_dot;
  }
  const double err = std::acos(clamp(dot, -1.0, 1.0));
  return clamp_min(err - kOrientationSlackRad, 0.0) * t.palm_fix;
}

// Whether orientation_bound holds for this target: the hand axis is the palm or the thumb (the
// dot product is then at most R below) and the score's factor is not negative.
bool orientation_boundable(const SearchTarget& t) {
  return (t.palm_axis == 0.0 || t.palm_axis == 1.0) && t.palm_fix >= 0.0 &&
         t.palm_fix < kInf;
}

// cos of kOrientationSlackRad (0.99619469809...) rounded up by 2e-9: a dot product above it
// has an acos below the slack by >= 2e-8 rad, whatever the last bits of acos.
constexpr double kCosSlackAbove = 0.9961947;

// orientation_score without its atan2, sin, cos and acos where that is safe. The axis' dot
// product with d is R cos(wPS - wPS*) with R = |(da, db)| and wPS* the angle the formulas'
// atan2 returns, so
//   - if wPS* lies inside the wPS range (it is not clamped) the dot product is R to rounding,
//     and if R exceeds cos(slack) the error is below the slack: the score is exactly 0
//     (*exact = true);
//   - else the error is at least acos(R), which gives a lower bound.
// cos q3 and -sin q3 come from q3 = atan2(-local_y, local_x) as local / |local|, within ~1e-16
// of std::cos / std::sin of it; the margins (1e-12 on R, 1e-9 on the range test) cover that
// and the roundings of the exact score many times over. -inf where no bound is at hand.
double orientation_bound(const SearchTarget& t, const double trig[4], const double local[2],
                         bool* exact) {
  *exact = false;
  double c3 = 1.0, s3 = 0.0;  // q3 = 0 on a straight arm
  if (t.circle.bent) {
    const double r = std::sqrt(local[0] * local[0] + local[1] * local[1]);
    if (!(r > 1e-150)) return -kInf;
    c3 = local[0] / r;
    s3 = local[1] / r;
  }
  double da, db;
  hand_components(t, trig, c3, s3, &da, &db);
  const double reach = std::sqrt(da * da + db * db);
  if (!(reach == reach)) return -kInf;
  if (reach - 1e-12 > kCosSlackAbove) {
    // cos and sin of wPS* times R: (db, da) for the palm (wPS* = atan2(da, db)), (da, -db) for
    // the thumb (atan2(-db, da)).
    const double x = t.palm_axis == 0.0 ? db : da, y = t.palm_axis == 0.0 ? da : -db;
    if (t.wps_free ||
        x * t.wps_cos_c + y * t.wps_sin_c > reach * (t.wps_cos_w + 1e-9) + 1e-12) {
      *exact = true;
      return 0.0;
    }
  }
  const double above = reach + 1e-12;
  const double err = std::acos(above < 1.0 ? above : 1.0);
  return clamp_min(err - kOrientationSlackRad - 1e-12, 0.0) * t.palm_fix;
}

// torch's amin over a row: NaN if any entry is NaN.
struct RunningMin {
  double value = kInf;
  bool nan = false;
  void add(double x) {
    if (x != x) {
      nan = true;
    } else if (x < value) {
      value = x;
    }
  }
  double get() const { return nan ? kNaN : value; }
};

// cos and sin of c.gamma[k]: from `table` (pairs) for k < n_table, else computed.
inline void gamma_trig(const Candidates& c, int k, const double* table, int n_table, double* cg,
                       double* sg) {
  if (k < n_table) {
    *cg = table[2 * k];
    *sg = table[2 * k + 1];
  } else {
    *cg = std::cos(c.gamma[k]);
    *sg = std::sin(c.gamma[k]);
  }
}

// The first score's sAA + sFE part (`limit_violation` sums the joints in order, so the full
// score is this plus the sIE part, and never below it).
inline double shoulder_violation(const SearchTarget& t, const double* q) {
  double out[2];
  for (int j = 0; j < 2; ++j) {
    out[j] = clamp_min(t.lo[j] - q[j], 0.0) + clamp_min(q[j] - t.hi[j], 0.0);
  }
  return out[0] + out[1];
}

// sIE of candidate k, then its first score (from its sAA + sFE part in c.v1[k]) and its third.
inline void finish_posture(const SearchTarget& t, const double q_ref[5], const Candidates& c,
                           int k) {
  double* q = c.q + 3 * k;
  q[2] = kin::swivel_sie(t.circle, c.elbow + 3 * k, q, c.trig + 4 * k, c.local + 2 * k);
  c.v1[k] = c.v1[k] + (clamp_min(t.lo[2] - q[2], 0.0) + clamp_min(q[2] - t.hi[2], 0.0));
  double d[3];
  for (int j = 0; j < 3; ++j) d[j] = q[j] - q_ref[j];
  c.dd[k] = sum3(d[0] * d[0], d[1] * d[1], d[2] * d[2]);
}

// `_pick` once the scores that can matter are in place: v1 everywhere (or a lower bound above
// min1 + tie), v2 where v1 keeps the candidate (or a lower bound above min2 + tie), dd where
// both do.
int pick(const Candidates& c, int n, double keep1_below, double keep2_below) {
  int best = 0;
  double best_value = kInf;
  for (int k = 0; k < n; ++k) {
    const bool keep = c.v1[k] <= keep1_below && c.v2[k] <= keep2_below;
    const double third = keep ? c.dd[k] : kInf;
    if (third != third) return k;  // torch's argmin: the first NaN
    if (third < best_value) {
      best_value = third;
      best = k;
    }
  }
  return best;
}

// `_scores` then `_pick` over c.gamma[0..n), written out: every score of every candidate.
// The plain transcription score_and_pick is tested against, bit for bit.
int score_and_pick_plain(const SearchTarget& t, const double q_ref[5], int n,
                         const Candidates& c, const double* table, int n_table) {
  RunningMin min1;
  for (int k = 0; k < n; ++k) {
    double cg, sg;
    gamma_trig(c, k, table, n_table, &cg, &sg);
    kin::swivel_shoulder(t.circle, cg, sg, c.elbow + 3 * k, c.q + 3 * k);
    c.v1[k] = shoulder_violation(t, c.q + 3 * k);
    finish_posture(t, q_ref, c, k);
    min1.add(c.v1[k]);
  }
  const double keep1_below = min1.get() + kTieRad;
  RunningMin min2;
  for (int k = 0; k < n; ++k) {
    c.v2[k] = c.v1[k] <= keep1_below ? orientation_score(t, c.q + 3 * k, c.trig + 4 * k) : kInf;
    min2.add(c.v2[k]);
  }
  return pick(c, n, keep1_below, min2.get() + kTieRad);
}

// The same pick with the work that cannot change it left out. `_pick` replaces a score by inf
// where an earlier one does not keep the candidate, so a candidate needs
//   - its sIE (two sin/cos pairs and an atan2) only if its sAA + sFE violation, a lower bound
//     of its first score, is within the tie of the least first score found so far;
//   - its second score only where the first keeps it, and its exact value only if its lower
//     bound (orientation_bound) is within the tie of the least second score found so far.
// Each stage starts with the candidate whose bound is least, so the running minimum is the
// final one soon. A skipped candidate keeps its bound in the score, above min + tie, which
// `pick` then reads as not kept: the result is score_and_pick_plain's, bit for bit.
int score_and_pick(const SearchTarget& t, const double q_ref[5], int n, const Candidates& c,
                   const double* table, int n_table) {
  int first = 0;
  double first_bound = kInf;
  for (int k = 0; k < n; ++k) {
    double cg, sg;
    gamma_trig(c, k, table, n_table, &cg, &sg);
    kin::swivel_shoulder(t.circle, cg, sg, c.elbow + 3 * k, c.q + 3 * k);
    c.v1[k] = shoulder_violation(t, c.q + 3 * k);
    if (c.v1[k] < first_bound) {
      first_bound = c.v1[k];
      first = k;
    }
  }
  RunningMin min1;
  finish_posture(t, q_ref, c, first);
  min1.add(c.v1[first]);
  for (int k = 0; k < n; ++k) {
    if (k == first || c.v1[k] > min1.value + kTieRad) continue;
    finish_posture(t, q_ref, c, k);
    min1.add(c.v1[k]);
  }
  const double keep1_below = min1.get() + kTieRad;
  RunningMin min2;
  if (t.palm_fix == 0.0) {
    // torch's second score is clamp(...) * 0 = 0 at every candidate.
    for (int k = 0; k < n; ++k) {
      c.v2[k] = c.v1[k] <= keep1_below ? 0.0 : kInf;
      min2.add(c.v2[k]);
    }
  } else if (orientation_boundable(t)) {
    // The bounds first (exact zeros count at once); then the exact scores, the least bound
    // first, of the candidates whose bound does not rule them out. `open` marks a bound.
    double* open = c.flag;
    first = -1;
    first_bound = kInf;
    for (int k = 0; k < n; ++k) {
      open[k] = 0.0;
      if (!(c.v1[k] <= keep1_below)) {
        c.v2[k] = kInf;
        continue;
      }
      bool exact;
      c.v2[k] = orientation_bound(t, c.trig + 4 * k, c.local + 2 * k, &exact);
      if (exact) {
        min2.add(c.v2[k]);
        continue;
      }
      open[k] = 1.0;
      if (first < 0 || c.v2[k] < first_bound) {
        first_bound = c.v2[k];
        first = k;
      }
    }
    if (first >= 0 && !(first_bound > min2.value + kTieRad)) {
      c.v2[first] = orientation_score(t, c.q + 3 * first, c.trig + 4 * first);
      min2.add(c.v2[first]);
      for (int k = 0; k < n; ++k) {
        if (k == first || open[k] == 0.0 || c.v2[k] > min2.value + kTieRad) continue;
        c.v2[k] = orientation_score(t, c.q + 3 * k, c.trig + 4 * k);
        min2.add(c.v2[k]);
      }
    }
  } else {
    for (int k = 0; k < n; ++k) {
      c.v2[k] =
          c.v1[k] <= keep1_below ? orientation_score(t, c.q + 3 * k, c.trig + 4 * k) : kInf;
      min2.add(c.v2[k]);
    }
  }
  return pick(c, n, keep1_below, min2.get() + kTieRad);
}

// `_reference_swivel`: the swivel of q_ref's elbow (patient's arm) on the circle of p.
double reference_swivel(const SearchTarget& t, const double q_ref[5]) {
  double elbow[3], wrist[3], rel[3];
  kin::forward_kinematics(q_ref, t.d3, t.d5, elbow, wrist);
  const double along = dot3(elbow, t.n);
  for (int k = 0; k < 3; ++k) rel[k] = elbow[k] - along * t.n[k];
  return std::atan2(dot3(rel, t.v), dot3(rel, t.u));
}

// `swivel_search` from the prepared target: the NESM joints, clamped into the ranges. `table`:
// cos, sin of the sweep's uniform angles (fill_swivel_table), or null.
template <bool kPlain>
void search(const SearchTarget& t, const double q_ref[5], const double limits[5][2], int grid,
            int levels, int points, bool sweep, const double* table, double* scratch,
            double q4_out[4]) {
  const Candidates c = candidate_views(scratch, max_candidates(grid, points));
  auto score = kPlain ? score_and_pick_plain : score_and_pick;
  double best, step;
  if (sweep) {
    const int n = fill_candidates(std::atan2(t.v[0], t.u[0]), grid, c.gamma);
    const int k = score(t, q_ref, n, c, table, table != nullptr ? grid : 0);
    best = c.gamma[k];
    step = candidate_spacing(k, grid);
  } else {
    best = reference_swivel(t, q_ref);
    step = 2 * kPi / grid;
  }
  const int half = half_of(points);
  const int n = level_count(points);
  for (int level = 0; level < levels; ++level) {
    for (int k = 0; k < n; ++k) c.gamma[k] = best + step * (double(k - half) / half);
    best = c.gamma[score(t, q_ref, n, c, nullptr, 0)];
    step = step / half;
  }
  double q[3], trig[4];
  kin::swivel_posture(t.circle, best, q, trig);
  for (int j = 0; j < 3; ++j) q4_out[j] = clamp(q[j], limits[j][0], limits[j][1]);
  q4_out[3] = clamp(t.circle.q4, limits[3][0], limits[3][1]);
}

// Planner.networks for one row: the learnt goals (5) and the DMP weights (5 x (O - 1)).
void networks(const AdaptationModel& m, int s, const double context[6], double goals[5],
              double* weights, double* hidden) {
  const int nh = m.hidden, no = m.n_out;
  double x[6];
  for (int i = 0; i < 6; ++i) x[i] = (context[i] - m.x_mean[s * 6 + i]) / m.x_std[s * 6 + i];
  for (int j = 0; j < 5; ++j) {
    const std::size_t sj = std::size_t(s) * 5 + j;
    const double* w1 = m.W1 + sj * nh * 6;
    const double* b1 = m.b1 + sj * nh;
    for (int h = 0; h < nh; ++h) {
      // ATen's small bmm (einsum) sums the products in order from 0.
      double acc = 0.0;
      for (int i = 0; i < 6; ++i) acc += w1[h * 6 + i] * x[i];
      hidden[h] = 1.0 / (1.0 + std::exp(-(acc + b1[h])));
    }
    const double* w2 = m.W2 + sj * no * nh;
    const double* b2 = m.b2 + sj * no;
    const double* y_std = m.y_std + sj * no;
    const double* y_mean = m.y_mean + sj * no;
    for (int o = 0; o < no; ++o) {
      double acc = 0.0;
      for (int h = 0; h < nh; ++h) acc += w2[o * nh + h] * hidden[h];
      const double y = (acc + b2[o]) * y_std[o] + y_mean[o];
      if (o == 0) {
        goals[j] = y;
      } else {
        weights[j * (no - 1) + (o - 1)] = y;
      }
    }
  }
}

// Planner._palm_correction: wPS from the subtask's fixed hand orientation on the adapted NESM
// joints (link_rotations' R_04, eqs 24-25), in the wPS range; the learnt wPS elsewhere.
double palm_corrected_wps(const AdaptationModel& m, int s, const double q[5]) {
  kin::Chain ch;
  const double nesm[4] = {q[0], q[1], q[2], q[3]};
  kin::chain_columns(nesm, &ch);
  const double* d = m.palm_dir + 3 * s;
  const double da = dot3(ch.r04.col[0], d), db = dot3(ch.r04.col[1], d);
  const double thumb = m.palm_axis[s];
  double wps = (1 - thumb) * std::atan2(da, db) + thumb * std::atan2(-db, da);
  wps = clamp(wps, m.limits[4][0], m.limits[4][1]);
  const double fix = m.palm_fix[s];
  return fix * wps + (1 - fix) * q[4];
}

}  // namespace

const char* check_adaptation_model(const AdaptationModel& m) {
  if (m.n_subtasks < 1 || m.hidden < 1 || m.n_out < 1) return "no subtasks, hidden or outputs";
  const double* arrays[] = {m.W1,         m.b1,         m.W2,    m.b2,       m.x_mean,
                            m.x_std,      m.y_mean,     m.y_std, m.target_sel, m.target_off,
                            m.adapt,      m.palm_dir,   m.palm_fix, m.palm_axis};
  for (const double* a : arrays) {
    if (a == nullptr) return "a table is missing (null pointer)";
  }
  if (m.loops < 0) return "loops must be >= 0";
  if (m.swivel_grid < 1) return "swivel grid must be >= 1";
  if (m.swivel_levels < 0) return "swivel levels must be >= 0";
  // One point per level would make the level's offsets 0 / 0.
  if (m.swivel_points < 3) return "swivel points must be >= 3";
  for (const auto& range : m.limits) {
    if (!(range[0] <= range[1])) return "a joint range is empty or NaN";
  }
  if (!(m.reach_tolerance_m >= 0.0)) return "reach tolerance must be >= 0";
  return nullptr;
}

std::size_t swivel_scratch_doubles(int grid, int points) {
  return std::size_t(max_candidates(grid, points)) * kPerCandidate;
}

std::size_t adaptation_scratch_doubles(const AdaptationModel& m) {
  return std::size_t(m.hidden) + swivel_scratch_doubles(m.swivel_grid, m.swivel_points);
}

int swivel_candidates(const double p[3], int grid, double* gamma, double* spacing) {
  double n[3], u[3], v[3];
  kin::circle_frame(p, n, u, v);
  const int count = fill_candidates(std::atan2(v[0], u[0]), grid, gamma);
  for (int k = 0; k < count; ++k) spacing[k] = candidate_spacing(k, grid);
  return count;
}

std::size_t swivel_table_doubles(int grid) { return std::size_t(2) * grid; }

void fill_swivel_table(int grid, double* table) {
  for (int i = 0; i < grid; ++i) {
    const double gamma = uniform_candidate(i, grid);
    table[2 * i] = std::cos(gamma);
    table[2 * i + 1] = std::sin(gamma);
  }
}

void swivel_search(const double q_ref[5], const double target[3], const double arm_lengths[2],
                   const double limits[5][2], const double palm_dir[3], double palm_fix,
                   double palm_axis, int grid, int levels, int points, bool sweep,
                   double q4_out[4], double* scratch, bool plain) {
  SearchTarget t;
  prepare_target(target, arm_lengths, limits, palm_dir, palm_fix, palm_axis, &t);
  if (plain) {
    search<true>(t, q_ref, limits, grid, levels, points, sweep, nullptr, scratch, q4_out);
  } else {
    search<false>(t, q_ref, limits, grid, levels, points, sweep, nullptr, scratch, q4_out);
  }
}

void adapt_request(const AdaptationModel& m, int s, const double context[6],
                   const double arm_lengths[2], double goals[5], double* weights,
                   bool* reachable, double* scratch, AdaptationInfo* info) {
  double learnt[5];
  networks(m, s, context, learnt, weights, scratch);
  double target[3];
  for (int k = 0; k < 3; ++k) {
    const double* sel = m.target_sel + (std::size_t(s) * 3 + k) * 6;
    double acc = 0.0;
    for (int i = 0; i < 6; ++i) acc += sel[i] * context[i];
    target[k] = acc + m.target_off[s * 3 + k];
  }
  const double adapt = m.adapt[s];
  double q[5];
  for (int j = 0; j < 5; ++j) q[j] = learnt[j];
  // A rest subtask (adapt 0) keeps 0 * (its adapted goal) of the loops below: torch runs them
  // and multiplies the result away, so they are skipped here.
  if (adapt != 0.0 && m.loops > 0) {
    SearchTarget t;
    prepare_target(target, arm_lengths, m.limits, m.palm_dir + 3 * s, m.palm_fix[s],
                   m.palm_axis[s], &t);
    double* search_scratch = scratch + m.hidden;
    for (int done = 1; done <= m.loops; ++done) {
      double q4[4];
      search<false>(t, q, m.limits, m.swivel_grid, m.swivel_levels, m.swivel_points,
                    done == 1, m.swivel_table, search_scratch, q4);
      for (int j = 0; j < 4; ++j) q[j] = q4[j];
    }
    q[4] = palm_corrected_wps(m, s, q);
  }
  const double has_rest = m.has_rest ? 1.0 : 0.0;
  bool inside = true;
  for (int j = 0; j < 5; ++j) {
    const double lo = m.limits[j][0], hi = m.limits[j][1];
    const double rest = has_rest * m.rest_q[j] + (1 - has_rest) * clamp(learnt[j], lo, hi);
    goals[j] = adapt * q[j] + (1 - adapt) * rest;
    inside = inside && goals[j] >= lo - kRangeSlackRad && goals[j] <= hi + kRangeSlackRad;
  }
  double elbow[3], wrist[3], miss[3];
  kin::forward_kinematics(goals, arm_lengths[0], arm_lengths[1], elbow, wrist);
  for (int k = 0; k < 3; ++k) miss[k] = target[k] - wrist[k];
  const double error = kin::norm3(miss);
  const bool near = error <= m.reach_tolerance_m || adapt < 0.5;
  *reachable = inside && near;
  if (info != nullptr) {
    for (int k = 0; k < 3; ++k) info->target_m[k] = target[k];
    info->reach_error_m = error;
    for (int j = 0; j < 5; ++j) info->learnt_goals[j] = learnt[j];
  }
}

}  // namespace exo
