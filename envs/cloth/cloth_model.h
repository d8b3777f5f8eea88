// The cloth as a mechanical system: a regular particle grid with SoftGym's spring connectivity
// (stretch to the left/upper neighbour, shear to both diagonals of the previous row, bend two steps
// along rows and columns; ../shared/reference/clothfold_dmfd.md section 1.1), gravity, air drag,
// penalty contact with the ground y = 0, with the picker spheres and with itself, and regularized
// Coulomb friction. This file knows nothing of SUNDIALS: it evaluates forces and the pieces of the
// force Jacobian that the preconditioner needs (cloth_sundials.cpp assembles them).
//
// Layout: particle p = row * dimx + col, row along world z, col along world x, y up. The state is
// y = [x (3n) | v (3n)] (m, m/s), positions first so the Newton system splits into blocks.
#pragma once

#include <Eigen/Core>

#include <algorithm>
#include <array>
#include <cstdint>
#include <span>
#include <vector>

namespace loom::envs::cloth {

// Physical constants. FleX's stiffnesses are unitless PBD weights; these are the N/m, kg/m^2 and
// 1/s values chosen for cloth-like behaviour (measured in tests/envs/cloth_physics_test.cpp and
// envs/cloth/README.md). Contact stiffnesses are per unit particle mass so that the contact
// behaviour (sinking under gravity = g / kappa) does not depend on the resolution.
struct ClothPhysics {
  double areal_density    = 0.2;      // kg/m^2 (cotton sheeting ~0.1-0.3)
  double stretch_k        = 1000.0;   // N/m per spring (= membrane stiffness of the square lattice)
  double shear_k          = 500.0;    // N/m
  double bend_k           = 0.1;      // N/m: distance springs two cells apart; bending compresses them,
                                      // so this is the bending stiffness: soft enough that a crease
                                      // (2h -> ~self_distance) does not spring a fold open
  double spring_damping   = 2e-4;     // s, Rayleigh: each spring's dashpot is this times its k
  double air_drag         = 1.0;      // 1/s, FleX "damping" = 1.0: force -m * air_drag * v
  double gravity          = 9.8;      // m/s^2, along -y
  double ground_offset    = 0.005;    // m, FleX collisionDistance: particles rest at y = 0.005
  double contact_kappa    = 1e5;      // 1/s^2, penalty stiffness per unit mass (sinks g/kappa = 0.1 mm)
  double contact_damping  = 300.0;    // 1/s, penalty dashpot per unit mass (~critical at kappa)
  double contact_smooth   = 1e-3;     // m: the penalty rises quadratically and the dashpot smoothly
                                      // over this depth, so contact forces are C1 (no jump on touch)
  double ground_friction  = 0.75;     // FleX dynamicFriction
  double ground_stick_k   = 0.0;      // 1/s^2 per unit mass (1e5 tried): spring to a per-frame anchor, so
                                      // friction holds a cloth still below mu fn (0: viscous-regularized
                                      // Coulomb only, which lets the fixed half creep while pulled)
  double self_friction    = 1.0;      // FleX particleFriction
  double friction_vel_eps = 0.03;     // m/s, regularization of Coulomb friction below this slip speed
                                      // (0.01 made Newton fail on cloth dragged over cloth/ground)
  double self_friction_vel_eps = 0.1;  // m/s, the same for cloth-cloth contacts: at 0.03 a few crumpled
                                      // cloths chattered in self-contact (30-60 CVODE steps per frame);
                                      // 0.1 removed that tail at no measurable cost to the expert
                                      // (docs/results.md, ninth session)
  double self_distance    = 0.01125;  // m, FleX particle interaction radius; raised to 0.8*spacing
  double picker_radius    = 0.05;     // m, picker sphere
  double picker_contact   = 0.005;    // m, FleX collisionDistance for particle-shape contact
  double picker_contact_min_y = 0.0;  // m, the lowest the centre of a picker's contact sphere goes
                                      // (0: its centre, SoftGym's). A picker centre may go down to
                                      // 0.05, where its contact shell (0.055) reaches 5 mm into the
                                      // ground: a particle under it is squeezed between two penalties
                                      // (and, with the projection, fought over by the floor). 0.06 =
                                      // radius + picker_contact + ground_offset keeps the shell at a
                                      // resting particle's height; the `cpu` preset's setting
};

enum class SpringKind : std::uint8_t { stretch, shear, bend };

struct Spring {
  std::int32_t i = 0, j = 0;
  double       rest = 0.0;  // m
  double       k    = 0.0;  // N/m
  SpringKind   kind = SpringKind::stretch;
};

// A kinematic sphere (a picker) moving linearly during one frame: centre(t) = c0 + vel * (t - t0).
struct Sphere {
  Eigen::Vector3d c0  = Eigen::Vector3d::Zero();
  Eigen::Vector3d vel = Eigen::Vector3d::Zero();
  bool            active = false;
};

// Where a picker sphere's contact is at time t: its centre, held at or above min_y (and its
// velocity, without the vertical part while held there).
struct SphereContact {
  Eigen::Vector3d c, vel;
};
inline SphereContact sphere_contact(const Sphere& s, double t, double t0, double min_y) {
  SphereContact sc{s.c0 + s.vel * (t - t0), s.vel};
  if (sc.c.y() < min_y) {
    sc.c.y()   = min_y;
    sc.vel.y() = std::max(sc.vel.y(), 0.0);
  }
  return sc;
}

// Per-particle 3x3 blocks and per-spring rank-1 pieces of -df/dx and -df/dv, divided by the
// particle mass (all particles weigh the same). The preconditioner is built from these.
struct JacobianPieces {
  // springs: K_s = (a - b) n n^T + b I,  C_s = c n n^T  (per unit mass)
  std::vector<Eigen::Vector3d> n;
  std::vector<double>          a_minus_b, b, c;
  // per particle diagonal extras (contacts, drag): K_d, C_d (3x3, per unit mass)
  std::vector<Eigen::Matrix3d> kd, cd;
};

// Normal contact force per unit mass at penetration `pen` (m) and separating speed `vsep` (m/s):
// f = phi(pen) - c s(pen) vsep, clamped at 0, where phi is kappa * pen^2 / (2 delta) up to the
// smoothing depth delta and kappa (pen - delta / 2) beyond (C1), and s a smoothstep from 0 to 1 over
// delta. A Kelvin-Voigt law (kappa pen - c vsep) jumps by c |vsep| when a particle touches, which
// made CVODE take 20-60 us steps on a cloth dragged over the ground (envs/cloth/README.md).
struct ContactForce {
  double f = 0.0, df_dpen = 0.0, df_dvsep = 0.0;
};
ContactForce contact_force(const ClothPhysics& ph, double pen, double vsep);

// max_i |v_i| by a plain loop (Eigen's vectorized maxCoeff trips a GCC 12 -Wmaybe-uninitialized
// false positive under -march=native).
double max_abs(Eigen::Ref<const Eigen::VectorXd> v);

class ClothModel {
 public:
  ClothModel(int dimx, int dimy, double spacing, const ClothPhysics& phys);

