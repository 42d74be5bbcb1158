// The torque check's inverse dynamics: see dynamics.h. Sections: arm_dynamics (link parameters),
// structural-zero arithmetic, sin/cos, the recursive Newton-Euler pass, the public entry points.
//
// Why it looks like this: the envelope runs the RNEA at every planned sample (5 joints x ~1,900
// samples) inside a ~100 us plan(). The samples are processed as a structure of arrays, the loop
// over samples innermost and free of branches and calls, so gcc vectorises the whole pass
// (sin/cos included) 2 lanes wide on the x86-64 baseline and 4 wide on x86-64-v3. The chain's
// structural zeros are types, not values (`Zero` below), so the compiler drops every term
// pipeline.core.dynamics skips, with the Python code's operation order for the rest, so the
// torques equal the reference's bit for bit wherever the two sin/cos agree. It must be built with
// -ffp-contract=off: then no FMA is formed, and both clones round identically.
#include "dynamics.h"

#include <cmath>
#include <cstdint>
#include <cstring>
#include <initializer_list>
#include <type_traits>

// The tests define EXO_DYNAMICS_SINGLE_TARGET to compile the hot functions for the -march of
// the build alone, so that both clones' code can be timed and compared on one machine.
#ifdef EXO_DYNAMICS_SINGLE_TARGET
#define EXO_DYNAMICS_CLONES
#else
#define EXO_DYNAMICS_CLONES __attribute__((target_clones("arch=x86-64-v3", "default")))
#endif

// Everything the hot loops call is inlined into each clone: a call left out of line would be
// compiled for the baseline only (and would block vectorisation).
#define EXO_INLINE inline __attribute__((always_inline))

