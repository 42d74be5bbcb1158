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
constexpr double kRangeSlackRad = 1e-9;  // reach_status's range slack

// `(points - 1) // 2`; a refinement level scores 2 half + 1 angles (also for an even `points`,
// as torch.arange(-half, half + 1) does).
int half_of(int points) { return (points - 1) / 2; }

int level_count(int points) { return 2 * half_of(points) + 1; }

// The first level's candidates: the uniform grid and 2 singular_steps + 1 around gamma_s.
int sweep_count(const AdaptationModel& m) { return m.swivel_grid + 2 * m.singular_steps + 1; }

int max_candidates(const AdaptationModel& m) {
  const int sweep = sweep_count(m);
  const int level = level_count(m.swivel_points);
  return sweep > level ? sweep : level;
}

// `_candidates`' offsets h (torch.logspace(log10(first), log10(last), steps): the first half
// from the start, the second from the end, as torch computes them) and their cells
// h (ratio - 1) + floor, into h[0..steps) and cell[0..steps).
void singular_offsets(const AdaptationModel& m, double* h, double* cell) {
  const int steps = m.singular_steps;
  const double start = std::log10(m.singular_first_rad), end = std::log10(m.singular_last_rad);
  const double step = (end - start) / (steps - 1);
  const int halfway = steps / 2;
  for (int i = 0; i < steps; ++i) {
    h[i] = i < halfway ? std::pow(10.0, start + step * i)
                       : std::pow(10.0, end - step * (steps - i - 1));
  }
  const double ratio = std::pow(m.singular_last_rad / m.singular_first_rad, 1.0 / (steps - 1));
  for (int i = 0; i < steps; ++i) cell[i] = h[i] * (ratio - 1) + m.singular_cell_floor_rad;
}

// Per scored candidate: gamma, its cos and sin, the three scores, sAA/sFE/sIE, the 4 cos/sin
// and the forearm's 2 components swivel_sie made, the elbow, and a flag.
constexpr int kPerCandidate = 1 + 2 + 3 + 3 + 4 + 2 + 3 + 1;

// What every loop of one request shares: the shell-clipped target p and its circles, the arm,
// the ranges and the hand-orientation constraint.
struct SearchTarget {
  double tie, slack;                 // adaptation._TIE_RAD, ORIENTATION_SLACK_RAD
  double cos_slack_above, cos_slack_below;  // cos(slack) + 2e-9 and - 1e-7
  double outside;                    // surely_outside's margin: 1e-9 + 10 tie
  int steps;                         // singular_steps
  const double *h, *cell;            // singular_offsets
  double p[3];
  double d3, d5;
  kin::SwivelCircle circle;  // swivel_postures' frame of p
  double n[3], u[3], v[3];   // _circle_frame(p)
  double lo[3], hi[3];       // sAA, sFE, sIE ranges
  double wps_lo, wps_hi;
  double palm_dir[3], palm_fix, palm_axis;
  double c4, s4;  // cos q4, -sin q4 of _hand_components (eFE is the same at every swivel)
  // The wPS range as centre and half width (cos, sin of the centre; cos of the half width), for
  // orientation_reach's test that a wPS lies inside it; wps_free: the range holds every angle.
  double wps_cos_c, wps_sin_c, wps_cos_w;
  bool wps_free;
  double palm_norm1;  // |dx| + |dy| + |dz|: what errors of the hand components scale with
  // surely_outside's tests: e0 below sfe_above means sFE > its range + `outside`, above
  // sfe_below sFE < its range - `outside` (+-2: no test); sAA's range widened by `outside` as
  // centre direction and cos of the half width (NaN: no test).
  double sfe_above, sfe_below;
  double saa_cos_c, saa_sin_c, saa_cos_w;
};

struct Candidates {
  double *gamma, *cs, *v1, *v2, *dd, *q, *trig, *local, *elbow, *flag;
};

Candidates candidate_views(double* scratch, int n) {
  Candidates c;
  c.gamma = scratch;
  c.cs = c.gamma + n;
  c.v1 = c.cs + 2 * n;
  c.v2 = c.v1 + n;
  c.dd = c.v2 + n;
  c.q = c.dd + n;
  c.trig = c.q + 3 * n;
  c.local = c.trig + 4 * n;
  c.elbow = c.local + 2 * n;
  c.flag = c.elbow + 3 * n;
  return c;
}

