// The arm's geometry as the planner's torch code evaluates it (pipeline/core/kinematics.py and
// the pieces of pipeline/planner/adaptation.py that build on it), one row at a time.
//
// Parity with the torch planner is the point, so every formula keeps torch's order of
// operations, including its reductions: `.sum(-1)` over three numbers adds them in order, and
// `.norm(dim=-1)` and `torch.cross` are single ATen kernels that the AVX2 build compiles with FMA
// contraction, so they are written with std::fma exactly where torch's kernels fuse (measured
// bit for bit on torch 2.13, AVX2 capability; a torch running its DEFAULT kernels would not
// fuse). What cannot be matched bit for bit are torch's elementary functions: sin, cos, asin,
// acos, exp and even sqrt go to MKL's VML in this wheel (its sqrt is not correctly rounded:
// 1.2 % of inputs an ulp off), atan2 to SLEEF or libm; each differs from libm by an ulp at most,
// which is the ~1e-16 rad the results differ by (except where the formulas amplify it, see
// tests/controller/test_native_adaptation.py, STRAIGHT_ARM_TOL_RAD).
#pragma once

namespace exo {
namespace kin {

// torch.clamp(x, min=lo) / torch.clamp(x, lo, hi) = minimum(maximum(x, lo), hi): NaN stays NaN
// (std::max / std::min would drop it).
inline double clamp_min(double x, double lo) { return x != x ? x : (x < lo ? lo : x); }
inline double clamp(double x, double lo, double hi) {
  if (x != x) return x;
  const double y = x < lo ? lo : x;
  return y > hi ? hi : y;
}

// `(a * b).sum(-1)` / `x.sum(-1)` over a last axis of 3: ATen adds them in order.
inline double sum3(double a, double b, double c) { return (a + b) + c; }
inline double dot3(const double a[3], const double b[3]) {
  return sum3(a[0] * b[0], a[1] * b[1], a[2] * b[2]);
}
// `x.norm(dim=-1)` over 3: ATen's last-dim 2-norm kernel accumulates x*x with FMA.
double norm3(const double a[3]);
// `torch.cross(a, b, dim=-1)` (one ATen kernel: the first product of each component fused).
void cross3(const double a[3], const double b[3], double out[3]);
// torch.remainder(a, b) for floating point: fmod, moved into b's sign.
double remainder(double a, double b);

// Columns of R_01 .. R_04 (`kinematics._chain_columns`): col[i] is column i, a 3-vector.
struct Rotation {
  double col[3][3];
};
struct Chain {
  Rotation r01, r02, r03, r04;
};
// `_chain_columns(q)` up to R_04 (wPS does not enter it).
void chain_columns(const double q[4], Chain* out);
// `forward_kinematics(q, d3, d5)`: elbow and wrist [m]; q holds at least the 4 NESM joints.
void forward_kinematics(const double q[4], double d3, double d5, double elbow[3],
                        double wrist[3]);

// `reach_shell(d3, d5, (lo, hi))`: the wrist distances [m] eFE in [lo, hi] allows.
void reach_shell(double d3, double d5, double elbow_lo, double elbow_hi, double* r_min,
                 double* r_max);

// `swivel_postures(wrist, gamma, d3, d5)` split into what depends on the wrist target only
// (SwivelCircle, once per target) and what depends on the swivel angle (swivel_posture).
struct SwivelCircle {
  double wrist[3];
  double d3, d5;
  double q4;         // eFE, eq. 20
  bool bent;         // sin(q4) > 1e-6: sIE defined (else 0, a straight arm)
  double centre[3];  // of the elbow circle
  double radius;
  double u[3], v[3];  // its in-plane basis (u elbow-down, v = u x n)
};
void swivel_circle(const double wrist[3], double d3, double d5, SwivelCircle* out);
// sAA, sFE, sIE [rad] at swivel `gamma` (eFE is circle.q4); `trig` receives cos q1, sin q1,
// cos q2, sin q2 as the formula computed them (the hand-orientation score reuses them).
void swivel_posture(const SwivelCircle& circle, double gamma, double q[3], double trig[4]);
// swivel_posture in steps, for a search that bounds a candidate's scores before it computes
// them: the elbow from cos and sin of gamma; q1, q2 from the elbow; then q3 (and `trig`, and
// the forearm's components local_x, local_y in frame 2, of which q3 = atan2(-local_y, local_x)).
void swivel_elbow(const SwivelCircle& circle, double cos_gamma, double sin_gamma,
                  double elbow[3]);
void swivel_shoulder(const SwivelCircle& circle, const double elbow[3], double q12[2]);
double swivel_sie(const SwivelCircle& circle, const double elbow[3], const double q12[2],
                  double trig[4], double local[2]);

// `adaptation._circle_frame(p)`: shoulder-wrist axis n and the circle's basis u, v (it differs
// from SwivelCircle's in its norms and cross product, and so in the last bits).
void circle_frame(const double p[3], double n[3], double u[3], double v[3]);

}  // namespace kin
}  // namespace exo