namespace exo {

// ----------------------------------------------------------------------------- arm_dynamics

ArmDynamics arm_dynamics(const DeviceModel& model, double upper_arm_m, double forearm_m) noexcept {
  // pipeline.core.dynamics._bodies and link_components, operation for operation. The Python
  // code skips its float zeros; here they are computed, which changes no value (x + 0 = x,
  // finite x * 0 = 0; at most the sign of a zero result).
  struct Body {
    double m, c[3], diag[3];
  };
  const double d3 = upper_arm_m, d5 = forearm_m;
  const double hand = model.hand_length_ratio * d5;
  const double lengths[5] = {d3, d3, d3, d5, hand};
  const double segment_length[3] = {d3, d5, hand};
  // (sagittal, transverse, longitudinal) radius behind link (x, y, z): the hand's palm normal
  // (its anatomical antero-posterior axis) is wrist-link y.
  static constexpr int kMomentAxes[3][3] = {{0, 1, 2}, {0, 1, 2}, {1, 0, 2}};

  ArmDynamics out{};
  for (int i = 0; i < 5; ++i) {
    Body bodies[2];
    int n_bodies = 0;
    const double* off = model.exo_com_offset[i];
    bodies[n_bodies++] = {model.exo_mass[i],
                          {off[0], off[1], off[2] - model.exo_com_fraction[i] * lengths[i]},
                          {model.exo_inertia_diag[i][0], model.exo_inertia_diag[i][1],
                           model.exo_inertia_diag[i][2]}};
    if (i >= 2) {
      const int seg = i - 2;
      const double len = segment_length[seg];
      Body b{};
      b.m = model.segment_mass_fraction[seg] * model.body_mass_kg;
      b.c[2] = -model.segment_com_fraction[seg] * len;
      for (int a = 0; a < 3; ++a) {
        const double rl = model.segment_gyration[seg][kMomentAxes[seg][a]] * len;
        b.diag[a] = b.m * (rl * rl);
      }
      bodies[n_bodies++] = b;
    }
    double m_link = 0.0, h[3] = {0.0, 0.0, 0.0}, inertia[3][3] = {};
    for (int b = 0; b < n_bodies; ++b) {
      const Body& body = bodies[b];
      m_link += body.m;
      const double cc = body.c[0] * body.c[0] + body.c[1] * body.c[1] + body.c[2] * body.c[2];
      for (int j = 0; j < 3; ++j) {
        h[j] += body.m * body.c[j];
        for (int k = 0; k < 3; ++k) {
          // Parallel-axis theorem: I_O = I_C + m (|c|^2 E - c c^T).
          const double term = body.m * ((j == k ? cc : 0.0) - body.c[j] * body.c[k]);
          inertia[j][k] = (inertia[j][k] + term) + (j == k ? body.diag[j] : 0.0);
        }
      }
    }
    out.mass[i] = m_link;
    for (int j = 0; j < 3; ++j) out.first_moment[i][j] = h[j];
    const double six[6] = {inertia[0][0], inertia[1][1], inertia[2][2],
                           inertia[0][1], inertia[0][2], inertia[1][2]};
    for (int k = 0; k < 6; ++k) out.inertia[i][k] = six[k];
  }
  out.upper_arm = d3;
  out.forearm = d5;
  out.gravity = model.gravity;
  return out;
}

namespace {

// ------------------------------------------------------------------ structural-zero arithmetic
//
// pipeline.core.dynamics keeps the chain's structural zeros as the float 0.0 and skips them
// (_mul, _plus, _minus). Here a structural zero is the empty type Zero: the overloads below
// resolve at compile time, so a skipped term never reaches the generated code, and the terms
// that remain are evaluated in the Python code's order (bit-identical arithmetic).

struct Zero {};

EXO_INLINE Zero mul(Zero, Zero) { return {}; }
EXO_INLINE Zero mul(Zero, double) { return {}; }
EXO_INLINE Zero mul(double, Zero) { return {}; }
EXO_INLINE double mul(double a, double b) { return a * b; }

EXO_INLINE Zero plus(Zero, Zero) { return {}; }
EXO_INLINE double plus(Zero, double b) { return b; }
EXO_INLINE double plus(double a, Zero) { return a; }
EXO_INLINE double plus(double a, double b) { return a + b; }

EXO_INLINE Zero minus(Zero, Zero) { return {}; }
EXO_INLINE double minus(Zero, double b) { return -b; }
EXO_INLINE double minus(double a, Zero) { return a; }
EXO_INLINE double minus(double a, double b) { return a - b; }

EXO_INLINE Zero neg(Zero) { return {}; }
EXO_INLINE double neg(double a) { return -a; }

EXO_INLINE double value(Zero) { return 0.0; }
EXO_INLINE double value(double a) { return a; }

template <class X, class Y, class W>
struct Vec {
  X x;
  Y y;
  W z;
};

template <class X, class Y, class W>
EXO_INLINE Vec<X, Y, W> vec(X x, Y y, W z) {
  return {x, y, z};
}

template <int Axis, class V>
EXO_INLINE auto component(const V& v) {
  if constexpr (Axis == 0) {
    return v.x;
  } else if constexpr (Axis == 1) {
    return v.y;
  } else {
    return v.z;
  }
}

// _on_axis: `value` on principal axis Axis, structural zeros elsewhere.
template <int Axis, class T>
EXO_INLINE auto on_axis(T value) {
  if constexpr (Axis == 0) {
    return vec(value, Zero{}, Zero{});
  } else if constexpr (Axis == 1) {
    return vec(Zero{}, value, Zero{});
  } else {
    return vec(Zero{}, Zero{}, value);
  }
}

template <class A, class B>
EXO_INLINE auto add(const A& a, const B& b) {
  return vec(plus(a.x, b.x), plus(a.y, b.y), plus(a.z, b.z));
}

template <class A, class B, class C>
EXO_INLINE auto add(const A& a, const B& b, const C& c) {
  return vec(plus(plus(a.x, b.x), c.x), plus(plus(a.y, b.y), c.y), plus(plus(a.z, b.z), c.z));
}

template <class K, class V>
EXO_INLINE auto scale(K k, const V& v) {
  return vec(mul(k, v.x), mul(k, v.y), mul(k, v.z));
}

template <class A, class B>
EXO_INLINE auto cross(const A& a, const B& b) {
  return vec(minus(mul(a.y, b.z), mul(a.z, b.y)), minus(mul(a.z, b.x), mul(a.x, b.z)),
             minus(mul(a.x, b.y), mul(a.y, b.x)));
}

// _rotate: R v (Transpose: R^T v) for a rotation about principal axis Axis, cosine c, sine s.
template <int Axis, bool Transpose, class V>
EXO_INLINE auto rotate(double c, double s, const V& v) {
  if constexpr (Transpose) {
    if constexpr (Axis == 0) {
      return vec(v.x, plus(mul(c, v.y), mul(s, v.z)), minus(mul(c, v.z), mul(s, v.y)));
    } else if constexpr (Axis == 1) {
      return vec(minus(mul(c, v.x), mul(s, v.z)), v.y, plus(mul(c, v.z), mul(s, v.x)));
    } else {
      return vec(plus(mul(c, v.x), mul(s, v.y)), minus(mul(c, v.y), mul(s, v.x)), v.z);
    }
  } else {
    if constexpr (Axis == 0) {
      return vec(v.x, minus(mul(c, v.y), mul(s, v.z)), plus(mul(s, v.y), mul(c, v.z)));
    } else if constexpr (Axis == 1) {
      return vec(plus(mul(c, v.x), mul(s, v.z)), v.y, minus(mul(c, v.z), mul(s, v.x)));
    } else {
      return vec(minus(mul(c, v.x), mul(s, v.y)), plus(mul(s, v.x), mul(c, v.y)), v.z);
    }
  }
}

// Where a link's CoM lies, i.e. which of its parameters are zero by construction (the zeros
// link_components keeps as the float 0.0): General: anywhere; Planar: in the link's y-z plane
// (first moment x and products of inertia xy, xz are 0); Lateral: on its y axis (also first
// moment z and product yz); Axial: on its z axis (also first moment y and product yz). The
// human segments are axial; the exoskeleton's CoM offsets decide the rest.
enum class Shape { kGeneral, kPlanar, kLateral, kAxial };

template <bool NonZero>
using Entry = std::conditional_t<NonZero, double, Zero>;

template <Shape S>
struct Link {
  static constexpr bool kX = S == Shape::kGeneral;
  static constexpr bool kY = S != Shape::kAxial;
  static constexpr bool kZ = S != Shape::kLateral;
  double m;
  Vec<Entry<kX>, Entry<kY>, Entry<kZ>> h;
  double ixx, iyy, izz;
  Entry<kX> ixy, ixz;
  Entry<kY && kZ> iyz;
};

template <bool NonZero>
EXO_INLINE void load(Entry<NonZero>& out, double v) {
  if constexpr (NonZero) out = v;
}

template <Shape S>
EXO_INLINE Link<S> link_of(const ArmDynamics& arm, int i) {
  using L = Link<S>;
  L l{};
  l.m = arm.mass[i];
  load<L::kX>(l.h.x, arm.first_moment[i][0]);
  load<L::kY>(l.h.y, arm.first_moment[i][1]);
  load<L::kZ>(l.h.z, arm.first_moment[i][2]);
  l.ixx = arm.inertia[i][0];
  l.iyy = arm.inertia[i][1];
  l.izz = arm.inertia[i][2];
  load<L::kX>(l.ixy, arm.inertia[i][3]);
  load<L::kX>(l.ixz, arm.inertia[i][4]);
  load<L::kY && L::kZ>(l.iyz, arm.inertia[i][5]);
  return l;
}

// Whether link i's parameters have (at least) the zeros of shape S, so that a kernel which
// never reads them gives the general kernel's values.
bool fits(const ArmDynamics& arm, int i, Shape s) {
  const double* h = arm.first_moment[i];
  const double* in = arm.inertia[i];
  const bool planar = h[0] == 0.0 && in[3] == 0.0 && in[4] == 0.0;
  switch (s) {
    case Shape::kGeneral: return true;
    case Shape::kPlanar: return planar;
    case Shape::kLateral: return planar && h[2] == 0.0 && in[5] == 0.0;
    case Shape::kAxial: return planar && h[1] == 0.0 && in[5] == 0.0;
  }
  return false;
}

// Inertia times v, rows summed over k in order (inverse_dynamics_torch's apply).
template <Shape S, class V>
EXO_INLINE auto apply(const Link<S>& l, const V& v) {
  return vec(plus(plus(mul(l.ixx, v.x), mul(l.ixy, v.y)), mul(l.ixz, v.z)),
             plus(plus(mul(l.ixy, v.x), mul(l.iyy, v.y)), mul(l.iyz, v.z)),
             plus(plus(mul(l.ixz, v.x), mul(l.iyz, v.y)), mul(l.izz, v.z)));
}

// -------------------------------------------------------------------------------- sin / cos
//
// Cody-Waite reduction x = k pi/2 + r with fdlibm's three-part pi/2 (pio2_1 and pio2_2 have 33
// significant bits, so k * pio2_1 and k * pio2_2 are exact for |k| < 2^20, and x - k * pio2_1
// is exact), fdlibm's minimax kernels __kernel_sin / __kernel_cos on |r| <= pi/4, and the
// quadrant k mod 4 applied by bit operations. k comes from the bits of x * 2/pi + 1.5 * 2^52
// (round to nearest), never from a float-to-int conversion, which would be undefined for large
// |x| and does not vectorise on x86-64 before AVX-512. Largest errors measured against extended
// precision (10^6 random x per range, and the doubles nearest to k pi/2, |k| <= 640): 0.78 ulp
// for |x| < pi/4, 1.54 ulp for |x| < 1e3, 2.3 ulp for |x| < 8.2e5. Beyond (|k| >= 2^19), inf and
// NaN: the block is redone by glibc's sin/cos. sin(-0) gives +0 (fdlibm branches for that; the
// torques do not depend on the sign of a zero sine).
//
// The constants are fdlibm's (e_rem_pio2.c, k_sin.c, k_cos.c):
//   Copyright (C) 1993 by Sun Microsystems, Inc. All rights reserved.
//   Developed at SunPro, a Sun Microsystems, Inc. business.
//   Permission to use, copy, modify, and distribute this software is freely granted, provided
//   that this notice is preserved.

constexpr double kInvPio2 = 6.36619772367581382433e-01;
constexpr double kPio2_1 = 1.57079632673412561417e+00;
constexpr double kPio2_2 = 6.07710050630396597660e-11;
constexpr double kPio2_2t = 2.02226624879595063154e-21;
constexpr double kRoundMagic = 6755399441055744.0;  // 1.5 * 2^52: ulp 1 over |k| < 2^51

constexpr double kS1 = -1.66666666666666324348e-01;
constexpr double kS2 = 8.33333333332248946124e-03;
constexpr double kS3 = -1.98412698298579493134e-04;
constexpr double kS4 = 2.75573137070700676789e-06;
constexpr double kS5 = -2.50507602534068634195e-08;
constexpr double kS6 = 1.58969099521155010221e-10;
constexpr double kC1 = 4.16666666666666019037e-02;
constexpr double kC2 = -1.38888888888741095749e-03;
constexpr double kC3 = 2.48015872894767294178e-05;
constexpr double kC4 = -2.75573143513906633035e-07;
constexpr double kC5 = 2.08757232129817482790e-09;
constexpr double kC6 = -1.13596475577881948265e-11;

EXO_INLINE std::uint64_t bits_of(double x) {
  std::uint64_t u;
  std::memcpy(&u, &x, sizeof u);
  return u;
}

EXO_INLINE double double_of(std::uint64_t u) {
  double x;
  std::memcpy(&x, &u, sizeof x);
  return x;
}

// The bits of x * 2/pi + kRoundMagic are those of kRoundMagic plus k (while |k| < 2^51), so
// adding kRangeBias gives k + 2^19, which is below 2^20 exactly when |k| is in the fast range
// (-2^19 <= k < 2^19); anything else (huge |x|, inf, NaN) lands far above. Unsigned wrap-around
// is intended.
constexpr std::uint64_t kRangeBias = (std::uint64_t{1} << 19) - 0x4338000000000000u;  // bits
constexpr int kRangeBits = 20;                                                      // of magic

// sin and cos of x, branch-free; correct when the returned range word is below 2^kRangeBits.
EXO_INLINE std::uint64_t sin_cos_fast(double x, double& sin_x, double& cos_x) {
  const double shifted = x * kInvPio2 + kRoundMagic;
  const double k = shifted - kRoundMagic;
  const std::uint64_t quadrant = bits_of(shifted);  // low bits: k mod 4 (two's complement)
  const double r = ((x - k * kPio2_1) - k * kPio2_2) - k * kPio2_2t;

  const double z = r * r;
  const double zz = z * z;
  const double v = z * r;
  const double z4 = zz * zz;
  const double ps = (kS1 + z * kS2) + zz * (kS3 + z * kS4) + z4 * (kS5 + z * kS6);
  const double sin_r = r + v * ps;
  const double rc = z * ((kC1 + z * kC2) + zz * kC3) + z4 * ((kC4 + z * kC5) + zz * kC6);
  const double hz = 0.5 * z;
  const double w1 = 1.0 - hz;
  const double cos_r = w1 + (((1.0 - w1) - hz) + z * rc);  // w1's rounding error restored

  // Quadrant n = k mod 4: sin x = (sin r, cos r, -sin r, -cos r)[n], cos x = (cos r, -sin r,
  // -cos r, sin r)[n].
  // The sign of cos x is that of sin x flipped when n is odd.
  constexpr std::uint64_t kSign = std::uint64_t{1} << 63;
  const std::uint64_t odd = std::uint64_t{0} - (quadrant & 1);
  const std::uint64_t sb = bits_of(sin_r), cb = bits_of(cos_r);
  const std::uint64_t swap = (sb ^ cb) & odd;
  const std::uint64_t sin_sign = (quadrant << 62) & kSign;
  sin_x = double_of((sb ^ swap) ^ sin_sign);
  cos_x = double_of((cb ^ swap) ^ (sin_sign ^ (odd & kSign)));
  return quadrant + kRangeBias;
}

// Out of line: it runs only for |x| beyond the fast range (or inf, NaN), and keeps libm calls
// out of the hot loop. Redoes exactly the entries the fast path got wrong, so each result
// depends on its own x only.
__attribute__((noinline, cold)) void sin_cos_fixup(std::size_t n, const double* x, double* s,
                                                   double* c) {
  for (std::size_t t = 0; t < n; ++t) {
    const std::uint64_t range = bits_of(x[t] * kInvPio2 + kRoundMagic) + kRangeBias;
    if (range >> kRangeBits) {
      s[t] = std::sin(x[t]);
      c[t] = std::cos(x[t]);
    }
  }
}

// sin/cos of x[0..n) into s, c (vectorised; the OR of the range words is below 2^kRangeBits
// exactly when each of them is).
EXO_INLINE void sin_cos_block(std::size_t n, const double* x, double* s, double* c) {
  std::uint64_t range = 0;
  for (std::size_t t = 0; t < n; ++t) range |= sin_cos_fast(x[t], s[t], c[t]);
  if (range >> kRangeBits) sin_cos_fixup(n, x, s, c);
}

// -------------------------------------------------------------------- recursive Newton-Euler

// Samples per block: the block's sin/cos (10 rows, 10 KB) stay in L1 until the RNEA reads them.
constexpr std::size_t kBlock = 128;

template <int Axis, int Sign>
struct Joint {
  static constexpr int axis = Axis;
  static constexpr int sign = Sign;
};
// _AXES: principal axis and sign of each joint.
using J0 = Joint<0, +1>;
using J1 = Joint<1, +1>;
using J2 = Joint<2, -1>;
using J3 = Joint<1, -1>;
using J4 = Joint<2, -1>;

template <class W, class DW, class A, class F, class N>
struct Forward {
  W w;    // angular velocity of the link, link frame
  DW dw;  // its angular acceleration
  A acc;  // linear acceleration of its origin (gravity included)
  F f;    // Newton-Euler force of the link alone, about its origin
  N n;    // and moment
};

template <class W, class DW, class A, class F, class N>
EXO_INLINE Forward<W, DW, A, F, N> forward_of(W w, DW dw, A acc, F f, N n) {
  return {w, dw, acc, f, n};
}

// One step of inverse_dynamics_torch's forward loop: the parent's motion (w, dw, acc) carried
// through joint J (origin p in the parent frame, cosine c, sine s of the joint angle) to link l.
template <class J, Shape S, class W, class DW, class A, class P>
EXO_INLINE auto forward(const W& w, const DW& dw, const A& acc, const P& p, double c, double s,
                        double qd, double qdd, const Link<S>& l) {
  constexpr int ax = J::axis;
  const double ss = J::sign > 0 ? s : -s;
  const auto acc_parent = add(acc, cross(dw, p), cross(w, cross(w, p)));
  const auto w_in = rotate<ax, true>(c, ss, w);
  const auto joint_w = on_axis<ax>(J::sign > 0 ? qd : -qd);
  const auto w_new = add(w_in, joint_w);
  const auto joint_dw = on_axis<ax>(J::sign > 0 ? qdd : -qdd);
  const auto dw_new = add(rotate<ax, true>(c, ss, dw), joint_dw, cross(w_in, joint_w));
  const auto acc_new = rotate<ax, true>(c, ss, acc_parent);
  // Newton-Euler about the link origin with first moment h = m c.
  const auto f = add(scale(l.m, acc_new), cross(dw_new, l.h), cross(w_new, cross(w_new, l.h)));
  const auto n = add(apply(l, dw_new), cross(w_new, apply(l, w_new)), cross(l.h, acc_new));
  return forward_of(w_new, dw_new, acc_new, f, n);
}

template <class F, class N>
struct Wrench {
  // What the parent exerts through the joint on the link and everything beyond it, in the
  // parent's frame: force f, and moment n about the parent's origin.
  F f;
  N n;
};

template <class F, class N>
EXO_INLINE Wrench<F, N> wrench_of(F f, N n) {
  return {f, n};
}

// One step of inverse_dynamics_torch's backward loop: link l's own force and moment plus its
// child's, joint J's torque out, the sum carried into the parent frame (joint origin p).
template <class J, class F, class N, class C, class P>
EXO_INLINE auto backward(const F& f_link, const N& n_link, const C& child, const P& p, double c,
                         double s, double& tau) {
  const double ss = J::sign > 0 ? s : -s;
  const auto f = add(f_link, child.f);
  const auto n = add(n_link, child.n);
  const auto n_axis = component<J::axis>(n);
  tau = value(J::sign > 0 ? n_axis : neg(n_axis));
  const auto f_parent = rotate<J::axis, false>(c, ss, f);
  const auto n_parent = add(rotate<J::axis, false>(c, ss, n), cross(p, f_parent));
  return wrench_of(f_parent, n_parent);
}

// The whole RNEA for samples [0, m) of a block: cos/sin rows cs/sn, velocities, accelerations
// and torques of joint j at qd, qdd, tau + j * stride. __restrict: tau overlaps no input, which
// leaves gcc only the tau rows against each other to check at run time (10 pairs, its limit).
template <Shape S0, Shape S1, Shape S2, Shape S3, Shape S4>
EXO_INLINE void rnea_block(const ArmDynamics& arm, std::size_t m, const double (*cs)[kBlock],
                           const double (*sn)[kBlock], const double* __restrict qd,
                           const double* __restrict qdd, std::size_t stride,
                           double* __restrict tau) {
  const Link<S0> l0 = link_of<S0>(arm, 0);
  const Link<S1> l1 = link_of<S1>(arm, 1);
  const Link<S2> l2 = link_of<S2>(arm, 2);
  const Link<S3> l3 = link_of<S3>(arm, 3);
  const Link<S4> l4 = link_of<S4>(arm, 4);
  const double g = arm.gravity;
  const auto p012 = vec(Zero{}, Zero{}, Zero{});
  const auto p3 = vec(Zero{}, Zero{}, -arm.upper_arm);
  const auto p4 = vec(Zero{}, Zero{}, -arm.forearm);
  const double *qd0 = qd, *qd1 = qd + stride, *qd2 = qd + 2 * stride, *qd3 = qd + 3 * stride,
               *qd4 = qd + 4 * stride;
  const double *qdd0 = qdd, *qdd1 = qdd + stride, *qdd2 = qdd + 2 * stride,
               *qdd3 = qdd + 3 * stride, *qdd4 = qdd + 4 * stride;
  double *tau0 = tau, *tau1 = tau + stride, *tau2 = tau + 2 * stride, *tau3 = tau + 3 * stride,
         *tau4 = tau + 4 * stride;
  for (std::size_t t = 0; t < m; ++t) {
    const auto zero3 = vec(Zero{}, Zero{}, Zero{});
    const auto base_acc = vec(Zero{}, Zero{}, g);
    const auto s0 = forward<J0>(zero3, zero3, base_acc, p012, cs[0][t], sn[0][t], qd0[t],
                                qdd0[t], l0);
    const auto s1 = forward<J1>(s0.w, s0.dw, s0.acc, p012, cs[1][t], sn[1][t], qd1[t],
                                qdd1[t], l1);
    const auto s2 = forward<J2>(s1.w, s1.dw, s1.acc, p012, cs[2][t], sn[2][t], qd2[t],
                                qdd2[t], l2);
    const auto s3 = forward<J3>(s2.w, s2.dw, s2.acc, p3, cs[3][t], sn[3][t], qd3[t], qdd3[t],
                                l3);
    const auto s4 = forward<J4>(s3.w, s3.dw, s3.acc, p4, cs[4][t], sn[4][t], qd4[t], qdd4[t],
                                l4);
    const auto b4 = backward<J4>(s4.f, s4.n, wrench_of(zero3, zero3), p4, cs[4][t], sn[4][t],
                                 tau4[t]);
    const auto b3 = backward<J3>(s3.f, s3.n, b4, p3, cs[3][t], sn[3][t], tau3[t]);
    const auto b2 = backward<J2>(s2.f, s2.n, b3, p012, cs[2][t], sn[2][t], tau2[t]);
    const auto b1 = backward<J1>(s1.f, s1.n, b2, p012, cs[1][t], sn[1][t], tau1[t]);
    backward<J0>(s0.f, s0.n, b1, p012, cs[0][t], sn[0][t], tau0[t]);  // its wrench: unused
  }
}

// The link shapes of each kernel (index: ZeroPattern).
constexpr Shape kShapes[3][5] = {
    {Shape::kLateral, Shape::kPlanar, Shape::kPlanar, Shape::kAxial, Shape::kAxial},
    {Shape::kPlanar, Shape::kPlanar, Shape::kPlanar, Shape::kPlanar, Shape::kPlanar},
    {Shape::kGeneral, Shape::kGeneral, Shape::kGeneral, Shape::kGeneral, Shape::kGeneral},
};

template <int P>
EXO_INLINE void rnea_pattern(const ArmDynamics& arm, std::size_t m, const double (*cs)[kBlock],
                             const double (*sn)[kBlock], const double* qd, const double* qdd,
                             std::size_t stride, double* tau) {
  rnea_block<kShapes[P][0], kShapes[P][1], kShapes[P][2], kShapes[P][3], kShapes[P][4]>(
      arm, m, cs, sn, qd, qdd, stride, tau);
}

}  // namespace

// ---------------------------------------------------------------------------- entry points

ZeroPattern zero_pattern(const ArmDynamics& arm) noexcept {
  for (const ZeroPattern p : {ZeroPattern::kNesm, ZeroPattern::kPlanar}) {
    bool all = true;
    for (int i = 0; i < 5; ++i) all = all && fits(arm, i, kShapes[static_cast<int>(p)][i]);
    if (all) return p;
  }
  return ZeroPattern::kGeneral;
}

const char* zero_pattern_name(ZeroPattern p) noexcept {
  switch (p) {
    case ZeroPattern::kNesm: return "nesm";
    case ZeroPattern::kPlanar: return "planar";
    case ZeroPattern::kGeneral: return "general";
  }
  return "unknown";
}

EXO_DYNAMICS_CLONES
void inverse_dynamics(const ArmDynamics& arm, std::size_t n, std::size_t stride, const double* q,
                      const double* qd, const double* qdd, double* tau) noexcept {
  alignas(64) double cs[5][kBlock], sn[5][kBlock];
  const ZeroPattern pattern = zero_pattern(arm);
  for (std::size_t t0 = 0; t0 < n; t0 += kBlock) {
    const std::size_t m = n - t0 < kBlock ? n - t0 : kBlock;
    for (int j = 0; j < 5; ++j) sin_cos_block(m, q + j * stride + t0, sn[j], cs[j]);
    const double* qd_block = qd + t0;
    const double* qdd_block = qdd + t0;
    double* tau_block = tau + t0;
    switch (pattern) {
      case ZeroPattern::kNesm:
        rnea_pattern<0>(arm, m, cs, sn, qd_block, qdd_block, stride, tau_block);
        break;
      case ZeroPattern::kPlanar:
        rnea_pattern<1>(arm, m, cs, sn, qd_block, qdd_block, stride, tau_block);
        break;
      case ZeroPattern::kGeneral:
        rnea_pattern<2>(arm, m, cs, sn, qd_block, qdd_block, stride, tau_block);
        break;
    }
  }
}

EXO_DYNAMICS_CLONES
void sin_cos(std::size_t n, const double* x, double* sin_out, double* cos_out) noexcept {
  for (std::size_t t0 = 0; t0 < n; t0 += kBlock) {
    const std::size_t m = n - t0 < kBlock ? n - t0 : kBlock;
    alignas(64) double s[kBlock], c[kBlock];
    sin_cos_block(m, x + t0, s, c);
    std::memcpy(sin_out + t0, s, m * sizeof(double));
    std::memcpy(cos_out + t0, c, m * sizeof(double));
  }
}

const char* dynamics_target() noexcept {
#ifdef EXO_DYNAMICS_SINGLE_TARGET
#ifdef __AVX2__
  return "x86-64-v3 (single target)";
#else
  return "default (single target)";
#endif
#else
  // The predicate of gcc's ifunc resolver for the clones.
  __builtin_cpu_init();
  return __builtin_cpu_supports("x86-64-v3") ? "x86-64-v3" : "default";
#endif
}

}  // namespace exo