// `offsets`: singular_offsets' h then cells (2 singular_steps).
void prepare_target(const AdaptationModel& m, const double target[3], const double arm[2],
                    const double palm_dir[3], double palm_fix, double palm_axis,
                    const double* offsets, SearchTarget* t) {
  const auto& limits = m.limits;
  t->tie = m.tie_rad;
  t->slack = m.orientation_slack_rad;
  t->cos_slack_above = std::cos(t->slack) + 2e-9;
  t->cos_slack_below = std::cos(t->slack) - 1e-7;
  t->outside = 1e-9 + 10.0 * t->tie;
  t->steps = m.singular_steps;
  t->h = offsets;
  t->cell = offsets + m.singular_steps;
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
  t->palm_norm1 = std::fabs(palm_dir[0]) + std::fabs(palm_dir[1]) + std::fabs(palm_dir[2]);
  // q2 = -asin(e0) and asin increases: q2 > hi + o iff e0 < sin(-hi - o).
  const double above = -t->hi[1] - t->outside, below = -t->lo[1] + t->outside;
  t->sfe_above = above >= -0.5 * kPi ? std::sin(above) : -2.0;
  t->sfe_below = below <= 0.5 * kPi ? std::sin(below) : 2.0;
  const double saa_c = 0.5 * (t->lo[0] + t->hi[0]);
  const double saa_w = 0.5 * (t->hi[0] - t->lo[0]) + t->outside;
  const bool saa_test = t->lo[0] >= -kPi && t->hi[0] <= kPi && std::sin(saa_w) > 1e-3;
  t->saa_cos_c = saa_test ? std::cos(saa_c) : kNaN;
  t->saa_sin_c = saa_test ? std::sin(saa_c) : kNaN;
  t->saa_cos_w = saa_test ? std::cos(saa_w) : kNaN;
}

// The uniform part of `_candidates` (wrapped as there).
double uniform_candidate(int i, int grid) {
  const double step = 2 * kPi / grid;
  return kin::remainder((((i + 0.5) * step - kPi) + 0.0) + kPi, 2 * kPi) - kPi;
}

// `_candidates` given gamma_s = atan2(v_x, u_x) of the circle frame (the uniform angles from
// `table`, if not null: fill_swivel_table's).
int fill_candidates(double g_s, int grid, int steps, const double* h, double* gamma,
                    const double* table) {
  int k = 0;
  for (int i = 0; i < grid; ++i) {
    gamma[k++] = table != nullptr ? table[3 * i] : uniform_candidate(i, grid);
  }
  for (int i = steps - 1; i >= 0; --i) gamma[k++] = g_s + -h[i];
  gamma[k++] = g_s + 0.0;
  for (int i = 0; i < steps; ++i) gamma[k++] = g_s + h[i];
  for (int i = grid; i < k; ++i) gamma[i] = kin::remainder(gamma[i] + kPi, 2 * kPi) - kPi;
  return k;
}

// The spacing of candidate k of fill_candidates (its `cells`).
double candidate_spacing(int k, int grid, int steps, const double* cell) {
  if (k < grid) return 2 * kPi / grid;
  // cat([h.flip(0), h[:1], h]): h[steps - 1] .. h[0], h[0], h[0] .. h[steps - 1]
  const int i = k - grid - steps;  // -steps .. steps
  return cell[i < 0 ? -i - 1 : i > 0 ? i - 1 : 0];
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
  return clamp_min(err - t.slack, 0.0) * t.palm_fix;
}

// Whether orientation_reach's bounds hold for this target: the hand axis is the palm or the
// thumb (the dot product is then at most R) and the score's factor is not negative.
bool orientation_boundable(const SearchTarget& t) {
  return (t.palm_axis == 0.0 || t.palm_axis == 1.0) && t.palm_fix >= 0.0 &&
         t.palm_fix < kInf;
}

