#include "envs/cloth/cloth_config.h"

#include "common/presets.h"

namespace loom::config {

// Camera and light vectors as [x, y, z] lists.
template <>
struct Codec<Eigen::Vector3d> {
  static void read(const Json& j, Eigen::Vector3d& out, const std::string& sec, const std::string& key) {
    std::array<double, 3> a{out.x(), out.y(), out.z()};
    Codec<std::array<double, 3>>::read(j, a, sec, key);
    out = {a[0], a[1], a[2]};
  }
  static Json write(const Eigen::Vector3d& v) { return Json::array({v.x(), v.y(), v.z()}); }
};

}  // namespace loom::config

namespace loom::envs::cloth {

namespace {

auto positive = [](auto v) { return v > 0; };
auto non_negative = [](auto v) { return v >= 0; };
auto unit = [](double v) { return v >= 0 && v <= 1; };

}  // namespace

const config::EnumNames<Method>& config_enum(const Method*) {
  static const config::EnumNames<Method> names = {{Method::cvode_bdf, "cvode_bdf"}, {Method::arkode_euler, "arkode_euler"},
                                                  {Method::xpbd, "xpbd"}};
  return names;
}

const config::EnumNames<Preconditioner>& config_enum(const Preconditioner*) {
  static const config::EnumNames<Preconditioner> names = {{Preconditioner::block_jacobi, "block_jacobi"},
                                                          {Preconditioner::sparse_ldlt, "sparse_ldlt"},
                                                          {Preconditioner::line_cholesky, "line_cholesky"}};
  return names;
}

const config::Table<ClothPhysics>& config_table(const ClothPhysics*) {
  using C = ClothPhysics;
  return config::make_table<C>([](config::Table<C>& t) {
    t.field("areal_density", &C::areal_density, "kg/m^2").check(positive, "> 0");
    t.field("stretch_k", &C::stretch_k, "N/m per stretch spring").check(non_negative, ">= 0");
    t.field("shear_k", &C::shear_k, "N/m per shear spring").check(non_negative, ">= 0");
    t.field("bend_k", &C::bend_k, "N/m per bend spring").check(non_negative, ">= 0");
    t.field("spring_damping", &C::spring_damping, "s, Rayleigh factor of each spring").check(non_negative, ">= 0");
    t.field("air_drag", &C::air_drag, "1/s").check(non_negative, ">= 0");
    t.field("gravity", &C::gravity, "m/s^2 along -y");
    t.field("ground_offset", &C::ground_offset, "m, rest height of particles on the ground");
    t.field("contact_kappa", &C::contact_kappa, "1/s^2 per unit mass, penalty stiffness").check(non_negative, ">= 0");
    t.field("contact_damping", &C::contact_damping, "1/s per unit mass, penalty dashpot").check(non_negative, ">= 0");
    t.field("contact_smooth", &C::contact_smooth, "m, depth over which contact forces rise").check(positive, "> 0");
    t.field("ground_friction", &C::ground_friction, "Coulomb coefficient").check(non_negative, ">= 0");
    t.field("ground_stick_k", &C::ground_stick_k, "1/s^2 per unit mass, friction anchor spring; 0 = off")
        .check(non_negative, ">= 0");
    t.field("self_friction", &C::self_friction, "Coulomb coefficient, cloth-cloth").check(non_negative, ">= 0");
    t.field("friction_vel_eps", &C::friction_vel_eps, "m/s, Coulomb regularization").check(positive, "> 0");
    t.field("self_friction_vel_eps", &C::self_friction_vel_eps, "m/s, cloth-cloth Coulomb regularization")
        .check(positive, "> 0");
    t.field("self_distance", &C::self_distance, "m, particle interaction radius").check(non_negative, ">= 0");
    t.field("picker_radius", &C::picker_radius, "m").check(positive, "> 0");
    t.field("picker_contact", &C::picker_contact, "m, particle-shape contact distance").check(non_negative, ">= 0");
    t.field("picker_contact_min_y", &C::picker_contact_min_y,
            "m, lowest centre height of a picker's contact sphere; 0 = its centre (SoftGym)")
        .check(non_negative, ">= 0");
  });
}

const config::Table<IntegratorConfig>& config_table(const IntegratorConfig*) {
  using C = IntegratorConfig;
  return config::make_table<C>([](config::Table<C>& t) {
    t.field("method", &C::method, "cvode_bdf (the reference) | arkode_euler | xpbd (position-based, cloth_xpbd.h)");
    t.field("substeps", &C::substeps, "arkode_euler: fixed steps per frame").check(positive, ">= 1");
    t.field("retry_factor", &C::retry_factor, "arkode_euler: step multiplier of a redone frame").check(positive, ">= 1");
    t.field("max_newton", &C::max_newton, "Newton iterations per step").check(positive, ">= 1");
    t.field("linearized", &C::linearized, "arkode_euler: one Newton iteration per step");
    t.field("nl_coef", &C::nl_coef, "arkode_euler: Newton tolerance factor").check(positive, "> 0");
    t.field("rtol", &C::rtol, "relative tolerance").check(positive, "> 0");
    t.field("atol_x", &C::atol_x, "m, absolute tolerance on positions").check(positive, "> 0");
    t.field("atol_v", &C::atol_v, "m/s, absolute tolerance on velocities").check(positive, "> 0");
    t.field("max_order", &C::max_order, "BDF order cap").check([](int q) { return q >= 1 && q <= 5; }, "in [1, 5]");
    t.field("max_steps", &C::max_steps, "CVODE steps per frame before a failure").check(positive, ">= 1");
    t.field("krylov", &C::krylov, "SPGMR; false: one preconditioner solve per Newton iteration");
    t.field("krylov_dim", &C::krylov_dim, "SPGMR subspace size").check(positive, ">= 1");
    t.field("precond", &C::precond, "block_jacobi | sparse_ldlt | line_cholesky");
    t.field("line_max_side", &C::line_max_side, "line_cholesky up to this shorter side").check(positive, ">= 1");
    t.field("lsetup_every", &C::lsetup_every, "CVODE steps between preconditioner setups").check(positive, ">= 1");
    t.field("dgamma_max", &C::dgamma_max, "relative gamma change forcing a setup").check(positive, "> 0");
    t.field("precond_bend", &C::precond_bend, "bend springs in the LDLT pattern");
    t.field("reuse_step", &C::reuse_step, "restart from the last step size");
    t.field("fast_vectors", &C::fast_vectors, "loom's vectorized N_Vector operations");
    t.field("xpbd", &C::xpbd, "method xpbd's settings");
  });
}

const config::Table<XpbdConfig>& config_table(const XpbdConfig*) {
  using C = XpbdConfig;
  return config::make_table<C>([](config::Table<C>& t) {
    t.field("substeps", &C::substeps, "per frame (FleX numSubsteps)").check(positive, ">= 1");
    t.field("iterations", &C::iterations, "Gauss-Seidel sweeps per substep (FleX numIterations)").check(positive, ">= 1");
    t.field("stretch_stiffness", &C::stretch_stiffness, "FleX stiffness in [0, 1]").check(unit, "in [0, 1]");
    t.field("bend_stiffness", &C::bend_stiffness, "FleX stiffness in [0, 1]").check(unit, "in [0, 1]");
    t.field("shear_stiffness", &C::shear_stiffness, "FleX stiffness in [0, 1]").check(unit, "in [0, 1]");
    t.field("compliance", &C::compliance, "m/N, XPBD compliance of every spring; 0 = FleX").check(non_negative, ">= 0");
    t.field("sleep_threshold", &C::sleep_threshold, "m/s, FleX sleepThreshold").check(non_negative, ">= 0");
  });
}

const config::Table<ProjectionConfig>& config_table(const ProjectionConfig*) {
  using C = ProjectionConfig;
  return config::make_table<C>([](config::Table<C>& t) {
    t.field("enabled", &C::enabled, "repair floor penetration and pass-through after every frame");
    t.field("floor_min", &C::floor_min, "m, the lowest a particle may be after a frame");
    t.field("thickness", &C::thickness, "x self_distance, vertex-triangle separation restored").check(non_negative, ">= 0");
    t.field("exclude", &C::exclude, "cells: a particle's own neighbourhood, never tested").check(non_negative, ">= 0");
    t.field("iterations", &C::iterations, "correction sweeps per state").check(positive, ">= 1");
    t.field("crease", &C::crease, "x self_distance, least distance within a crease; 0 = off").check(non_negative, ">= 0");
    t.field("inside", &C::inside, "with CVODE: repair inside every internal step (false: the frame's end, then a restart)");
  });
}

const config::Table<ClothCamera>& config_table(const ClothCamera*) {
  using C = ClothCamera;
  return config::make_table<C>([](config::Table<C>& t) {
    t.field("position", &C::position, "m");
    t.field("pitch_deg", &C::pitch_deg, "deg about +x");
    t.field("fov_deg", &C::fov_deg, "deg, vertical").check([](double f) { return f > 0 && f < 180; }, "in (0, 180)");
  });
}

const config::Table<ClothRenderConfig>& config_table(const ClothRenderConfig*) {
  using C = ClothRenderConfig;
  return config::make_table<C>([](config::Table<C>& t) {
    t.field("camera", &C::camera);
    t.field("supersample", &C::supersample, "rendered at size x supersample, then box-averaged").check(positive, ">= 1");
    t.field("front", &C::front, "RGB in [0, 1], the side facing +y when flat");
    t.field("back", &C::back, "RGB in [0, 1]");
    t.field("floor_a", &C::floor_a, "RGB in [0, 1], checker");
    t.field("floor_b", &C::floor_b, "RGB in [0, 1], checker");
    t.field("picker", &C::picker, "RGB in [0, 1]");
    t.field("light", &C::light, "direction towards the light");
    t.field("ambient", &C::ambient).check([](float a) { return a >= 0 && a <= 1; }, "in [0, 1]");
  });
}

const config::Table<ClothFoldConfig>& config_table(const ClothFoldConfig*) {
  using C = ClothFoldConfig;
  return config::make_table<C>([](config::Table<C>& t) {
    t.field("resolution", &C::resolution, "name of the resolution (variation caches are keyed by it)");
    t.field("spacing", &C::spacing, "m between grid neighbours").check(positive, "> 0");
    t.field("physics", &C::physics);
    t.field("integrator", &C::integrator);
    t.field("projection", &C::projection);
    t.field("horizon", &C::horizon, "env steps per episode").check(positive, ">= 1");
    t.field("action_repeat", &C::action_repeat, "frames per env step").check(positive, ">= 1");
    t.field("frame_dt", &C::frame_dt, "s per frame").check(positive, "> 0");
    t.field("max_delta", &C::max_delta, "m of picker motion per frame at action 1").check(positive, "> 0");
    t.field("pick_radius", &C::pick_radius, "m").check(positive, "> 0");
    t.field("max_hold_stretch", &C::max_hold_stretch, "x rest distance the two held particles may be pulled apart; 0 = off")
        .check([](const C&, double v) { return v == 0.0 || v >= 1.0; }, "0 or >= 1");
    t.field("picker_start_y", &C::picker_start_y, "m, reset height of the pickers");
    t.field("picker_offset", &C::picker_offset, "m, pickers at reset centre +-(0, 0, offset)");
    t.field("bounds_low", &C::bounds_low, "m, picker workspace");
    t.field("bounds_high", &C::bounds_high, "m, picker workspace");
    t.field("min_side_sg", &C::min_side_sg, "particles per side at SoftGym's spacing, minimum").check(positive, ">= 1");
    t.field("max_side_sg", &C::max_side_sg, "particles per side at SoftGym's spacing, maximum")
        .check([](const C& c, int v) { return v >= c.min_side_sg; }, ">= min_side_sg");
    t.field("sg_spacing", &C::sg_spacing, "m, SoftGym's spacing").check(positive, "> 0");
    t.field("frame_stops", &C::frame_stops, "stop the integrator at every frame end (the old way)");
    t.field("max_speed", &C::max_speed, "m/s, a faster particle is a runaway").check(positive, "> 0");
    t.field("settle_frames", &C::settle_frames, "variation generation frames").check(non_negative, ">= 0");
    t.field("settle_speed", &C::settle_speed, "m/s").check(positive, "> 0");
    t.field("privileged", &C::privileged, "also write particles and cloth_dims");
    t.field("particle_grid", &C::particle_grid, "K >= 2: also write a K x K particle grid [3 K K]; 0: off")
        .written_unless_default();
    t.field("image_size", &C::image_size, "px; > 0: also write an RGB image").check(non_negative, ">= 0");
    t.field("render", &C::render);
    t.field("eval", &C::eval, "draw variations from the evaluation ids");
    t.field("variation_by_index", &C::variation_by_index, "reset(seed) starts the seed-th id of its split, not a hashed draw");
    t.field("variation_seed", &C::variation_seed, "seed of the set variation_ids belong to");
    t.field("variation_ids", &C::variation_ids, "[begin, end): reset generates one of these ids of the set; [0, 0): off")
        .check([](const C&, const std::array<int, 2>& v) { return (v[0] == 0 && v[1] == 0) || (v[0] >= 0 && v[1] > v[0]); },
               "[0, 0) or 0 <= begin < end");
    t.check([](const C& c, const std::string& sec) {
      if (c.particle_grid != 0 && (c.particle_grid < 2 || c.particle_grid > c.max_grid_side()))
        fail("{}: field 'particle_grid' must be 0 or in [2, {}] (the smallest cloth's side at this spacing), got {}", sec,
             c.max_grid_side(), c.particle_grid);
    });
  });
}

const config::Table<ClothExpertConfig>& config_table(const ClothExpertConfig*) {
  using C = ClothExpertConfig;
  return config::make_table<C>([](config::Table<C>& t) {
    t.field("name", &C::name, "label of the expert variant");
    t.field("lift_speed", &C::lift_speed, "phase 2's upward action (1 = 1 m/s)")
        .check([](double v) { return v > 0 && v <= 1; }, "in (0, 1]");
    t.field("carry_speed", &C::carry_speed, "phase 3's action length").check([](double v) { return v > 0 && v <= 1; }, "in (0, 1]");
    t.field("stale_targets", &C::stale_targets, "each step aims at the target of the phase it starts in (DMfD)");
    t.field("lift_inward", &C::lift_inward, "fraction of the lift height moved toward the drop corner")
        .check([](double v) { return v >= 0 && v <= 2; }, "in [0, 2]");
  });
}

const config::Table<ClothRunConfig>& config_table(const ClothRunConfig*) {
  using C = ClothRunConfig;
  return config::make_table<C>([](config::Table<C>& t) {
    t.field("env", &C::env, "the ClothFold env");
    t.field("expert", &C::expert, "the scripted expert");
  });
}

ClothRunConfig load_cloth_config(const std::string& file_or_preset, const std::vector<std::string>& sets) {
  const auto name = config::preset_name("clothfold", file_or_preset);
  return config::load<ClothRunConfig>(name ? *name : file_or_preset, sets);
}

ClothRunConfig resolve_cloth_config(const std::string& config, const std::string& resolution,
                                    const std::string& expert, const std::vector<std::string>& sets) {
  ClothRunConfig c = load_cloth_config(config.empty() ? resolution : config);
  if (!expert.empty()) c.expert = ClothExpertConfig::named(expert);
  return config::with_sets(c, sets);
}

}  // namespace loom::envs::cloth