  int                 dimx() const { return dimx_; }
  int                 dimy() const { return dimy_; }
  int                 num_particles() const { return dimx_ * dimy_; }
  double              spacing() const { return spacing_; }
  double              mass() const { return mass_; }  // kg per particle
  double              self_distance() const { return self_distance_; }
  const ClothPhysics& physics() const { return phys_; }
  const std::vector<Spring>& springs() const { return springs_; }

  // Flat rest grid centred on the origin at height y (3n, row-major).
  Eigen::VectorXd flat_positions(double y) const;

  // Kinematic particles (held by a picker) move at a prescribed velocity (m/s; zero if `vels` is
  // empty): x' = vel, v' = 0, and every force sees vel, not the state's v (which goes stale while
  // held). So a new picker velocity changes the rhs, not the state: no CVODE restart is needed.
  void set_kinematic(std::span<const std::int32_t> ids, std::span<const Eigen::Vector3d> vels = {});
  bool is_kinematic(std::int32_t p) const;
  const std::vector<std::int32_t>& kinematic() const { return kinematic_; }

  std::array<Sphere, 2>& spheres() { return spheres_; }
  const std::array<Sphere, 2>& spheres() const { return spheres_; }
  double frame_t0 = 0.0;  // s, time at which the spheres are at c0

