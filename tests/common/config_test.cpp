// The config field tables (common/config.h): round trips of every config struct, one-line errors
// naming the source and key (unknown key, wrong type, out of range, duplicate key), --set on nested
// keys, and the presets under configs/: each parses, and equals what the C++ presets produced
// before they became files (tests/golden/config_presets.json, captured from that code).
#include <gtest/gtest.h>

#include <fstream>
#include <sstream>

#include "common/config.h"
#include "common/presets.h"
#include "envs/cloth/cloth_config.h"
#include "envs/pusht/pusht_config.h"
#include "runtime/train/run_config.h"

namespace loom {
namespace {

using config::Json;

// The message of the loom::Error f throws ("" if none).
template <typename F>
std::string error_of(F f) {
  try {
    f();
  } catch (const Error& e) {
    return e.what();
  }
  return "";
}

#define EXPECT_ERROR(stmt, needle)                                   \
  do {                                                               \
    const std::string msg_ = error_of([&] { (void)(stmt); });        \
    EXPECT_NE(msg_.find(needle), std::string::npos) << "got: " << msg_; \
  } while (0)

template <typename T>
void expect_round_trip(const T& v) {
  const Json j = config::to_json(v);
  EXPECT_EQ(config::to_json(config::from_json<T>(j, "rt")), j) << j.dump();
  EXPECT_EQ(config::to_json(config::from_json<T>(Json::parse(j.dump()), "rt")), j) << "through text";
}

TEST(Config, RoundTripEveryStruct) {
  runtime::TrainRunConfig run;
  run.train.eval.every   = 7;
  run.train.eval.sampler = "ddim";
  run.train.seed         = 12345678901234ull;
  run.policy.fusion.modalities[1].dropout = 0.25;
  expect_round_trip(run);
  expect_round_trip(run.policy);
  run.policy.backbone               = "transformer";
  run.policy.transformer.p_drop_attn = 0.3f;
  expect_round_trip(run.policy);
  expect_round_trip(run.train);
  expect_round_trip(run.train.eval);
  expect_round_trip(run.policy.image);
  expect_round_trip(run.policy.fusion);
  expect_round_trip(run.policy.fusion.modalities[0]);
  expect_round_trip(run.policy.unet);
  expect_round_trip(run.policy.transformer);
  expect_round_trip(run.policy.scheduler);
  envs::cloth::ClothRunConfig cloth;
  cloth.env.integrator.method  = envs::cloth::Method::arkode_euler;
  cloth.env.integrator.precond = envs::cloth::Preconditioner::sparse_ldlt;
  cloth.env.render.camera.position = {0.1, 0.2, 0.3};
  cloth.expert.lift_inward = 0.5;
  expect_round_trip(cloth);
  expect_round_trip(cloth.env);
  expect_round_trip(cloth.env.physics);
  expect_round_trip(cloth.env.integrator);
  expect_round_trip(cloth.env.render);
  expect_round_trip(cloth.expert);
  envs::pusht::PushTConfig pusht;
  pusht.max_steps = 12;
  expect_round_trip(pusht);
  EXPECT_EQ(config::from_json<envs::pusht::PushTConfig>(config::to_json(pusht), "rt").max_steps, 12);
  // the values survive, not only the JSON
  const auto back = config::from_json<envs::cloth::ClothRunConfig>(config::to_json(cloth), "rt");
  EXPECT_EQ(back.env.integrator.method, envs::cloth::Method::arkode_euler);
  EXPECT_EQ(back.env.render.camera.position.y(), 0.2);
  EXPECT_EQ(config::from_json<runtime::TrainConfig>(config::to_json(run.train), "rt").seed, 12345678901234ull);
}

TEST(Config, UnknownKeyNamesSourceAndPath) {
  Json j = config::to_json(runtime::TrainRunConfig{});
  j["policy"]["unet"]["down_dimz"] = {1};
  EXPECT_ERROR(config::from_json<runtime::TrainRunConfig>(j, "my.json"), "my.json.policy.unet: unknown field 'down_dimz'");
  Json top = {{"policy", Json::object()}, {"trian", Json::object()}};
  EXPECT_ERROR(config::from_json<runtime::TrainRunConfig>(top, "my.json"), "my.json: unknown field 'trian' (known: policy, train)");
  // a source ending in ':' (what files and presets are read as) sets the key path apart
  EXPECT_ERROR(config::from_json<runtime::TrainRunConfig>(j, "run/config.json:"),
               "run/config.json: policy.unet: unknown field 'down_dimz'");
  EXPECT_ERROR(config::from_json<runtime::TrainRunConfig>(top, "run/config.json:"), "run/config.json: unknown field 'trian'");
}

TEST(Config, WrongTypeNamesKeyAndExpectation) {
  Json j = config::to_json(runtime::TrainRunConfig{});
  j["policy"]["unet"]["down_dims"][1] = "wide";
  EXPECT_ERROR(config::from_json<runtime::TrainRunConfig>(j, "my.json"),
               "my.json.policy.unet: field 'down_dims[1]' has the wrong type (\"wide\"; expected an integer)");
  Json t = config::to_json(runtime::TrainConfig{});
  t["steps"] = 2.5;  // nlohmann would truncate it
  EXPECT_ERROR(config::from_json<runtime::TrainConfig>(t, "t"), "t: field 'steps' has the wrong type (2.5; expected an integer)");
  t["steps"] = 3;
  t["seed"]  = -1;
  EXPECT_ERROR(config::from_json<runtime::TrainConfig>(t, "t"), "field 'seed' has the wrong type (-1; expected a non-negative integer)");
  t["seed"] = 1;
  t["ema"]  = 1;
  EXPECT_ERROR(config::from_json<runtime::TrainConfig>(t, "t"), "field 'ema' has the wrong type (1; expected true or false)");
  Json c = config::to_json(envs::cloth::ClothRunConfig{});
  c["env"]["integrator"]["precond"] = "cholesky";
  EXPECT_ERROR(config::from_json<envs::cloth::ClothRunConfig>(c, "c.json"),
               "c.json.env.integrator: field 'precond' must be one of \"block_jacobi\", \"sparse_ldlt\", \"line_cholesky\"");
}

TEST(Config, OutOfRangeNamesKeyAndRange) {
  Json t = config::to_json(runtime::TrainConfig{});
  t["eval"]["max_steps"] = 0;
  EXPECT_ERROR(config::from_json<runtime::TrainConfig>(t, "t.json"), "t.json.eval: field 'max_steps' must be in [1, 1000000], got 0");
  Json c = config::to_json(envs::cloth::ClothRunConfig{});
  c["env"]["physics"]["areal_density"] = -0.2;
  EXPECT_ERROR(config::from_json<envs::cloth::ClothRunConfig>(c, "c.json"),
               "c.json.env.physics: field 'areal_density' must be > 0, got -0.2");
  c = config::to_json(envs::cloth::ClothRunConfig{});
  c["expert"]["lift_speed"] = 1.5;
  EXPECT_ERROR(config::from_json<envs::cloth::ClothRunConfig>(c, "c.json"), "c.json.expert: field 'lift_speed' must be in (0, 1], got 1.5");
}

TEST(Config, DuplicateKeysAreErrors) {
  EXPECT_ERROR(config::parse(R"({"train": {"steps": 3, "steps": 4}})", "d.json"), "d.json: duplicate key 'train.steps'");
  EXPECT_ERROR(config::parse(R"({"a": [1, {"b": 1, "b": 2}]})", "d.json"), "duplicate key 'a[1].b'");
  EXPECT_EQ(config::parse(R"({"a": {"b": 1}, "c": {"b": 2}})", "ok.json")["c"]["b"], 2);  // same key, other objects
  EXPECT_ERROR(config::parse("{\"a\": ", "bad.json"), "bad.json: not valid JSON");
}

// issue 29: values that overflowed or allocated gigabytes downstream (obs_dim 2^31-1, a 2^30-wide
// step embedding, 2^31-1 train timesteps: 5 GB in 5 s at evaluation, 0 groups: SIGFPE) and
// optimizer settings outside their meaning are range errors naming the field.
TEST(Config, AbsurdSizesAndOptimizerSettingsAreRangeErrors) {
  const Json base = config::to_json(runtime::TrainRunConfig{});
  struct Case {
    std::vector<std::string> path;
    Json                     value;
    std::string              needle;
  };
  const Case all[] = {
      {{"policy", "obs_dim"}, 2147483647, "field 'obs_dim' must be in [1, 16384], got 2147483647"},
      {{"policy", "unet", "step_embed_dim"}, 1 << 30, "field 'step_embed_dim' must be even and in [2, 16384]"},
      {{"policy", "unet", "n_groups"}, 0, "field 'n_groups' must be in [1, 16384], got 0"},
      {{"policy", "scheduler", "num_train_timesteps"}, 2147483647, "field 'num_train_timesteps' must be in [1, 1000]"},
      {{"policy", "horizon"}, 1 << 20, "field 'horizon' must be a multiple of 4 in [4, 1024]"},
      {{"policy", "scheduler", "beta_schedule"}, "cosine", "field 'beta_schedule' must be \"squaredcos_cap_v2\" or"},
      {{"train", "beta1"}, 1.5, "field 'beta1' must be in [0, 1), got 1.5"},
      {{"train", "beta2"}, -0.1, "field 'beta2' must be in [0, 1), got -0.1"},
      {{"train", "lr"}, 100, "field 'lr' must be in (0, 1], got 100"},
      {{"train", "batch_size"}, 1 << 30, "field 'batch_size' must be in [1, 65536]"},
  };
  for (const Case& c : all) {
    Json j  = base;
    Json* at = &j;
    for (const auto& k : c.path) at = &(*at)[k];
    *at = c.value;
    EXPECT_ERROR(config::from_json<runtime::TrainRunConfig>(j, "run.json:"), c.needle);
  }
}

// issue 29: 10k-100k levels of nesting overflowed the stack (the error message printed the value
// recursively); parse() stops at kMaxDepth, in files and in --set values alike
TEST(Config, DeeplyNestedJsonIsAnError) {
  const std::string deep = std::string(100000, '[') + std::string(100000, ']');
  EXPECT_ERROR(config::parse(R"({"policy": {"obs_dim": )" + deep + "}}", "deep.json"),
               "deep.json: JSON nested deeper than 64 levels (at policy.obs_dim[0][0]");
  EXPECT_ERROR(config::with_sets(runtime::TrainRunConfig{}, {"train.steps=" + deep}), "nested deeper than 64 levels");
  EXPECT_NO_THROW(config::parse(std::string(64, '[') + std::string(64, ']'), "ok.json"));
}

// issue 29: an echoed value is cut to 80 characters and its control characters escaped, so a 1 MB
// field gives a short line and a terminal escape in a file stays inert
TEST(Config, ErrorLinesCapAndEscapeEchoedValues) {
  Json j = config::to_json(runtime::TrainRunConfig{});
  j["policy"]["sampler"] = std::string(1 << 20, 'x');
  std::string msg = error_of([&] { config::from_json<runtime::TrainRunConfig>(j, "big.json:"); });
  EXPECT_NE(msg.find("field 'sampler' must be"), std::string::npos) << msg.substr(0, 300);
  EXPECT_NE(msg.find("... (1048578 bytes)"), std::string::npos) << msg.substr(0, 300);  // the dump's quotes count
  EXPECT_LT(msg.size(), 300u);
  j = config::to_json(runtime::TrainRunConfig{});
  j["policy"]["sampler"] = "\x1b[2J\nrm -rf";
  j["policy"]["bad\rkey"] = 1;
  msg = error_of([&] { config::from_json<runtime::TrainRunConfig>(j, "esc.json:"); });
  EXPECT_NE(msg.find("unknown field 'bad\\rkey'"), std::string::npos) << msg;
  j["policy"].erase("bad\rkey");
  msg = error_of([&] { config::from_json<runtime::TrainRunConfig>(j, "esc.json:"); });
  EXPECT_NE(msg.find("\\u001b[2J\\nrm"), std::string::npos) << msg;  // dump() escapes inside JSON strings
  EXPECT_EQ(echo("a\x1b\n\tb"), "a\\x1b\\n\\tb");
  EXPECT_EQ(echo(std::string(100, 'y')), std::string(80, 'y') + "... (100 bytes)");
  EXPECT_EQ(escape_controls("ok\x7f"), "ok\\x7f");
}

TEST(Config, SetOverridesNestedKeys) {
  const auto base = runtime::TrainRunConfig{};
  const auto c    = config::with_sets(base, {"train.steps=3", "policy.unet.down_dims[1]=96", "policy.sampler=ddim",
                                             "policy.fusion.modalities[1].dropout=0.5", "train.eval.sampler=\"ddpm\""});
  EXPECT_EQ(c.train.steps, 3);
  EXPECT_EQ(c.policy.unet.down_dims, (std::vector<int>{256, 96, 1024}));
  EXPECT_EQ(c.policy.sampler, "ddim");  // not JSON: a string
  EXPECT_EQ(c.policy.fusion.modalities[1].dropout, 0.5);
  EXPECT_EQ(c.train.eval.sampler, "ddpm");
  EXPECT_EQ(config::with_sets(base, {"policy.unet.down_dims=[16,32]"}).policy.unet.down_dims, (std::vector<int>{16, 32}));
}

TEST(Config, SetErrorsNameTheKey) {
  const auto base = runtime::TrainRunConfig{};
  EXPECT_ERROR(config::with_sets(base, {"train.stepz=3"}), "--set train.stepz=3: unknown key 'train.stepz' (known in train:");
  EXPECT_ERROR(config::with_sets(base, {"train.steps=many"}),
               "--set train.steps=many: train: field 'steps' has the wrong type (\"many\"; expected an integer)");
  EXPECT_ERROR(config::with_sets(base, {"train.steps=0"}), "field 'steps' must be >= 1, got 0");
  EXPECT_ERROR(config::with_sets(base, {"policy.unet.down_dims[5]=1"}), "'policy.unet.down_dims' has no element [5]");
  EXPECT_ERROR(config::with_sets(base, {"train.steps"}), "--set train.steps: expected KEY=VALUE");
}

// Found by tests/fuzz/config_fuzz: a --set value that is not JSON and not UTF-8 was kept as a raw
// string, and the next dump() of the config threw nlohmann's type_error (exit 3, not a loom error).
TEST(Config, SetValueThatIsNotUtf8IsAnError) {
  const auto base = runtime::TrainRunConfig{};
  EXPECT_ERROR(config::with_sets(base, {"policy.sampler=dd\xffim"}), "--set policy.sampler=dd\xffim: the value is not valid UTF-8");
  Json j = config::to_json(base);
  EXPECT_ERROR(config::apply_set(j, "policy.sampler=\xc3"), "the value is not valid UTF-8");
  Json named = {{"name", "x"}};
  config::apply_set(named, "name=d\xc3\xa9j\xc3\xa0");  // UTF-8 is fine
  EXPECT_EQ(named["name"], "d\xc3\xa9j\xc3\xa0");
}

std::string read_text(const std::string& path) {
  std::ifstream      in(path);
  std::stringstream ss;
  ss << in.rdbuf();
  return ss.str();
}

// A key written only off its default (written_unless_default: policy.state_input,
// env.particle_grid) is absent from a default config's JSON, so older files keep their bytes, and
// --set can still name it.
TEST(Config, KeyWrittenOnlyOffItsDefaultIsStillSettable) {
  const auto base = config::load<runtime::TrainRunConfig>("clothfold/train/privileged_transformer_tiny", {});
  EXPECT_FALSE(config::to_json(base).at("policy").contains("state_input"));
  const auto grid = config::with_sets(base, {"policy.state_input=particle_grid", "policy.obs_dim=192"});
  EXPECT_EQ(grid.policy.state_input, "particle_grid");
  EXPECT_EQ(config::to_json(grid).at("policy").at("state_input"), "particle_grid");
  EXPECT_FALSE(config::to_json(config::with_sets(grid, {"policy.state_input=state"})).at("policy").contains("state_input"));
  EXPECT_FALSE(config::writing_for_set);  // only while with_sets writes

  const auto cloth = config::load<envs::cloth::ClothRunConfig>("clothfold/cpu", {});
  EXPECT_FALSE(config::to_json(cloth).at("env").contains("particle_grid"));
  EXPECT_EQ(config::with_sets(cloth, {"env.particle_grid=8"}).env.particle_grid, 8);
  EXPECT_ERROR(config::with_sets(cloth, {"env.particle_grid=17"}), "field 'particle_grid' must be 0 or in [2, 16]");
}

TEST(Config, EveryPresetParses) {
  const auto& all = config::embedded_configs();
  EXPECT_EQ(config::preset_names("pusht").size(), 12u);
  for (const auto& [name, text] : all) {
    SCOPED_TRACE(name);
    // the embedded text is the checked-in file
    EXPECT_EQ(std::string(text), read_text(std::string(LOOM_SOURCE_DIR) + "/configs/" + name + ".json"));
    if (name.rfind("pusht/", 0) == 0 || name.rfind("clothfold/train/", 0) == 0)
      expect_round_trip(config::load<runtime::TrainRunConfig>(name, {}));
    else if (name.rfind("clothfold/expert/", 0) == 0) expect_round_trip(config::load<envs::cloth::ClothExpertConfig>(name, {}));
    else if (name.rfind("clothfold/", 0) == 0) expect_round_trip(config::load<envs::cloth::ClothRunConfig>(name, {}));
    else ADD_FAILURE() << "a preset outside pusht/ and clothfold/: " << name;
  }
}

TEST(Config, PushTPresetsEqualTheFormerCode) {
  // resolve_train_config's and policy_preset's output before the presets became files
  const Json golden = config::parse(read_text(std::string(LOOM_SOURCE_DIR) + "/tests/golden/config_presets.json"), "golden");
  ASSERT_EQ(golden.size(), 12u);
  for (const std::string name : {"cpu", "paper"})
    for (const std::string regime : {"state", "image", "privileged"})
      for (const std::string bb : {"unet", "transformer"}) {
        const auto key = regime + "_" + bb + "_" + name;
        SCOPED_TRACE(key);
        const auto [p, t] = runtime::resolve_train_config(name, regime, bb);
        EXPECT_EQ(p.to_json(), golden.at(key).at("policy"));
        EXPECT_EQ(t.to_json(), golden.at(key).at("train"));
        EXPECT_EQ(models::policy_preset(name, regime, bb).to_json(), golden.at(key).at("policy"));
        // the form existing run directories hold loads to the same config (compatibility)
        EXPECT_EQ(models::PolicyConfig::from_json(golden.at(key).at("policy"), "old").to_json(), golden.at(key).at("policy"));
        EXPECT_EQ(runtime::TrainConfig::from_json(golden.at(key).at("train"), "old").to_json(), golden.at(key).at("train"));
      }
  // the default backbone is the U-Net's
  EXPECT_EQ(runtime::resolve_train_config("cpu", "state").first.to_json(), golden.at("state_unet_cpu").at("policy"));
  EXPECT_EQ(runtime::resolve_train_config("pusht/image_transformer_paper", "image").second.to_json(),
            golden.at("image_transformer_paper").at("train"));
}

TEST(Config, OldRunConfigWithoutNewerFieldsLoads) {
  // A run's config.json from before obs_encoder_weight_decay and the eval section: defaults fill in.
  const Json old = config::parse(R"({"batch_size": 64, "steps": 20000, "lr": 0.0001, "beta1": 0.95, "beta2": 0.999,
      "weight_decay": 1e-06, "warmup_steps": 500, "ema": true, "checkpoint_every": 1000, "log_every": 50, "seed": 42})", "old");
  const auto t = runtime::TrainConfig::from_json(old, "old");
  EXPECT_EQ(t.batch_size, 64);
  EXPECT_EQ(t.obs_encoder_weight_decay, 1e-6);
  EXPECT_EQ(t.eval.test_episodes, 50);
}

TEST(Config, ClothPresetsEqualTheFormerCode) {
  using namespace envs::cloth;
  // ClothFoldConfig::cpu() was the defaults, softgym() the defaults at SoftGym's spacing.
  ClothRunConfig cpu;
  cpu.env.physics.picker_contact_min_y = 0.06;  // the picker's contact shell kept off the ground (issue 24)
  cpu.env.max_hold_stretch             = 1.5;   // pickers do not tear what they hold apart (issue 24)
  EXPECT_EQ(config::to_json(load_cloth_config("cpu")), config::to_json(cpu));
  ClothRunConfig softgym;
  softgym.env.resolution = "softgym";
  softgym.env.spacing    = 0.00625;
  softgym.env.projection.enabled = false;  // the contact projection made CVODE fail there (envs/cloth/README.md)
  EXPECT_EQ(config::to_json(load_cloth_config("softgym")), config::to_json(softgym));
  EXPECT_EQ(config::to_json(ClothFoldConfig::named("softgym")), config::to_json(softgym.env));
  // the experts: gentle() the defaults, dmfd() the reference lift speed
  EXPECT_EQ(config::to_json(ClothExpertConfig::named("gentle")), config::to_json(ClothExpertConfig{}));
  ClothExpertConfig dmfd;
  dmfd.name       = "dmfd";
  dmfd.lift_speed = 1.0;
  EXPECT_EQ(config::to_json(ClothExpertConfig::named("dmfd")), config::to_json(dmfd));
  EXPECT_ERROR(ClothFoldConfig::named("fine"), "unknown ClothFold resolution 'fine'");
  EXPECT_ERROR(ClothExpertConfig::named("fast"), "unknown ClothFold expert 'fast'");
  // --expert replaces the config's expert; --set reaches the physics
  const auto r = resolve_cloth_config("softgym", "cpu", "dmfd", {"env.physics.bend_k=0.2"});
  EXPECT_EQ(r.env.spacing, 0.00625);
  EXPECT_EQ(r.expert.lift_speed, 1.0);
  EXPECT_EQ(r.env.physics.bend_k, 0.2);
}

}  // namespace
}  // namespace loom