// What orientation_score can be told without its atan2, sin, cos and acos. The axis' dot
// product with d is R cos(wPS - wPS*) with R = |(da, db)| and wPS* the angle the formulas'
// atan2 returns, so
//   - if wPS* lies inside the wPS range (it is not clamped) the dot product is R to rounding,
//     and if R exceeds cos(slack) + 2e-9 the error is below the slack by more than acos's
//     rounding: the score is exactly 0 (*exact = true);
//   - else the error is at least acos(R) (reach_threshold turns that into a test).
// Returns R, or -1 where it is not at hand. cos q3 and -sin q3 come from
// q3 = atan2(-local_y, local_x) as local / |local|, within ~1e-16 of std::cos / std::sin of
// it; the margins (1e-12 on R, 1e-9 on the range test) cover that and the roundings of the
// exact score many times over.
double orientation_reach(const SearchTarget& t, const double trig[4], const double local[2],
                         bool* exact) {
  *exact = false;
  double c3 = 1.0, s3 = 0.0;  // q3 = 0 on a straight arm
  if (t.circle.bent) {
    const double r = std::sqrt(local[0] * local[0] + local[1] * local[1]);
    if (!(r > 1e-150)) return -1.0;
    c3 = local[0] / r;
    s3 = local[1] / r;
  }
  double da, db;
  hand_components(t, trig, c3, s3, &da, &db);
  const double reach = std::sqrt(da * da + db * db);
  if (!(reach == reach)) return -1.0;
  if (reach - 1e-12 > t.cos_slack_above) {
    // cos and sin of wPS* times R: (db, da) for the palm (wPS* = atan2(da, db)), (da, -db) for
    // the thumb (atan2(-db, da)).
    const double x = t.palm_axis == 0.0 ? db : da, y = t.palm_axis == 0.0 ? da : -db;
    if (t.wps_free ||
        x * t.wps_cos_c + y * t.wps_sin_c > reach * (t.wps_cos_w + 1e-9) + 1e-12) {
      *exact = true;
    }
  }
  return reach;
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

// cos and sin of c.gamma[k] into c.cs: from `table` (gamma, cos, sin) for k < n_table, else
// computed.
inline void gamma_trig(const Candidates& c, int k, const double* table, int n_table) {
  if (k < n_table) {
    c.cs[2 * k] = table[3 * k + 1];
    c.cs[2 * k + 1] = table[3 * k + 2];
  } else {
    c.cs[2 * k] = std::cos(c.gamma[k]);
    c.cs[2 * k + 1] = std::sin(c.gamma[k]);
  }
}

// One joint's part of `limit_violation`.
inline double violation(double q, double lo, double hi) {
  return clamp_min(lo - q, 0.0) + clamp_min(q - hi, 0.0);
}

// Candidate k's posture (from its elbow) and its first and third scores, as `_scores`.
inline void evaluate_posture(const SearchTarget& t, const double q_ref[5], const Candidates& c,
                             int k) {
  double* q = c.q + 3 * k;
  const double* elbow = c.elbow + 3 * k;
  kin::swivel_shoulder(t.circle, elbow, q);
  q[2] = kin::swivel_sie(t.circle, elbow, q, c.trig + 4 * k, c.local + 2 * k);
  c.v1[k] = sum3(violation(q[0], t.lo[0], t.hi[0]), violation(q[1], t.lo[1], t.hi[1]),
                 violation(q[2], t.lo[2], t.hi[2]));
  double d[3];
  for (int j = 0; j < 3; ++j) d[j] = q[j] - q_ref[j];
  c.dd[k] = sum3(d[0] * d[0], d[1] * d[1], d[2] * d[2]);
}

// `_pick` once the scores that can matter are in place: v1 everywhere (or a lower bound above
// min1 + tie), v2 where v1 keeps the candidate (or inf where it cannot be picked), dd where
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
                         const Candidates& c, const double* table, int n_table,
                         const double* /*around*/) {
  RunningMin min1;
  for (int k = 0; k < n; ++k) {
    gamma_trig(c, k, table, n_table);
    kin::swivel_elbow(t.circle, c.cs[2 * k], c.cs[2 * k + 1], c.elbow + 3 * k);
    evaluate_posture(t, q_ref, c, k);
    min1.add(c.v1[k]);
  }
  const double keep1_below = min1.get() + t.tie;
  RunningMin min2;
  for (int k = 0; k < n; ++k) {
    c.v2[k] = c.v1[k] <= keep1_below ? orientation_score(t, c.q + 3 * k, c.trig + 4 * k) : kInf;
    min2.add(c.v2[k]);
  }
  return pick(c, n, keep1_below, min2.get() + t.tie);
}

// atan2(y, x) to ~1e-15 rad, for bounds only (not std::atan2's last bits): the octant, a
// 16-interval table of atan and a short series; the sign of y (also of a zero) as std::atan2.
// NaN for x = y = 0.
constexpr double kAtanTable[17] = {
    0x0.0p+0,              0x1.ff55bb72cfdeap-5, 0x1.fd5ba9aac2f6ep-4, 0x1.7b97b4bce5b02p-3,
    0x1.f5b75f92c80ddp-3,  0x1.362773707ebccp-2, 0x1.6f61941e4def1p-2, 0x1.a64eec3cc23fdp-2,
    0x1.dac670561bb4fp-2,  0x1.0657e94db30d0p-1, 0x1.1e00babdefeb4p-1, 0x1.345f01cce37bbp-1,
    0x1.4978fa3269ee1p-1,  0x1.5d58987169b18p-1, 0x1.700a7c5784634p-1, 0x1.819d0b7158a4dp-1,
    0x1.921fb54442d18p-1};  // atan(i / 16)

double atan2_near(double y, double x) {
  const double ax = std::fabs(x), ay = std::fabs(y);
  const bool swap = ay > ax;
  const double r = swap ? ax / ay : ay / ax;  // in [0, 1]
  if (!(r >= 0.0 && r <= 1.0)) return kNaN;
  const int i = static_cast<int>(r * 16.0 + 0.5);
  const double c = i * 0.0625;
  const double u = (r - c) / (1.0 + r * c);  // atan(r) = atan(c) + atan(u), |u| <= 1/32
  const double u2 = u * u;
  const double series = u + u * u2 * (-1.0 / 3 + u2 * (1.0 / 5 + u2 * (-1.0 / 7 + u2 / 9)));
  double a = kAtanTable[i] + series;
  a = swap ? 0.5 * kPi - a : a;
  a = x < 0 ? kPi - a : a;
  return std::copysign(a, y);
}

// Whether candidate k's sFE or sAA lies surely more than t.outside = 1e-9 + 10 tie outside its
// range, from its elbow alone (no inverse function): then its first score is above
// t.outside / 2, more than the tie above 0. sFE by
// e0 = elbow_x / d3 against prepare_target's thresholds; sAA = atan2(e1, -e2) by the direction
// (-elbow_z, elbow_y) against the range's centre direction (outside the widened range iff
// cos(angle - centre) < cos(half width), and the linear distance swivel_shoulder's score
// measures is at least the angular one). The margins cover the rounding of e and of the tests
// (~1e-15 relative), and the error `de` of the elbow direction, many times over.
bool surely_outside(const SearchTarget& t, const Candidates& c, int k, double de) {
  const double* elbow = c.elbow + 3 * k;
  const double e0 = elbow[0] / t.circle.d3, margin = 1e-14 + 10.0 * de;
  if (e0 < t.sfe_above - margin || e0 > t.sfe_below + margin) return true;
  const double x = -elbow[2], y = elbow[1];
  const double rho = std::sqrt(x * x + y * y);
  return x * t.saa_cos_c + y * t.saa_sin_c < rho * t.saa_cos_w - margin * t.circle.d3;
}

