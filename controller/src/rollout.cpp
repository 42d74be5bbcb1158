#include "rollout.h"

#include <algorithm>
#include <cmath>
#include <map>
#include <tuple>

#include "description.h"

namespace exo {
namespace {

// A kernel whose normalised activation stays below this over a whole sample step is left out of
// that step: its contribution is below 1e-18 of the largest input, far under the rounding of
// the float64 sums (the parity test measures what leaving them out costs: ~1e-15 rad).
constexpr double kActiveFloor = 1e-18;

struct Rk4 {
  double ab, a, h;
  // One RK4 step of (p, v) with inputs u0, um, u1 at the step's start, middle and end, in the
  // order of operations of pipeline.core.dmp.linear_rollout_maps (so the base columns, which
  // are integrated here column by column as there, come out bit for bit the same).
  void step(double* p, double* v, double u0, double um, double u1) const {
    const double k1p = *v, k1v = -ab * *p - a * *v + u0;
    const double p2 = *p + 0.5 * h * k1p, v2 = *v + 0.5 * h * k1v;
    const double k2p = v2, k2v = -ab * p2 - a * v2 + um;
    const double p3 = *p + 0.5 * h * k2p, v3 = *v + 0.5 * h * k2v;
    const double k3p = v3, k3v = -ab * p3 - a * v3 + um;
    const double p4 = *p + h * k3p, v4 = *v + h * k3v;
    const double k4p = v4, k4v = -ab * p4 - a * v4 + u1;
    *p = *p + h / 6 * (k1p + 2 * k2p + 2 * k3p + k4p);
    *v = *v + h / 6 * (k1v + 2 * k2v + 2 * k3v + k4v);
  }
};

// Normalised kernels phi_i(x) = psi_i / sum psi * x of one joint (n of them) into `out`.
void kernels(const double* centres, const double* widths, int n, double x, double* out) {
  double sum = 0.0;
  for (int i = 0; i < n; ++i) {
    const double z = (x - centres[i]) / widths[i];
    out[i] = std::exp(-0.5 * (z * z));
    sum += out[i];
  }
  const double norm = std::max(sum, 1e-300);
  for (int i = 0; i < n; ++i) out[i] = out[i] / norm * x;
}

}  // namespace

RolloutTables build_rollout_tables(const Description& d) {
  RolloutTables t;
  const std::int64_t S = d.dims.at("S"), N = d.dims.at("N");
  t.n_subtasks = S;
  t.joints.resize(std::size_t(S * 5));
  const int sub = d.substeps;
  std::map<std::tuple<double, double, double, double, std::int64_t>, std::size_t> shared;
  std::vector<double> phi_at[5];
  for (auto& v : phi_at) v.resize(std::size_t(N));
  for (std::int64_t s = 0; s < S; ++s) {
    const double tau = d.f("tau")[s];
    const std::int64_t nv = d.i("n_valid")[s];
    const double ds = 1.0 / (tau * d.rate_hz);  // s[1] - s[0] as the pipeline's grid has it
    for (int j = 0; j < 5; ++j) {
      JointRollout& r = t.joints[std::size_t(s * 5 + j)];
      const double* c = d.f("dmp_constants") + (s * 5 + j) * 3;
      const double aq = c[0], bq = c[1], ax = c[2], ab = aq * bq;
      const Rk4 rk{ab, aq, ds / sub};
      const double h = rk.h;
      const int n = int(d.i("basis_n_kernels")[s * 5 + j]);
      const double* cen = d.f("basis_centres") + (s * 5 + j) * N;
      const double* wid = d.f("basis_widths") + (s * 5 + j) * N;
      r.n_valid = nv;
      r.n_kernels = n;
      const bool zsa = d.zero_start_acceleration;
      const double fend = d.forcing_end;
      // The base columns' inputs at normalised time si: (q0, g, q'0) as the pipeline has them.
      auto base_inputs = [&](double si, double* u, bool with_zsa) {
        if (si > fend) {
          u[0] = 0.0; u[1] = ab; u[2] = 0.0;
        } else if (!with_zsa) {
          u[0] = 0.0; u[1] = ab; u[2] = 0.0;
        } else {
          const double fade = std::exp(-0.5 * aq * si);
          u[0] = ab * fade; u[1] = ab * (1.0 - fade); u[2] = aq * fade;
        }
      };
      // Base responses: shared by joints with the same constants (the same tables).
      const auto key = std::make_tuple(aq, bq, ax, tau, nv);
      auto found = shared.find(key);
      if (found == shared.end()) {
        std::vector<double> base(std::size_t(12 * nv));
        for (int half = 0; half < 2; ++half) {  // the zero-start base, then eq. 1's
          const bool with_zsa = zsa && half == 0;
          double* rows = base.data() + half * 6 * nv;
          double p[3] = {1.0, 0.0, 0.0}, v[3] = {0.0, 0.0, 1.0};
          for (int col = 0; col < 3; ++col) {
            rows[col * nv] = p[col];
            rows[(3 + col) * nv] = v[col];
          }
          for (std::int64_t k = 1; k < nv; ++k) {
            const double sk = double(k - 1) / (tau * d.rate_hz);  // s[k-1] as the grid has it
            for (int step = 0; step < sub; ++step) {
              const double s0 = sk + step * h;
              double u0[3], um[3], u1[3];
              base_inputs(s0, u0, with_zsa);
              base_inputs(s0 + 0.5 * h, um, with_zsa);
              base_inputs(s0 + h, u1, with_zsa);
              for (int col = 0; col < 3; ++col) {
                rk.step(&p[col], &v[col], u0[col], um[col], u1[col]);
              }
            }
            for (int col = 0; col < 3; ++col) {
              rows[col * nv + k] = p[col];
              rows[(3 + col) * nv + k] = v[col];
            }
          }
        }
        t.base_storage.push_back(std::move(base));
        found = shared.emplace(key, t.base_storage.size() - 1).first;
      }
      (void)found;
      // Phi: one sample step of the unforced system.
      double p0 = 1.0, v0 = 0.0, p1 = 0.0, v1 = 1.0;
      for (int step = 0; step < sub; ++step) {
        rk.step(&p0, &v0, 0.0, 0.0, 0.0);
        rk.step(&p1, &v1, 0.0, 0.0, 0.0);
      }
      r.phi[0] = p0; r.phi[1] = p1; r.phi[2] = v0; r.phi[3] = v1;
      // Forcing gains per step: each kernel's response over the step from rest.
      r.phi_start.assign(std::size_t(n), 0.0);
      kernels(cen, wid, n, 1.0, r.phi_start.data());
      r.fade.assign(std::size_t(2 * nv), 0.0);
      const int points = 2 * sub + 1;
      std::vector<double> at(std::size_t(points) * std::size_t(n));
      std::vector<double> fade_at(static_cast<std::size_t>(points), 0.0);
      // Every kernel's gain at every step (zero where it is inactive), then packed per kernel
      // over the steps where it is active: kernel i's gains are one contiguous run.
      std::vector<double> gq(std::size_t(nv) * std::size_t(n), 0.0), gv(gq.size(), 0.0);
      std::vector<std::int64_t> k_first(std::size_t(n), nv), k_last(std::size_t(n), -1);
      for (std::int64_t k = 1; k < nv; ++k) {
        const double sk = double(k - 1) / (tau * d.rate_hz);
        // The 2 sub + 1 input times of the step, as the pipeline computes them.
        double times[129];
        for (int step = 0; step < sub; ++step) {
          const double s0 = sk + step * h;
          times[2 * step] = s0;
          times[2 * step + 1] = s0 + 0.5 * h;
          times[2 * step + 2] = s0 + h;
        }
        for (int m = 0; m < points; ++m) {
          double* u = &at[std::size_t(m) * std::size_t(n)];
          if (times[m] > fend) {
            std::fill(u, u + n, 0.0);
            fade_at[std::size_t(m)] = 0.0;
            continue;
          }
          kernels(cen, wid, n, std::exp(-ax * times[m]), u);
          fade_at[std::size_t(m)] = zsa ? std::exp(-0.5 * aq * times[m]) : 0.0;
        }
        auto respond = [&](auto input_at) {  // one step from rest under input_at(point)
          double p = 0.0, v = 0.0;
          for (int step = 0; step < sub; ++step) {
            rk.step(&p, &v, input_at(2 * step), input_at(2 * step + 1), input_at(2 * step + 2));
          }
          return std::make_pair(p, v);
        };
        const auto fg = respond([&](int m) { return fade_at[std::size_t(m)]; });
        r.fade[std::size_t(2 * k)] = fg.first;
        r.fade[std::size_t(2 * k + 1)] = fg.second;
        for (int i = 0; i < n; ++i) {
          bool active = false;
          for (int m = 0; m < points; ++m) {
            active |= std::fabs(at[std::size_t(m) * std::size_t(n) + i]) > kActiveFloor;
          }
          if (!active) continue;
          const auto g = respond([&](int m) { return at[std::size_t(m) * std::size_t(n) + i]; });
          gq[std::size_t(k) * std::size_t(n) + i] = g.first;
          gv[std::size_t(k) * std::size_t(n) + i] = g.second;
          k_first[std::size_t(i)] = std::min(k_first[std::size_t(i)], k);
          k_last[std::size_t(i)] = std::max(k_last[std::size_t(i)], k);
        }
      }
      r.kernel_first.assign(std::size_t(n), 0);
      r.kernel_count.assign(std::size_t(n), 0);
      r.kernel_offset.assign(std::size_t(n), 0);
      double active_steps = 0;
      for (int i = 0; i < n; ++i) {
        r.kernel_offset[std::size_t(i)] = std::int64_t(r.gain_q.size());
        if (k_last[std::size_t(i)] < 0) continue;
        r.kernel_first[std::size_t(i)] = k_first[std::size_t(i)];
        r.kernel_count[std::size_t(i)] = k_last[std::size_t(i)] - k_first[std::size_t(i)] + 1;
        active_steps += double(r.kernel_count[std::size_t(i)]);
        for (std::int64_t k = k_first[std::size_t(i)]; k <= k_last[std::size_t(i)]; ++k) {
          r.gain_q.push_back(gq[std::size_t(k) * std::size_t(n) + i]);
          r.gain_v.push_back(gv[std::size_t(k) * std::size_t(n) + i]);
        }
      }
      t.max_active_kernels = std::max(t.max_active_kernels, active_steps / double(nv - 1));
    }
  }
  // Pointers last: base_storage no longer grows.
  for (std::int64_t s = 0; s < S; ++s) {
    for (int j = 0; j < 5; ++j) {
      JointRollout& r = t.joints[std::size_t(s * 5 + j)];
      const double* c = d.f("dmp_constants") + (s * 5 + j) * 3;
      const auto key = std::make_tuple(c[0], c[1], c[2], d.f("tau")[s], r.n_valid);
      r.base = t.base_storage[shared.at(key)].data();
      for (int row = 0; row < 3; ++row) {  // eq. 1's position rows A, B, E
        const double* x = r.base + (6 + row) * r.n_valid;
        for (std::int64_t k = 0; k < r.n_valid; ++k) {
          r.eq1_abs_max[row] = std::max(r.eq1_abs_max[row], std::fabs(x[k]));
        }
      }
    }
  }
  return t;
}

#if defined(__x86_64__) && !defined(__SANITIZE_ADDRESS__)
__attribute__((target_clones("arch=x86-64-v3", "default")))
#endif
void base_response(const JointRollout& t, Base which, double q0, double goal, double v0,
                   double* __restrict out_q, double* __restrict out_v) {
  const std::int64_t nv = t.n_valid;
  const double* A = t.base + (which == Base::kEq1 ? 6 * nv : 0);
  const double* B = A + nv;
  const double* E = B + nv;
  const double* dA = E + nv;
  const double* dB = dA + nv;
  const double* dE = dB + nv;
  for (std::int64_t k = 0; k < nv; ++k) {
    out_q[k] = q0 * A[k] + goal * B[k] + v0 * E[k];
    out_v[k] = q0 * dA[k] + goal * dB[k] + v0 * dE[k];
  }
}

#if defined(__x86_64__) && !defined(__SANITIZE_ADDRESS__)
__attribute__((target_clones("arch=x86-64-v3", "default")))
#endif
void rollout_joint(const JointRollout& t, double q0, double goal, double v0,
                   const double* __restrict kw, double* __restrict base_q,
                   double* __restrict base_v, double* __restrict force_q,
                   double* __restrict force_v) {
  const std::int64_t nv = t.n_valid;
  base_response(t, Base::kZeroStart, q0, goal, v0, base_q, base_v);
  double f1 = 0.0;
  for (int i = 0; i < t.n_kernels; ++i) f1 += t.phi_start[std::size_t(i)] * kw[i];
  // The per-step increments (independent of each other): the zero-start term, then each
  // kernel over the steps where it is active, a contiguous multiply-add the compiler vectorises.
  force_q[0] = 0.0;
  force_v[0] = 0.0;
  for (std::int64_t k = 1; k < nv; ++k) {
    force_q[k] = -f1 * t.fade[std::size_t(2 * k)];
    force_v[k] = -f1 * t.fade[std::size_t(2 * k + 1)];
  }
  for (int i = 0; i < t.n_kernels; ++i) {
    const double w = kw[i];
    const std::int64_t first = t.kernel_first[std::size_t(i)];
    const std::int64_t count = t.kernel_count[std::size_t(i)];
    const double* g_q = t.gain_q.data() + t.kernel_offset[std::size_t(i)];
    const double* g_v = t.gain_v.data() + t.kernel_offset[std::size_t(i)];
    double* out_q = force_q + first;
    double* out_v = force_v + first;
    for (std::int64_t k = 0; k < count; ++k) {
      out_q[k] += w * g_q[k];
      out_v[k] += w * g_v[k];
    }
  }
}

void integrate_forcing(const JointRollout* const joints[5], std::int64_t n_valid,
                       std::int64_t stride, double* force_q, double* force_v) {
  double p00[5], p01[5], p10[5], p11[5], yq[5] = {0, 0, 0, 0, 0}, yv[5] = {0, 0, 0, 0, 0};
  for (int j = 0; j < 5; ++j) {
    p00[j] = joints[j]->phi[0];
    p01[j] = joints[j]->phi[1];
    p10[j] = joints[j]->phi[2];
    p11[j] = joints[j]->phi[3];
  }
  for (std::int64_t k = 1; k < n_valid; ++k) {
    for (int j = 0; j < 5; ++j) {
      double* fq = force_q + j * stride + k;
      double* fv = force_v + j * stride + k;
      const double nq = p00[j] * yq[j] + p01[j] * yv[j] + *fq;
      const double nv = p10[j] * yq[j] + p11[j] * yv[j] + *fv;
      yq[j] = nq;
      yv[j] = nv;
      *fq = nq;
      *fv = nv;
    }
  }
}

}  // namespace exo
