// The cloth simulator's physical behaviour: it rests on the ground, hangs from two corners with
// little stretch, keeps a fold folded (self-collision), and is pushed by a picker sphere. These
// are the measurements that justify the constants in ClothPhysics (envs/cloth/README.md).
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <limits>
#include <random>
#include <string>
#include <utility>
#include <vector>

#include "envs/cloth/cloth_model.h"
#include "envs/cloth/cloth_sundials.h"
#include "envs/cloth/line_cholesky.h"

namespace loom::envs::cloth {
namespace {

IntegratorConfig test_integrator() {
  IntegratorConfig c;
  if (const char* p = std::getenv("CLOTH_PRECOND"))
    c.precond = std::string(p) == "bj" ? Preconditioner::block_jacobi
                : std::string(p) == "ldlt" ? Preconditioner::sparse_ldlt : Preconditioner::line_cholesky;
  if (const char* p = std::getenv("CLOTH_LSETUP")) c.lsetup_every = std::atol(p);
  if (const char* p = std::getenv("CLOTH_DGMAX")) c.dgamma_max = std::atof(p);
  if (std::getenv("CLOTH_BEND")) c.precond_bend = true;
  if (const char* p = std::getenv("CLOTH_RTOL")) c.rtol = std::atof(p);
  if (const char* p = std::getenv("CLOTH_ATOLX")) c.atol_x = std::atof(p);
  if (const char* p = std::getenv("CLOTH_ATOLV")) c.atol_v = std::atof(p);
  return c;
}

ClothPhysics test_physics() {
  ClothPhysics p;
  if (const char* e = std::getenv("CLOTH_SELFMU")) p.self_friction = std::atof(e);
  if (const char* e = std::getenv("CLOTH_EPS")) p.friction_vel_eps = std::atof(e);
  if (const char* e = std::getenv("CLOTH_SELF_EPS")) p.self_friction_vel_eps = std::atof(e);
  if (const char* e = std::getenv("CLOTH_KAPPA")) p.contact_kappa = std::atof(e);
  if (const char* e = std::getenv("CLOTH_BETA")) p.spring_damping = std::atof(e);
  return p;
}

// Runs frames of 0.01 s, rebuilding self-collision pairs each frame as the env does.
// Euclidean norm by a plain loop (Eigen's AVX-512 reduction trips a GCC 12 false-positive warning).
double norm2(const Eigen::VectorXd& v) {
  double s = 0.0;
  for (Eigen::Index i = 0; i < v.size(); ++i) s += v[i] * v[i];
  return std::sqrt(s);
}

bool run_frames(ClothModel& m, ClothIntegrator& integ, int frames) {
  for (int f = 0; f < frames; ++f) {
    const Eigen::VectorXd x = integ.state().head(3 * m.num_particles());
    m.begin_frame(x);
    if (!integ.advance(integ.time() + 0.01)) return false;
  }
  return true;
}

double max_stretch_strain(const ClothModel& m, Eigen::Ref<const Eigen::VectorXd> y) {
  double worst = 0.0;
  for (const Spring& s : m.springs()) {
    if (s.kind != SpringKind::stretch) continue;
    const double l = (y.segment<3>(3 * s.i) - y.segment<3>(3 * s.j)).norm();
    worst          = std::max(worst, l / s.rest - 1.0);
  }
  return worst;
}

void print_stats(const char* what, ClothIntegrator& integ) {
  const IntegratorStats& s = integ.stats();
  std::printf("%s: steps %ld rhs %ld newton %ld krylov %ld psetups %ld convfail %ld errfail %ld  "
              "cvode %.3fs (rhs %.3f psetup %.3f psolve %.3f)\n",
              what, s.steps, s.rhs_evals, s.newton_iters, s.krylov_iters, s.prec_setups, s.conv_fails,
              s.err_fails, s.cvode_seconds, s.rhs_seconds, s.psetup_seconds, s.psolve_seconds);
}

TEST(ClothPhysics, RestsFlatOnTheGround) {
  ClothModel      m(30, 24, 0.0125, {});
  ClothIntegrator integ(m, test_integrator());
  integ.restart(0.0);
  ASSERT_TRUE(run_frames(m, integ, 50)) << integ.last_error();
  print_stats("rest", integ);
  const auto   y = integ.state();
  const auto   n = m.num_particles();
  double       ymin = 1, ymax = -1;
  for (int p = 0; p < n; ++p) {
    ymin = std::min(ymin, y[3 * p + 1]);
    ymax = std::max(ymax, y[3 * p + 1]);
  }
  // sinks to where the smoothed penalty carries its weight: kappa pen^2 / (2 delta) = g inside the
  // smoothing depth (0.44 mm for delta = 1 mm), no more and no less
  const ClothPhysics ph;
  const double       sink = std::sqrt(2.0 * ph.contact_smooth * ph.gravity / ph.contact_kappa);
  ASSERT_LT(sink, ph.contact_smooth);
  EXPECT_GT(ymin, 0.005 - sink - 2e-5);
  EXPECT_LT(ymax, 0.005 - sink + 2e-5);
  EXPECT_LT(max_abs(y.tail(3 * n)), 1e-3);
  EXPECT_LT(max_stretch_strain(m, y), 1e-3);
}

TEST(ClothPhysics, HangsFromTwoCornersWithLittleStretch) {
  ClothModel m(17, 17, 0.025, test_physics());  // 0.4 m square at the cpu spacing
  ClothIntegrator integ(m, test_integrator());
  auto y = integ.state();
  y.head(3 * m.num_particles()) = m.flat_positions(0.6);
  const std::vector<std::int32_t> held{0, m.dimx() - 1};
  m.set_kinematic(held);
  integ.restart(0.0);
  ASSERT_TRUE(run_frames(m, integ, 150)) << integ.last_error();
  print_stats("hang", integ);
  const double strain = max_stretch_strain(m, integ.state());
  double       low    = 1.0;
  for (int p = 0; p < m.num_particles(); ++p) low = std::min(low, integ.state()[3 * p + 1]);
  std::printf("hang: max stretch strain %.4f, lowest point %.3f m below the corners\n", strain, 0.6 - low);
  EXPECT_LT(strain, 0.02);     // cloth, not rubber (measured 0.9% at 0.0125 m spacing)
  EXPECT_GT(0.6 - low, 0.37);  // it hangs: the free edge drops by about the side length
  EXPECT_LT(0.6 - low, 0.42);
}

// A cloth laid folded in half (the left half over the right, one contact distance up, the crease
// column one rest length from its neighbour below) stays folded: self-collision holds the top
// layer up, the soft bend springs do not spring it open, friction keeps it from sliding off.
TEST(ClothPhysics, FoldStaysFolded) {
  const int  dimx = 16, dimy = 10;
  ClothModel m(dimx, dimy, 0.025, {});
  ClothIntegrator integ(m, {});
  auto       y  = integ.state();
  const auto n  = m.num_particles();
  const double h = m.spacing(), ds = m.self_distance();
  const double crease = std::sqrt(h * h - ds * ds);  // x offset of the top crease column
  for (int r = 0; r < dimy; ++r)
    for (int c = 0; c < dimx; ++c) {
      const bool   top = c < dimx / 2;
      const double x   = top ? (dimx / 2) * h - crease + (dimx / 2 - 1 - c) * h : c * h;
      y.segment<3>(3 * (r * dimx + c)) = Eigen::Vector3d(x, 0.005 + (top ? ds : 0.0), r * h);
    }
  y.tail(3 * n).setZero();
  const Eigen::VectorXd x0 = y.head(3 * n);
  integ.restart(0.0);
  ASSERT_TRUE(run_frames(m, integ, 100)) << integ.last_error();
  print_stats("fold", integ);
  double min_gap = 1.0, max_slide = 0.0;
  for (int r = 0; r < dimy; ++r)
    for (int c = 0; c < dimx / 2; ++c) {
      const int a = r * dimx + c, b = r * dimx + dimx - 1 - c;
      min_gap   = std::min(min_gap, y[3 * a + 1] - y[3 * b + 1]);
      max_slide = std::max(max_slide, (y.segment<3>(3 * a) - x0.segment<3>(3 * a)).norm());
    }
  std::printf("fold: min layer gap %.4f m (contact distance %.4f), max slide %.4f m\n", min_gap, ds, max_slide);
  EXPECT_GT(min_gap, 0.5 * ds);  // never passes through
  EXPECT_LT(max_slide, 0.02);
}

// The contact law is C1 in the penetration and continuous in the velocity: no force jump when a
// particle touches while approaching (the Kelvin-Voigt law jumped by c |v|), and the analytic
// derivatives agree with finite differences on both sides of the smoothing depth.
// The self-collision candidates are exactly the brute-force set: every pair closer than the
// contact distance plus the margin that is not a rest-pose neighbour, each once, on flat, crumpled,
// folded and degenerate cloths (a particle thrown 1e6 m away, one NaN, all in one point).
TEST(ClothModel, SelfPairsAreTheBruteForceSet) {
  const ClothPhysics ph;
  for (int scene = 0; scene < 6; ++scene) {
    const int       dimx = 17 + scene, dimy = 13 + 2 * scene;
    const double    spacing = scene % 2 ? 0.00625 : 0.0125;
    ClothModel      m(dimx, dimy, spacing, ph);
    const int       n = m.num_particles();
    Eigen::VectorXd x = m.flat_positions(0.005);
    std::mt19937    rng(11 + scene);
    std::normal_distribution<double> noise(0.0, scene == 0 ? 0.0 : 0.5 * spacing * scene);
    for (int i = 0; i < x.size(); ++i) x[i] += noise(rng);
    if (scene == 2)  // fold the left half over the right, one contact distance above it
      for (int r = 0; r < dimy; ++r)
        for (int c = 0; c < dimx / 2; ++c) {
          const int p = r * dimx + c;
          x[3 * p]     = -x[3 * p];
          x[3 * p + 1] += 0.8 * spacing;
        }
    if (scene == 3) x[3 * 5] = 1e6;
    if (scene == 4) x[3 * 7 + 1] = std::numeric_limits<double>::quiet_NaN();
    if (scene == 5) x.setConstant(0.01);
    const double margin = 0.5 * std::max(ph.self_distance, 0.8 * spacing);
    m.build_self_pairs(x, margin);
    const double reach = std::max(ph.self_distance, 0.8 * spacing) + margin;
    const double lim   = 1.5 * std::max(ph.self_distance, 0.8 * spacing) / spacing;
    auto brute_force = [&](double r) {  // non-neighbour pairs nearer than r
      std::vector<std::array<std::int32_t, 2>> out;
      for (int p = 0; p < n; ++p)
        for (int q = p + 1; q < n; ++q) {
          const int dr = q / dimx - p / dimx, dc = q % dimx - p % dimx;
          if (dr * dr + dc * dc < lim * lim) continue;
          if ((x.segment<3>(3 * q) - x.segment<3>(3 * p)).squaredNorm() < r * r) out.push_back({p, q});
        }
      return out;
    };
    std::vector<std::array<std::int32_t, 2>> got = m.self_pairs(), want = brute_force(reach);
    std::sort(got.begin(), got.end());
    std::printf("scene %d (%dx%d): %zu pairs, brute force %zu\n", scene, dimx, dimy, got.size(), want.size());
    EXPECT_EQ(got, want) << "scene " << scene;
    if (scene == 2 || scene == 5) {
      EXPECT_GT(want.size(), static_cast<std::size_t>(n)) << "scene " << scene;
    }
    // begin_frame with a wider margin for the projection: the wide set at that margin, the
    // penalty's the same as before
    const double wide = 3.0 * margin, wide_reach = reach - margin + wide;
    m.begin_frame(x, margin, wide);
    std::vector<std::array<std::int32_t, 2>> narrow = m.self_pairs(), wide_got = m.wide_pairs();
    const auto                               wide_want = brute_force(wide_reach);
    std::sort(narrow.begin(), narrow.end());
    std::sort(wide_got.begin(), wide_got.end());
    EXPECT_EQ(narrow, want) << "scene " << scene;
    EXPECT_EQ(wide_got, wide_want) << "scene " << scene;
    if (scene == 2) {
      EXPECT_GT(wide_want.size(), want.size());
    }
  }
}

// A picker at its lowest height (centre 0.05 m) over a particle resting on the ground: SoftGym's
// sphere (contact shell 0.055 m) pushes it down into the ground; the lifted contact (centre held
// at 0.06 m) leaves it resting, and still pushes a particle beside the sphere in the air outward.
TEST(ClothPhysics, ALiftedPickerContactDoesNotPressARestingParticleIntoTheGround) {
  ClothPhysics ph;
  ph.air_drag = 0.0;
  for (const double min_y : {0.0, 0.06}) {
    ph.picker_contact_min_y = min_y;
    ClothModel m(2, 2, 0.1, ph);  // particles 0.1 m apart: the sphere reaches one of them only
    Eigen::VectorXd y = Eigen::VectorXd::Zero(6 * 4), ydot(6 * 4), ydot_free(6 * 4);
    y.head(12) = m.flat_positions(0.0049);
    y[3 + 1]   = 0.03;
    m.begin_frame(y.head(12));
    m.rhs(0.0, y, ydot_free);
    m.spheres()[0].c0     = y.segment<3>(0) + Eigen::Vector3d(0.0, 0.05 - 0.0049, 0.0);  // above particle 0
    m.spheres()[0].active = true;
    // particle 1 is in the air: the other sphere beside it
    m.spheres()[1].c0     = Eigen::Vector3d(y[3] + 0.04, 0.05, y[5]);
    m.spheres()[1].active = true;
    m.rhs(0.0, y, ydot);
    const double dvy0 = ydot[12 + 1] - ydot_free[12 + 1], dvx1 = ydot[12 + 3] - ydot_free[12 + 3];
    std::printf("picker contact centre >= %.2f m: extra vertical acceleration of the particle under it %.2f m/s^2, "
                "horizontal of the one beside it %.2f m/s^2\n", min_y, dvy0, dvx1);
    if (min_y == 0.0) {
      EXPECT_LT(dvy0, -1.0);  // pressed down
    } else {
      EXPECT_EQ(dvy0, 0.0);
    }
    EXPECT_LT(dvx1, -1.0);  // pushed away from the sphere (-x) either way
  }
}

TEST(ClothPhysics, ContactForceIsSmooth) {
  const ClothPhysics ph;
  const double       dl = ph.contact_smooth;
  EXPECT_EQ(contact_force(ph, 0.0, -1.0).f, 0.0);
  EXPECT_LT(contact_force(ph, 1e-9, -1.0).f, 1e-3);  // touching at 1 m/s: no jump
  const double kv_jump = ph.contact_damping * 1.0;  // what a Kelvin-Voigt law would give
  EXPECT_GT(kv_jump, 100.0);
  for (double pen : {0.2 * dl, 0.7 * dl, 0.999 * dl, 1.001 * dl, 3.0 * dl})
    for (double vs : {-0.3, 0.0, 0.01}) {
      const ContactForce c = contact_force(ph, pen, vs);
      const double       e = 1e-8;
      const double fd_pen  = (contact_force(ph, pen + e, vs).f - contact_force(ph, pen - e, vs).f) / (2 * e);
      const double fd_v    = (contact_force(ph, pen, vs + e).f - contact_force(ph, pen, vs - e).f) / (2 * e);
      EXPECT_NEAR(c.df_dpen, fd_pen, 1e-4 * ph.contact_kappa) << pen << " " << vs;
      EXPECT_NEAR(c.df_dvsep, fd_v, 1e-4 * ph.contact_damping) << pen << " " << vs;
    }
  // continuity of the force and its slope at the smoothing depth
  const ContactForce below = contact_force(ph, dl * (1 - 1e-9), -0.1), above = contact_force(ph, dl * (1 + 1e-9), -0.1);
  EXPECT_NEAR(below.f, above.f, 1e-3);
  EXPECT_NEAR(below.df_dpen, above.df_dpen, 1e-2 * ph.contact_kappa);
  // beyond the depth it is the plain penalty, shifted by delta / 2 (stiffness kappa)
  EXPECT_NEAR(contact_force(ph, 3 * dl, 0.0).f, ph.contact_kappa * 2.5 * dl, 1e-9);
}

// Without contacts the preconditioner is the exact inverse of CVODE's Newton matrix I - gamma J
// (up to the spring dashpots' geometric terms): check against a finite-difference Jacobian.
TEST(ClothSundials, PreconditionerInvertsTheNewtonMatrix) {
  ClothModel m(9, 7, 0.0125, {});
  IntegratorConfig icfg;
  icfg.precond      = Preconditioner::sparse_ldlt;
  icfg.precond_bend = true;  // exact: bend springs in the pattern too
  ClothIntegrator integ(m, icfg);
  auto y = integ.state();
  const auto n = m.num_particles();
  std::srand(3);
  Eigen::VectorXd y0(6 * n);
  y0.head(3 * n) = m.flat_positions(0.5) + 2e-3 * Eigen::VectorXd::Random(3 * n);
  y0.tail(3 * n) = 1e-3 * Eigen::VectorXd::Random(3 * n);
  y = y0;
  const std::vector<std::int32_t> held{0, 5};
  m.set_kinematic(held);
  for (double gamma : {1e-4, 1e-3, 4e-3}) {
    // r = N z0 by central differences, then the preconditioner must give z0 back
    // scaled like a Newton update (z_x ~ gamma z_v), else K z_x swamps the differences in roundoff
    Eigen::VectorXd z0 = Eigen::VectorXd::Random(6 * n);
    z0.head(3 * n) *= gamma;
    Eigen::VectorXd       fp(6 * n), fm(6 * n);
    const double          eps = 1e-6;
    m.rhs(0.0, y0 + eps * z0, fp);
    m.rhs(0.0, y0 - eps * z0, fm);
    const Eigen::VectorXd r   = z0 - gamma * (fp - fm) / (2 * eps);
    const Eigen::VectorXd z   = integ.apply_preconditioner(0.0, gamma, r);
    const double          err = norm2(z - z0) / norm2(z0);
    std::printf("gamma %g: |P^-1 N z0 - z0| / |z0| = %.2e\n", gamma, err);
    EXPECT_LT(err, 1e-2);  // the rest: dashpots' geometric terms, left out
  }
}

}  // namespace
}  // namespace loom::envs::cloth