// Lower bounds of candidate k's scores, from its elbow and without std::asin, std::atan2,
// std::sin, std::cos, in two steps (the second only for the candidates the first leaves in).
// `de` bounds the error of the elbow direction e = elbow / d3 against swivel_shoulder's (0 when
// the elbow was computed from std::cos, std::sin of gamma, as the exact posture is).
// shoulder_bounds: q1, q2 by atan2_near (error ~1e-15 for the same inputs), so within
// ~1e-15 + 1.5 de / |(e1, e2)| and ~1e-15 + 2 de / cos q2 of swivel_shoulder's angles; the bounds
// take them eps the worse way, 100 times that. It leaves in c.q and c.trig the angles and
//   cos q1, sin q1 = (-e2, e1) / |(e1, e2)|,  cos q2 = sqrt((1 - e0)(1 + e0)), sin q2 = -e0,
// within dtrig1 = 1e-15 + 3 de / |(e1, e2)| and dtrig2 = 1e-15 + de (1 + 1 / cos q2) of
// std::cos / std::sin of swivel_shoulder's angles (those are correct to an ulp), and those two
// in c.local; a computed candidate overwrites all of them. The bounds are of the sAA + sFE
// parts of the first and third scores, partial sums of them: the scores are sums of clamps of
// the angles and of squared differences, monotone in them, so the bounds hold for the rounded
// scores too. false where no bound is at hand.
bool shoulder_bounds(const SearchTarget& t, const double q_ref[5], const Candidates& c, int k,
                     double de, double* v1_lo, double* dd_lo) {
  const double* elbow = c.elbow + 3 * k;
  double e[3];
  for (int j = 0; j < 3; ++j) e[j] = elbow[j] / t.circle.d3;
  const double ec = clamp(e[0], -1.0, 1.0);
  const double rho = std::sqrt(e[1] * e[1] + e[2] * e[2]);
  if (!(rho > 1e-150)) return false;
  const double c2 = std::sqrt((1.0 - ec) * (1.0 + ec));
  // With a perturbed elbow, asin's slope bound needs cos q2 well above the perturbation, and q1
  // away from atan2's branch cut (-e2 < 0, e1 ~ 0), where the two sides differ by 2 pi.
  if (de > 0.0 && (!(c2 > 1e-3) || (-e[2] < 0.0 && std::fabs(e[1]) < 100.0 * de))) {
    return false;
  }
  const double inv_rho = 1.0 / rho;
  double* trig = c.trig + 4 * k;
  trig[0] = -e[2] * inv_rho;
  trig[1] = e[1] * inv_rho;
  trig[2] = c2;
  trig[3] = -ec;
  double* err = c.local + 2 * k;
  err[0] = 1e-15 + 3.0 * de * inv_rho;
  err[1] = de > 0.0 ? 1e-15 + de * (1.0 + 1.0 / c2) : 1e-15;
  double* q = c.q + 3 * k;
  q[0] = atan2_near(e[1], -e[2]);
  q[1] = -atan2_near(ec, c2);
  const double eps[2] = {1e-13 + 150.0 * de * inv_rho, de > 0.0 ? 1e-13 + 200.0 * de / c2 : 1e-13};
  double out[2], d[2];
  for (int j = 0; j < 2; ++j) {
    out[j] = clamp_min(t.lo[j] - (q[j] + eps[j]), 0.0) +
             clamp_min((q[j] - eps[j]) - t.hi[j], 0.0);
    d[j] = clamp_min(std::fabs(q[j] - q_ref[j]) - eps[j], 0.0);
  }
  *v1_lo = out[0] + out[1];
  *dd_lo = d[0] * d[0] + d[1] * d[1];
  return *v1_lo == *v1_lo && *dd_lo == *dd_lo;
}