  // Self-collision candidates for this frame: pairs closer than self_distance + margin now and
  // not neighbours in the rest pose (FleX's self-collide filter). Rebuilt once per frame.
  void build_self_pairs(Eigen::Ref<const Eigen::VectorXd> x, double margin);

  // Ground friction anchors (ground_stick_k > 0): at each frame start a particle in ground contact
  // keeps its anchor, dragged along so it is never farther than the slip limit mu phi(pen) / k_t
  // (the frame's slip is plastic); one that just touched gets an anchor at its position; one that
  // left loses it. Within the frame the anchors are constant, so the forces stay smooth.
  void update_friction_anchors(Eigen::Ref<const Eigen::VectorXd> x);
  void clear_friction_anchors();

  // Everything done once per frame before integrating it: self-collision pairs (within
  // self_distance + margin, at least half the self distance) and anchors. A wider wide_margin
  // also keeps the pairs within self_distance + wide_margin (wide_pairs(), for the contact
  // projection), while the penalty forces still look at the narrow ones only: the wide set is
  // several times larger under fast motion, and every rhs evaluation walks the penalty's.
  void begin_frame(Eigen::Ref<const Eigen::VectorXd> x, double margin = 0.0, double wide_margin = 0.0);
  std::size_t num_self_pairs() const { return self_pairs_.size(); }
  const std::vector<std::array<std::int32_t, 2>>& self_pairs() const { return self_pairs_; }  // (p, q), p < q
  // the pairs within self_distance + max(margin, wide_margin) of the last begin_frame
  const std::vector<std::array<std::int32_t, 2>>& wide_pairs() const { return wide_ ? wide_pairs_ : self_pairs_; }

  // ydot = f(t, y): xdot = v; vdot = F / m (kinematic particles: xdot = vel, vdot = 0). y, ydot are [6n].
  void rhs(double t, Eigen::Ref<const Eigen::VectorXd> y, Eigen::Ref<Eigen::VectorXd> ydot) const;

  // The preconditioner's view of -dF/dx and -dF/dv at y (springs exact but for the dashpots'
  // geometric terms; contacts and friction as 3x3 diagonal blocks, self-contact pairs lumped).
  void jacobian_pieces(double t, Eigen::Ref<const Eigen::VectorXd> y, JacobianPieces& out) const;

 private:
  int                       dimx_, dimy_;
  double                    spacing_, mass_, self_distance_;
  ClothPhysics              phys_;
  std::vector<Spring>       springs_;
  std::vector<std::int32_t> kinematic_;
  std::vector<std::uint8_t> is_kin_;  // [n]
  std::vector<Eigen::Vector3d> kin_vel_;  // [kinematic] prescribed velocities
  mutable Eigen::VectorXd   v_eff_;   // [3n] rhs scratch: the state's v with kinematic velocities prescribed
  std::array<Sphere, 2>     spheres_;
  std::vector<std::array<std::int32_t, 2>> self_pairs_;
  std::vector<std::array<std::int32_t, 2>> wide_pairs_;  // valid when wide_
  bool                                     wide_ = false;
  std::vector<Eigen::Vector2d> anchor_;    // [n] xz of the ground friction anchor
  std::vector<std::uint8_t>    anchored_;  // [n]
  // cell grid scratch (no allocation per frame once sized)
  std::vector<std::int32_t> cell_start_, cell_items_, cell_of_, cell_cursor_;
  std::vector<std::array<std::int32_t, 2>> grid_rc_;  // [n] row, column of each particle
};

}  // namespace loom::envs::cloth
