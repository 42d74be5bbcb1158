// See kinematics.h. Each function names the Python it mirrors; the operations are in the order
// torch evaluates them (products by the constant 0 and 1 of the torch code included: they are
// exact, and keeping them keeps the signs of zeros and the NaN behaviour the same).

#include "kinematics.h"

#include <cmath>

namespace exo {
namespace kin {

namespace {

constexpr double kPi = 3.141592653589793;  // math.pi
// kinematics._STRAIGHT_ARM_RAD
constexpr double kStraightArmRad = 1e-6;

// `_post_multiply(cols, axis, angle)`: the columns of R @ R_axis(angle).
void post_y(const Rotation& r, double angle, Rotation* out) {
  const double c = std::cos(angle), s = std::sin(angle);
  const double* x = r.col[0];
  const double* y = r.col[1];
  const double* z = r.col[2];
  for (int k = 0; k < 3; ++k) {
    out->col[0][k] = c * x[k] - s * z[k];
    out->col[1][k] = y[k];
    out->col[2][k] = s * x[k] + c * z[k];
  }
}

void post_z(const Rotation& r, double angle, Rotation* out) {
  const double c = std::cos(angle), s = std::sin(angle);
  const double* x = r.col[0];
  const double* y = r.col[1];
  const double* z = r.col[2];
  for (int k = 0; k < 3; ++k) {
    out->col[0][k] = c * x[k] + s * y[k];
    out->col[1][k] = c * y[k] - s * x[k];
    out->col[2][k] = z[k];
  }
}

}  // namespace

double norm3(const double a[3]) {
  return std::sqrt(std::fma(a[2], a[2], std::fma(a[1], a[1], a[0] * a[0])));
}

void cross3(const double a[3], const double b[3], double out[3]) {
  out[0] = std::fma(a[1], b[2], -(a[2] * b[1]));
  out[1] = std::fma(a[2], b[0], -(a[0] * b[2]));
  out[2] = std::fma(a[0], b[1], -(a[1] * b[0]));
}

double remainder(double a, double b) {
  double mod = std::fmod(a, b);
  if (mod != 0 && ((b < 0) != (mod < 0))) mod += b;
  return mod;
}

void chain_columns(const double q[4], Chain* out) {
  const double zero = 0.0, one = 1.0;
  const double c1 = std::cos(q[0]), s1 = std::sin(q[0]);
  Rotation& r01 = out->r01;
  r01.col[0][0] = one;
  r01.col[0][1] = zero;
  r01.col[0][2] = zero;
  r01.col[1][0] = zero;
  r01.col[1][1] = c1;
  r01.col[1][2] = s1;
  r01.col[2][0] = zero;
  r01.col[2][1] = -s1;
  r01.col[2][2] = c1;
  post_y(out->r01, q[1], &out->r02);
  post_z(out->r02, -q[2], &out->r03);
  post_y(out->r03, -q[3], &out->r04);
}

void forward_kinematics(const double q[4], double d3, double d5, double elbow[3],
                        double wrist[3]) {
  Chain ch;
  chain_columns(q, &ch);
  for (int k = 0; k < 3; ++k) {
    elbow[k] = -ch.r02.col[2][k] * d3;
    wrist[k] = elbow[k] - ch.r04.col[2][k] * d5;
  }
}

void reach_shell(double d3, double d5, double elbow_lo, double elbow_hi, double* r_min,
                 double* r_max) {
  const double lo = clamp(elbow_lo + 0.0 * d3, 0.0, kPi);
  const double hi = clamp(elbow_hi + 0.0 * d3, 0.0, kPi);
  auto radius = [&](double q4) {
    return std::sqrt(clamp_min(d3 * d3 + d5 * d5 + 2 * d3 * d5 * std::cos(q4), 0.0));
  };
  *r_min = radius(hi);
  *r_max = radius(lo);
}

void swivel_circle(const double wrist[3], double d3_in, double d5_in, SwivelCircle* c) {
  for (int k = 0; k < 3; ++k) c->wrist[k] = wrist[k];
  const double d3 = d3_in + 0.0 * wrist[0];
  const double d5 = d5_in + 0.0 * wrist[0];
  c->d3 = d3;
  c->d5 = d5;
  const double dist = std::sqrt(dot3(wrist, wrist));
  const double safe = clamp_min(dist, 1e-9);
  double n[3];
  for (int k = 0; k < 3; ++k) n[k] = wrist[k] / safe;
  const double cos_inner = clamp((d3 * d3 + d5 * d5 - dist * dist) / (2 * d3 * d5), -1.0, 1.0);
  c->q4 = kPi - std::acos(cos_inner);  // eq. 20
  const double cos_a = clamp((d3 * d3 + dist * dist - d5 * d5) / (2 * d3 * safe), -1.0, 1.0);
  for (int k = 0; k < 3; ++k) c->centre[k] = (d3 * cos_a) * n[k];
  c->radius = d3 * std::sqrt(clamp_min(1 - cos_a * cos_a, 0.0));
  const double zero = 0.0 * n[0];
  const double down[3] = {zero, zero, zero - 1.0};
  const double fwd[3] = {zero + 1.0, zero, zero};
  double u_down[3], u_fwd[3];
  for (int k = 0; k < 3; ++k) {
    u_down[k] = down[k] + n[2] * n[k];
    u_fwd[k] = fwd[k] - n[0] * n[k];
  }
  const double norm_down = std::sqrt(dot3(u_down, u_down));
  const double norm_fwd = std::sqrt(dot3(u_fwd, u_fwd));
  double* u = c->u;
  for (int k = 0; k < 3; ++k) {
    u[k] = norm_down > 1e-9 ? u_down[k] / clamp_min(norm_down, 1e-12)
                            : u_fwd[k] / clamp_min(norm_fwd, 1e-12);
  }
  // Written out in the torch code (not torch.cross), so three plain products and differences.
  c->v[0] = u[1] * n[2] - u[2] * n[1];
  c->v[1] = u[2] * n[0] - u[0] * n[2];
  c->v[2] = u[0] * n[1] - u[1] * n[0];
  c->bent = std::sin(c->q4) > kStraightArmRad;
}

void swivel_elbow(const SwivelCircle& c, double cg, double sg, double elbow[3]) {
  for (int k = 0; k < 3; ++k) elbow[k] = c.centre[k] + c.radius * (cg * c.u[k] + sg * c.v[k]);
}

void swivel_shoulder(const SwivelCircle& c, const double elbow[3], double q12[2]) {
  double e[3];
  for (int k = 0; k < 3; ++k) e[k] = elbow[k] / c.d3;
  q12[1] = -std::asin(clamp(e[0], -1.0, 1.0));
  q12[0] = std::atan2(e[1], -e[2]);
}

double swivel_sie(const SwivelCircle& c, const double elbow[3], const double q12[2],
                  double trig[4], double local[2]) {
  const double q1 = q12[0], q2 = q12[1];
  double f[3];
  for (int k = 0; k < 3; ++k) f[k] = (c.wrist[k] - elbow[k]) / c.d5;
  const double c1 = std::cos(q1), s1 = std::sin(q1), c2 = std::cos(q2), s2 = std::sin(q2);
  const double local_x = c2 * f[0] + s1 * s2 * f[1] - c1 * s2 * f[2];
  const double local_y = c1 * f[1] + s1 * f[2];
  trig[0] = c1;
  trig[1] = s1;
  trig[2] = c2;
  trig[3] = s2;
  local[0] = local_x;
  local[1] = local_y;
  return c.bent ? std::atan2(-local_y, local_x) : 0.0 * q1;
}

void swivel_posture(const SwivelCircle& c, double gamma, double q[3], double trig[4]) {
  double elbow[3], local[2];
  swivel_elbow(c, std::cos(gamma), std::sin(gamma), elbow);
  swivel_shoulder(c, elbow, q);
  q[2] = swivel_sie(c, elbow, q, trig, local);
}

void circle_frame(const double p[3], double n[3], double u[3], double v[3]) {
  const double norm_p = clamp_min(norm3(p), 1e-9);
  for (int k = 0; k < 3; ++k) n[k] = p[k] / norm_p;
  const double zero = 0.0;  // torch.zeros_like here, not 0 * n as in swivel_postures
  const double down[3] = {zero, zero, zero - 1.0};
  const double fwd[3] = {zero + 1.0, zero, zero};
  double u_down[3], u_fwd[3];
  for (int k = 0; k < 3; ++k) {
    u_down[k] = down[k] + n[2] * n[k];
    u_fwd[k] = fwd[k] - n[0] * n[k];
  }
  const double norm_down = norm3(u_down);
  const double norm_fwd = norm3(u_fwd);
  for (int k = 0; k < 3; ++k) {
    u[k] = norm_down > 1e-9 ? u_down[k] / clamp_min(norm_down, 1e-12)
                            : u_fwd[k] / clamp_min(norm_fwd, 1e-12);
  }
  cross3(u, n, v);
}

}  // namespace kin
}  // namespace exo