// arm_bounds, after shoulder_bounds: q3 by swivel_sie's formula from those cos and sin, with
// the forearm direction f within df = de d3 / d5 (+ 1e-15) of swivel_sie's, so local_x, local_y
// within dl = 2 dtrig1 + 3 dtrig2 + 3 df + 5e-15 and q3 within ~dl / |local| + 1e-15 (eps 100
// times that + 1e-13); the full first and third scores' bounds. *reach_hi (where not null): an
// upper bound of the hand axis' largest dot product R (orientation_reach) from the same
// approximations, with cos q3, -sin q3 = local / |local|: R within
// |d|_1 (2 dtrig1 + 2 dtrig2 + 2 dl / |local|), margin 100 times that + 1e-12; the second score
// is then at least acos(reach_hi) - slack. false where no bound is at hand: a straight arm, and
// q3 within 100 dl of atan2's branch cut or where |local| < 1e-6 (the bound would be void).
bool arm_bounds(const SearchTarget& t, const double q_ref[5], const Candidates& c, int k,
                double de, double* v1_lo, double* dd_lo, double* reach_hi) {
  if (!t.circle.bent) return false;
  const double* elbow = c.elbow + 3 * k;
  const double* trig = c.trig + 4 * k;
  const double* err = c.local + 2 * k;
  const double inv_d5 = 1.0 / t.circle.d5;
  double f[3];
  for (int j = 0; j < 3; ++j) f[j] = (t.circle.wrist[j] - elbow[j]) * inv_d5;
  const double c1 = trig[0], s1 = trig[1], c2 = trig[2], s2 = trig[3];
  const double local_x = c2 * f[0] + s1 * s2 * f[1] - c1 * s2 * f[2];
  const double local_y = c1 * f[1] + s1 * f[2];
  const double size = std::sqrt(local_x * local_x + local_y * local_y);
  const double df = 1e-15 + de * t.circle.d3 * inv_d5;
  const double dl = 2.0 * err[0] + 3.0 * err[1] + 3.0 * df + 5e-15;
  // Near the branch cut (local_x < 0, local_y ~ 0) the two sides' atan2 differ by 2 pi.
  if (!(size > 1e-6) || (local_x < 0.0 && std::fabs(local_y) < 100.0 * dl + 1e-10)) {
    return false;
  }
  const double inv_size = 1.0 / size;
  const double q3 = atan2_near(-local_y, local_x), eps = 1e-13 + 100.0 * dl * inv_size;
  const double out = clamp_min(t.lo[2] - (q3 + eps), 0.0) + clamp_min((q3 - eps) - t.hi[2], 0.0);
  const double d = clamp_min(std::fabs(q3 - q_ref[2]) - eps, 0.0);
  *v1_lo = *v1_lo + out;
  *dd_lo = *dd_lo + d * d;
  if (!(*v1_lo == *v1_lo && *dd_lo == *dd_lo)) return false;
  if (reach_hi == nullptr) return true;
  double da, db;
  hand_components(t, trig, local_x * inv_size, local_y * inv_size, &da, &db);
  const double margin =
      1e-12 + 100.0 * t.palm_norm1 * (2.0 * err[0] + 2.0 * err[1] + 2.0 * dl * inv_size);
  *reach_hi = std::sqrt(da * da + db * db) + margin;
  return *reach_hi == *reach_hi;
}

// cos, sin of best + delta from cos, sin of best and the series of delta (|delta| <= 0.05:
// the terms left out are below 1e-19), for the bounds of a refinement level's candidates:
// within ~1e-15 of std::cos / std::sin of the angle (the elbow from them then within
// de = 1e-14 of the exact one's direction; swivel_elbow's numbers are at most 2 d3).
void shifted_trig(double cb, double sb, double delta, double* cg, double* sg) {
  const double d2 = delta * delta;
  const double sin_d = delta * (1.0 - d2 / 6 * (1.0 - d2 / 20 * (1.0 - d2 / 42 * (1.0 - d2 / 72))));
  const double cos_d = 1.0 - d2 / 2 * (1.0 - d2 / 12 * (1.0 - d2 / 30 * (1.0 - d2 / 56)));
  *cg = cb * cos_d - sb * sin_d;
  *sg = sb * cos_d + cb * sin_d;
}

constexpr double kShiftedTrigMaxDelta = 0.05;
constexpr double kShiftedTrigElbowError = 1e-14;

// A cosine below which a hand-axis dot product R means a second score above `best` + tie:
// cos(best + slack + 2 tie), lowered by 1e-9 for its rounding; -2 (none) past pi. For a
// palm_fix of 1 (the score is the error beyond the slack, unscaled).
double reach_threshold(const SearchTarget& t, double best) {
  const double angle = best + t.slack + 2.0 * t.tie;
  return angle < kPi ? std::cos(angle) - 1e-9 : -2.0;
}

