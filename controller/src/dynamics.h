// The torque check's inverse dynamics: the port of pipeline.core.dynamics (link_components and
// inverse_dynamics_torch) that the runtime's safety envelope runs at every planned sample.
//
// Same model and the same float64 formulas, in the same order, as the Python reference: five
// revolute joints sAA, sFE, sIE, eFE, wPS (axes +x, +y, -z, -y, -z of the parent frame), joint
// origins 0, 0, 0, (0, 0, -d3), (0, 0, -d5), de Leva human segments on upper_arm_link,
// forearm_link and wrist_link plus one exoskeleton body per link, gravity entering as the base's
// upward acceleration (0, 0, +g) (the base frame's z is up). The torques differ from the
// reference only through the rounding of sin/cos (the reference uses torch's): by ~1e-14 Nm,
// and not at all in the samples whose sines and cosines round alike.
//
// Units: metres, kilograms, seconds, radians; torques in Nm. Joint order everywhere: sAA, sFE,
// sIE, eFE, wPS (pipeline.core.kinematics.JOINTS); link order the same (the moving link of each
// joint, pipeline.core.dynamics.LINKS).
#pragma once

#include <cstddef>

namespace exo {

// The device model as the planner description stores it: the tables of
// pipeline.core.dynamics.ExoInertia and ArmInertia, the body mass and gravity
// (pipeline.core.dynamics.device_model_arrays gives these arrays, keyed by the member names).
struct DeviceModel {
  double exo_mass[5];             // ExoInertia.mass [kg], per link
  double exo_com_offset[5][3];    // ExoInertia.com_offset [m], link frame (x, y, z)
  double exo_com_fraction[5];     // ExoInertia.com_fraction: CoM moves -com_fraction * L along z
  double exo_inertia_diag[5][3];  // ExoInertia.inertia_diag [kg m^2], at the CoM, link axes
  // de Leva rows (upper arm, forearm, hand): all dimensionless fractions.
  double segment_mass_fraction[3];  // segment mass / body mass
  double segment_com_fraction[3];   // CoM distance from the proximal joint / segment length
  double segment_gyration[3][3];    // radii / length: (sagittal, transverse, longitudinal)
  double hand_length_ratio;         // hand length / forearm length
  double body_mass_kg;              // [kg]
  double gravity;                   // [m/s^2], along -z of the base frame
};

// The chain's dynamic parameters for one subject (pipeline.core.dynamics.link_components, i.e.
// LinkParams entry by entry): what inverse_dynamics reads. Build it with arm_dynamics().
struct ArmDynamics {
  double mass[5];             // link masses [kg]
  double first_moment[5][3];  // mass x CoM, link frame [kg m]
  // Inertia tensor about the link frame's origin (not the CoM), link axes [kg m^2], as its six
  // distinct entries: xx, yy, zz, xy, xz, yz.
  double inertia[5][6];
  double upper_arm;  // d3 [m]: forearm_link's origin is (0, 0, -d3) in upper_arm_link
  double forearm;    // d5 [m]: wrist_link's origin is (0, 0, -d5) in forearm_link
  double gravity;    // [m/s^2]
};

// Link parameters of the human arm (segments of lengths upper_arm_m = d3, forearm_m = d5 and
// hand_length_ratio * d5, masses from body_mass_kg) worn in the exoskeleton links of `model`.
ArmDynamics arm_dynamics(const DeviceModel& model, double upper_arm_m, double forearm_m) noexcept;

// Joint torques [Nm] the actuators must apply to move the worn arm along a trajectory of n
// samples, gravity included: tau = ID(q [rad], qd [rad/s], qdd [rad/s^2]).
//
// Joint-major arrays: joint j's n samples are contiguous and start at q + j * stride (likewise
// qd, qdd and tau), stride >= n; tau must not overlap the inputs. Every finite input gives
// finite torques (unless they overflow double, for speeds or accelerations of ~1e150 and more;
// then inf or NaN); a NaN or inf input gives NaN or inf torques in its own sample only.
// Allocates nothing (~10 KB of stack), throws nothing, keeps no state (thread-safe).
// Multiversioned: an x86-64-v3 clone (AVX2, no FMA) and the x86-64 baseline, picked by the CPU
// at load; both give bit-identical results (the library must be compiled with
// -ffp-contract=off, or FMA contraction would change the v3 clone's rounding), except where an
// angle is beyond |x| ~ 8e5, whose sin/cos glibc computes with its own CPU dispatch.
void inverse_dynamics(const ArmDynamics& arm, std::size_t n, std::size_t stride, const double* q,
                      const double* qd, const double* qdd, double* tau) noexcept;

// Which of inverse_dynamics' kernels serves `arm`: each skips the parameters that are exactly 0
// for its link shapes (the zeros pipeline.core.dynamics.link_components keeps as the float 0.0,
// so the skipped terms are those the reference skips):
//   kNesm: the NESM layout of ExoInertia's defaults: shoulder_aa_link's CoM on its y axis,
//          shoulder_fe_link's and upper_arm_link's in their y-z planes, forearm_link's and
//          wrist_link's on their z axes (also ExoInertia.none(), the human arm alone);
//   kPlanar: every CoM in its link's y-z plane;
//   kGeneral: anything else.
enum class ZeroPattern : int { kNesm = 0, kPlanar = 1, kGeneral = 2 };
ZeroPattern zero_pattern(const ArmDynamics& arm) noexcept;
const char* zero_pattern_name(ZeroPattern p) noexcept;  // "nesm", "planar", "general"

// sin and cos of x[0..n) as inverse_dynamics computes them: Cody-Waite reduction by pi/2 and
// fdlibm's minimax kernels, branch-free and vectorised; < 2 ulp for |x| < 1e3 (1.54 the largest
// measured; 2.3 up to |x| = 8.2e5), glibc's sin/cos beyond; NaN and inf give NaN; sin(-0) = +0.
// sin_out and cos_out must not overlap x or each other.
void sin_cos(std::size_t n, const double* x, double* sin_out, double* cos_out) noexcept;

// Which code inverse_dynamics and sin_cos run on this CPU: "x86-64-v3" or "default" (the clone
// glibc's ifunc picks), or the single target the library was built for
// (EXO_DYNAMICS_SINGLE_TARGET, a test build).
const char* dynamics_target() noexcept;

}  // namespace exo