namespace loom::envs::cloth {
namespace {

// Textbook dense Cholesky solve by plain loops (independent of Eigen's blocked kernels, whose
// AVX-512 GEMM trips a GCC 12 -Wmaybe-uninitialized false positive under -march=native).
Eigen::VectorXd dense_cholesky_solve(Eigen::MatrixXd a, Eigen::VectorXd b) {
  const Eigen::Index n = a.rows();
  for (Eigen::Index j = 0; j < n; ++j) {
    for (Eigen::Index k = 0; k < j; ++k) a(j, j) -= a(j, k) * a(j, k);
    a(j, j) = std::sqrt(a(j, j));
    for (Eigen::Index i = j + 1; i < n; ++i) {
      for (Eigen::Index k = 0; k < j; ++k) a(i, j) -= a(i, k) * a(j, k);
      a(i, j) /= a(j, j);
    }
  }
  for (Eigen::Index i = 0; i < n; ++i) {  // L y = b
    for (Eigen::Index k = 0; k < i; ++k) b[i] -= a(i, k) * b[k];
    b[i] /= a(i, i);
  }
  for (Eigen::Index i = n - 1; i >= 0; --i) {  // L^T x = y
    for (Eigen::Index k = i + 1; k < n; ++k) b[i] -= a(k, i) * b[k];
    b[i] /= a(i, i);
  }
  return b;
}

// The block-tridiagonal Cholesky against a dense Cholesky of the same matrix: a random symmetric
// positive definite matrix with the grid's pattern (3x3 blocks between each particle and its
// stretch/shear neighbours), for both orientations (lines = rows, lines = columns).
// the double factor to 1e-12; the env's float factor to float's rounding (a preconditioner)
template <typename Scalar>
void check_line_cholesky_against_dense(double tol) {
  // lines of 3, 6, 15, 21, 39 and 48 unknowns: every remainder of line_cholesky.cpp's 4-row steps
  for (const auto& [dimx, dimy] : {std::pair{5, 7}, std::pair{7, 5}, std::pair{1, 4}, std::pair{2, 5},
                                   std::pair{13, 17}, std::pair{17, 13}, std::pair{16, 9}}) {
    const int       n = dimx * dimy;
    std::srand(11);
    Eigen::MatrixXd a = Eigen::MatrixXd::Zero(3 * n, 3 * n);
    LineCholeskyT<Scalar> lc;
    lc.init(dimx, dimy);
    lc.set_zero();
    auto pair_block = [&](int p, int q) {
      const Eigen::Matrix3d b = 0.3 * Eigen::Matrix3d::Random();
      a.block<3, 3>(3 * p, 3 * q) = b;
      a.block<3, 3>(3 * q, 3 * p) = b.transpose();
      lc.set_pair(p, q, b);
    };
    for (int r = 0; r < dimy; ++r)
      for (int c = 0; c < dimx; ++c) {
        const int p = r * dimx + c;
        if (c > 0) pair_block(p, p - 1);
        if (r > 0) pair_block(p, p - dimx);
        if (r > 0 && c > 0) pair_block(p, p - dimx - 1);
        if (r > 0 && c + 1 < dimx) pair_block(p, p - dimx + 1);
      }
    for (int p = 0; p < n; ++p) {  // diagonally dominant: positive definite
      const Eigen::Matrix3d s = Eigen::Matrix3d::Random();
      const Eigen::Matrix3d d = 8.0 * Eigen::Matrix3d::Identity() + 0.1 * (s + s.transpose());
      a.block<3, 3>(3 * p, 3 * p) = d;
      lc.set_diag(p, d);
    }
    ASSERT_TRUE(lc.factorize());
    const Eigen::VectorXd b = Eigen::VectorXd::Random(3 * n);
    Eigen::VectorXd       x;
    lc.solve(b, x);
    const Eigen::VectorXd xd  = dense_cholesky_solve(a, b);
    const double          err = norm2(x - xd) / norm2(xd);
    std::printf("%s %dx%d: |x - x_dense| / |x_dense| = %.2e\n", sizeof(Scalar) == 4 ? "float" : "double", dimx, dimy, err);
    EXPECT_LT(err, tol);
  }
}

TEST(LineCholesky, SolvesLikeADenseCholesky) {
  check_line_cholesky_against_dense<double>(1e-12);
  check_line_cholesky_against_dense<float>(1e-6);  // measured ~1.1e-7
  // not positive definite: reported, not a crash
  LineCholesky lc;
  lc.init(2, 2);
  lc.set_zero();
  for (int p = 0; p < 4; ++p) lc.set_diag(p, -Eigen::Matrix3d::Identity());
  EXPECT_FALSE(lc.factorize());
  // a coupling the staircase structure does not hold (adjacent lines, three indices apart): an error
  LineCholesky far;
  far.init(5, 7);
  EXPECT_ANY_THROW(far.set_pair(0, 5 + 3, Eigen::Matrix3d::Identity()));
  EXPECT_NO_THROW(far.set_pair(1, 5, Eigen::Matrix3d::Identity()));
}

// On a cloth with every spring in tension (nothing for line_cholesky to clamp) and bend springs
// lumped in both, the line Cholesky and Eigen's sparse LDLT precondition with the same matrix
// (to float's rounding: the env's line factor is float; measured ~4e-7).
TEST(ClothSundials, LineCholeskyAndSparseLdltAgree) {
  for (const auto& [dimx, dimy] : {std::pair{6, 9}, std::pair{9, 6}}) {
    ClothModel m(dimx, dimy, 0.025, {});
    std::srand(5);
    const auto      n = m.num_particles();
    Eigen::VectorXd y0(6 * n);
    y0.head(3 * n) = 1.01 * m.flat_positions(0.3);  // stretched 1%: all springs in tension
    y0.tail(3 * n) = 1e-2 * Eigen::VectorXd::Random(3 * n);
    const std::vector<std::int32_t> held{0, 4};
    m.set_kinematic(held);
    const Eigen::VectorXd r = Eigen::VectorXd::Random(6 * n);
    Eigen::VectorXd       z[2];
    for (int k = 0; k < 2; ++k) {
      IntegratorConfig icfg;
      icfg.precond = k == 0 ? Preconditioner::line_cholesky : Preconditioner::sparse_ldlt;
      ClothIntegrator integ(m, icfg);
      integ.state() = y0;
      z[k]          = integ.apply_preconditioner(0.0, 2e-3, r);
    }
    const double err = norm2(z[0] - z[1]) / norm2(z[1]);
    std::printf("%dx%d: |z_line - z_ldlt| / |z_ldlt| = %.2e\n", dimx, dimy, err);
    EXPECT_LT(err, 1e-5);
  }
}

}  // namespace
}  // namespace loom::envs::cloth