// The same pick as score_and_pick_plain with the work that cannot change it left out.
// `_pick` keeps the candidates within the tie of the least first score (m1), of those the
// ones within the tie of the least second score (m2), and of those takes the first least third
// score. No score is below 0. With every candidate's scores bounded from below
// (shoulder_bounds, arm_bounds), a candidate's posture is not computed when
//   (1) its first score's bound is above the least first score found so far + tie: it is
//       never kept;
//   (2) a computed candidate has first score 0 (so m1 = 0 and the kept ones are those with a
//       first score <= tie), and its second score's bound is above the least second score of
//       the computed kept ones + tie: it is not kept by the second score and changes no
//       minimum;
//   (3) computed candidates have first score 0 and (first <= tie and) second score 0 (m1 =
//       m2 = 0), and its third score's bound is above the least third score of the computed
//       candidates with both scores <= tie (kept whatever the minima): it is not picked.
// A computed candidate's second score is computed when it is kept whatever m1 is (first
// score <= tie), exactly only where orientation_reach's tests cannot tell it (exactly 0, or
// above the least one + tie); the others' after all (the rare first scores in (tie, m1 + tie]).
// The candidate with the least bounds goes first, so the running minima are the final ones
// soon. A candidate left out holds a bound above m1 + tie in its first score, or inf in its
// second: `pick` reads either as not kept, so the result is score_and_pick_plain's, bit for bit
// (which the tests check on random and edge cases).
int score_and_pick(const SearchTarget& t, const double q_ref[5], int n, const Candidates& c,
                   const double* table, int n_table, const double* around) {
  const bool orientation_free = t.palm_fix == 0.0;  // the second score is 0 everywhere
  const bool boundable = orientation_boundable(t);
  const bool prune_orientation = boundable && t.palm_fix == 1.0;
  // around = {best, cos best, sin best} of a refinement level whose span allows shifted_trig:
  // the bounds then start from elbows a little off (de), a computed candidate from its own.
  const bool shifted = around != nullptr;
  const double de = shifted ? kShiftedTrigElbowError : 0.0;
  // The shoulder's bounds everywhere; the arm's where the first can be within the tie of the
  // least first score (at least the least bound); the first candidate to compute is the one
  // with the least bounds.
  double least = kInf;
  for (int k = 0; k < n; ++k) {
    if (shifted) {
      shifted_trig(around[1], around[2], c.gamma[k] - around[0], c.cs + 2 * k, c.cs + 2 * k + 1);
    } else {
      gamma_trig(c, k, table, n_table);
    }
    kin::swivel_elbow(t.circle, c.cs[2 * k], c.cs[2 * k + 1], c.elbow + 3 * k);
    // flag: 0 not computed, 1 computed, 3 computed with its second score; -1 the arm's bounds
    // pending, -2 all bounds pending (the first score is above t.outside / 2: surely_outside).
    c.flag[k] = 0.0;
    c.v2[k] = kInf;  // until computed: reach_hi, where known
    if (surely_outside(t, c, k, de)) {
      c.flag[k] = -2.0;
      c.v1[k] = 0.5 * t.outside;
      c.dd[k] = 0.0;
    } else if (shoulder_bounds(t, q_ref, c, k, de, c.v1 + k, c.dd + k)) {
      c.flag[k] = -1.0;  // the arm's bounds pending
    } else {
      c.v1[k] = -kInf;  // no bound: computed in any case
      c.dd[k] = -kInf;
    }
    if (c.v1[k] < least) least = c.v1[k];
  }
  int first = 0;
  double key[3] = {kInf, kInf, kInf};
  for (int k = 0; k < n; ++k) {
    if (c.flag[k] == -1.0) {
      c.flag[k] = 0.0;
      if (!(c.v1[k] <= least + t.tie)) continue;
      double reach = kInf;
      if (!arm_bounds(t, q_ref, c, k, de, c.v1 + k, c.dd + k,
                      prune_orientation ? &reach : nullptr)) {
        c.v1[k] = -kInf;
        c.dd[k] = -kInf;
      } else {
        c.v2[k] = reach;
      }
    }
    const double reach = c.v2[k];
    const double orient = reach < t.cos_slack_below ? t.cos_slack_below - reach : 0.0;
    const bool better =
        c.v1[k] < key[0] ||
        (c.v1[k] == key[0] && (orient < key[1] || (orient == key[1] && c.dd[k] < key[2])));
    if (better) {
      first = k;
      key[0] = c.v1[k];
      key[1] = orient;
      key[2] = c.dd[k];
    }
  }
  RunningMin min1, min2;
  bool m1_zero = false, m2_zero = false;
  double best_dd = kInf;        // least third score of the computed ones kept whatever
  double threshold = -2.0;      // reach_threshold(min2 so far)
  auto second = [&](int k) {    // k computed, first score <= tie
    const double* trig = c.trig + 4 * k;
    double score;
    if (orientation_free) {
      score = 0.0;
    } else if (boundable) {
      bool zero;
      const double reach = orientation_reach(t, trig, c.local + 2 * k, &zero);
      if (zero) {
        score = 0.0;
      } else if (prune_orientation && reach >= 0.0 && reach + 1e-12 < threshold) {
        score = kInf;  // above min2 + tie: not kept, and no minimum
      } else {
        score = orientation_score(t, c.q + 3 * k, trig);
      }
    } else {
      score = orientation_score(t, c.q + 3 * k, trig);
    }
    c.v2[k] = score;
    c.flag[k] = 3.0;
    if (score < min2.value && prune_orientation) threshold = reach_threshold(t, score);
    min2.add(score);
    if (score == 0.0) m2_zero = true;
    if (score <= t.tie && c.dd[k] < best_dd) best_dd = c.dd[k];
  };
  auto compute = [&](int k) {
    if (shifted) {
      gamma_trig(c, k, nullptr, 0);
      kin::swivel_elbow(t.circle, c.cs[2 * k], c.cs[2 * k + 1], c.elbow + 3 * k);
    }
    evaluate_posture(t, q_ref, c, k);
    c.flag[k] = 1.0;
    min1.add(c.v1[k]);
    if (c.v1[k] == 0.0) m1_zero = true;
    if (c.v1[k] <= t.tie) second(k);
  };
  compute(first);
  for (int k = 0; k < n; ++k) {
    if (k == first || c.v1[k] > min1.value + t.tie) continue;                      // (1)
    if (c.flag[k] == -2.0) {  // the least first score is above 0 after all: the real bounds
      c.flag[k] = 0.0;
      double reach = kInf;
      if (shoulder_bounds(t, q_ref, c, k, de, c.v1 + k, c.dd + k) &&
          arm_bounds(t, q_ref, c, k, de, c.v1 + k, c.dd + k,
                     prune_orientation ? &reach : nullptr)) {
        c.v2[k] = reach;
      } else {
        c.v1[k] = -kInf;
        c.dd[k] = -kInf;
      }
      if (c.v1[k] > min1.value + t.tie) continue;                                  // (1)
    }
    if (m1_zero && prune_orientation && c.v2[k] < threshold) continue;             // (2)
    if (m1_zero && m2_zero && c.dd[k] > best_dd) continue;                         // (3)
    compute(k);
  }
  const double keep1_below = min1.get() + t.tie;
  for (int k = 0; k < n; ++k) {
    if (c.flag[k] == 1.0 && c.v1[k] <= keep1_below) {
      c.v2[k] = orientation_free ? 0.0 : orientation_score(t, c.q + 3 * k, c.trig + 4 * k);
      min2.add(c.v2[k]);
    } else if (c.flag[k] != 3.0) {
      c.v2[k] = kInf;
    }
  }
  return pick(c, n, keep1_below, min2.get() + t.tie);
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
// fill_swivel_table's, or null.
template <bool kPlain>
void search(const AdaptationModel& m, const SearchTarget& t, const double q_ref[5], bool sweep,
            const double* table, double* scratch, double q4_out[4]) {
  const int grid = m.swivel_grid;
  const Candidates c = candidate_views(scratch, max_candidates(m));
  auto score = kPlain ? score_and_pick_plain : score_and_pick;
  double best, step;
  if (sweep) {
    const int n = fill_candidates(std::atan2(t.v[0], t.u[0]), grid, t.steps, t.h, c.gamma, table);
    const int k = score(t, q_ref, n, c, table, table != nullptr ? grid : 0, nullptr);
    best = c.gamma[k];
    step = candidate_spacing(k, grid, t.steps, t.cell);
  } else {
    best = reference_swivel(t, q_ref);
    step = 2 * kPi / grid;
  }
  const int half = half_of(m.swivel_points);
  const int n = level_count(m.swivel_points);
  for (int level = 0; level < m.swivel_levels; ++level) {
    for (int k = 0; k < n; ++k) c.gamma[k] = best + step * (double(k - half) / half);
    // The level's angles are best + up to `step` (rounded): its candidates' cos and sin for the
    // bounds by the series around best where that is short.
    const double around[3] = {best, std::cos(best), std::sin(best)};
    const bool near = step <= kShiftedTrigMaxDelta * (1.0 - 1e-9);
    best = c.gamma[score(t, q_ref, n, c, nullptr, 0, near ? around : nullptr)];
    step = step / half;
  }
  double q[3], trig[4];
  kin::swivel_posture(t.circle, best, q, trig);
  for (int j = 0; j < 3; ++j) q4_out[j] = clamp(q[j], m.limits[j][0], m.limits[j][1]);
  q4_out[3] = clamp(t.circle.q4, m.limits[3][0], m.limits[3][1]);
}

// The singular offsets and cells of `m`: from its table, else computed into `scratch`
// (2 singular_steps doubles).
const double* offsets_of(const AdaptationModel& m, double* scratch) {
  if (m.swivel_table != nullptr) return m.swivel_table + 3 * m.swivel_grid;
  singular_offsets(m, scratch, scratch + m.singular_steps);
  return scratch;
}

// Planner.networks for one row: the learnt goals (5) and the DMP weights (5 x (O - 1)).
// `scratch`: hidden + n_out doubles.
void networks(const AdaptationModel& m, int s, const double context[6], double goals[5],
              double* weights, double* scratch) {
  const int nh = m.hidden, no = m.n_out;
  double* hidden = scratch;
  double* acc = scratch + nh;
  double x[6];
  for (int i = 0; i < 6; ++i) x[i] = (context[i] - m.x_mean[s * 6 + i]) / m.x_std[s * 6 + i];
  for (int j = 0; j < 5; ++j) {
    const std::size_t sj = std::size_t(s) * 5 + j;
    const double* w1 = m.W1 + sj * nh * 6;
    const double* b1 = m.b1 + sj * nh;
    for (int h = 0; h < nh; ++h) {
      // Each sum in order from 0, as ATen's small bmm (einsum) does; torch's large ones (BLAS)
      // add in another order, ~1e-16 relative away.
      double sum = 0.0;
      for (int i = 0; i < 6; ++i) sum += w1[h * 6 + i] * x[i];
      hidden[h] = 1.0 / (1.0 + std::exp(-(sum + b1[h])));
    }
    // Four outputs' sums side by side, each in order from 0 as above: four independent chains
    // of additions instead of one as long as the hidden layer.
    const double* w2 = m.W2 + sj * no * nh;
    int o = 0;
    for (; o + 4 <= no; o += 4) {
      const double* r0 = w2 + o * nh;
      const double *r1 = r0 + nh, *r2 = r1 + nh, *r3 = r2 + nh;
      double a0 = 0.0, a1 = 0.0, a2 = 0.0, a3 = 0.0;
      for (int h = 0; h < nh; ++h) {
        a0 += r0[h] * hidden[h];
        a1 += r1[h] * hidden[h];
        a2 += r2[h] * hidden[h];
        a3 += r3[h] * hidden[h];
      }
      acc[o] = a0;
      acc[o + 1] = a1;
      acc[o + 2] = a2;
      acc[o + 3] = a3;
    }
    for (; o < no; ++o) {
      double sum = 0.0;
      for (int h = 0; h < nh; ++h) sum += w2[o * nh + h] * hidden[h];
      acc[o] = sum;
    }
    const double* b2 = m.b2 + sj * no;
    const double* y_std = m.y_std + sj * no;
    const double* y_mean = m.y_mean + sj * no;
    for (o = 0; o < no; ++o) {
      const double y = (acc[o] + b2[o]) * y_std[o] + y_mean[o];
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
  const double* arrays[] = {m.W1,     m.b1,         m.W2,         m.b2,    m.x_mean,
                            m.x_std,  m.y_mean,     m.y_std,      m.adapt, m.target_sel,
                            m.target_off, m.palm_dir, m.palm_fix, m.palm_axis};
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
  if (!(m.tie_rad >= 0.0 && m.tie_rad <= 1e-6)) return "tie_rad must be in [0, 1e-6]";
  if (!(m.orientation_slack_rad >= 0.0 && m.orientation_slack_rad < 0.5 * kPi)) {
    return "orientation_slack_rad must be in [0, pi / 2)";
  }
  if (m.singular_steps < 2) return "singular_steps must be >= 2";
  if (!(m.singular_first_rad > 0.0 && m.singular_last_rad > m.singular_first_rad &&
        m.singular_last_rad < kPi)) {
    return "the singular span must be 0 < first < last < pi";
  }
  if (!(m.singular_cell_floor_rad >= 0.0 && m.singular_cell_floor_rad < kPi)) {
    return "singular_cell_floor_rad must be in [0, pi)";
  }
  return nullptr;
}

std::size_t swivel_scratch_doubles(const AdaptationModel& m) {
  return std::size_t(max_candidates(m)) * kPerCandidate + 2 * std::size_t(m.singular_steps);
}

std::size_t adaptation_scratch_doubles(const AdaptationModel& m) {
  return std::size_t(m.hidden) + m.n_out + swivel_scratch_doubles(m);
}

int swivel_candidate_count(const AdaptationModel& m) { return sweep_count(m); }

int swivel_candidates(const AdaptationModel& m, const double p[3], double* gamma,
                      double* spacing, double* scratch) {
  double n[3], u[3], v[3];
  kin::circle_frame(p, n, u, v);
  const double* offsets = offsets_of(m, scratch);
  const int steps = m.singular_steps;
  const int count =
      fill_candidates(std::atan2(v[0], u[0]), m.swivel_grid, steps, offsets, gamma, nullptr);
  for (int k = 0; k < count; ++k) {
    spacing[k] = candidate_spacing(k, m.swivel_grid, steps, offsets + steps);
  }
  return count;
}

std::size_t swivel_table_doubles(const AdaptationModel& m) {
  return std::size_t(3) * m.swivel_grid + 2 * std::size_t(m.singular_steps);
}

void fill_swivel_table(const AdaptationModel& m, double* table) {
  for (int i = 0; i < m.swivel_grid; ++i) {
    const double gamma = uniform_candidate(i, m.swivel_grid);
    table[3 * i] = gamma;
    table[3 * i + 1] = std::cos(gamma);
    table[3 * i + 2] = std::sin(gamma);
  }
  double* offsets = table + 3 * m.swivel_grid;
  singular_offsets(m, offsets, offsets + m.singular_steps);
}

void swivel_search(const AdaptationModel& m, const double q_ref[5], const double target[3],
                   const double arm_lengths[2], const double palm_dir[3], double palm_fix,
                   double palm_axis, bool sweep, double q4_out[4], double* scratch,
                   bool plain) {
  const double* offsets = offsets_of(m, scratch);
  double* search_scratch = scratch + 2 * m.singular_steps;
  SearchTarget t;
  prepare_target(m, target, arm_lengths, palm_dir, palm_fix, palm_axis, offsets, &t);
  if (plain) {
    search<true>(m, t, q_ref, sweep, m.swivel_table, search_scratch, q4_out);
  } else {
    search<false>(m, t, q_ref, sweep, m.swivel_table, search_scratch, q4_out);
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
    double* search_scratch = scratch + m.hidden + m.n_out;
    const double* offsets = offsets_of(m, search_scratch);
    search_scratch += 2 * m.singular_steps;
    SearchTarget t;
    prepare_target(m, target, arm_lengths, m.palm_dir + 3 * s, m.palm_fix[s], m.palm_axis[s],
                   offsets, &t);
    for (int done = 1; done <= m.loops; ++done) {
      double q4[4];
      search<false>(m, t, q, done == 1, m.swivel_table, search_scratch, q4);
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
