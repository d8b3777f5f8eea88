# The actions CSV parsers of `loom env` (a library of their own: the fuzz target calls them too).
add_library(loom_actions_csv STATIC actions_csv.cpp)
target_link_libraries(loom_actions_csv PUBLIC loom_common PRIVATE loom_warnings)

# The `loom` CLI: one binary, one subcommand per tools/<name>_command.cpp.
add_executable(loom
  main.cpp
  info_command.cpp
  import_command.cpp
  dataset_command.cpp
  env_command.cpp
  replay_command.cpp
  cloth_env_command.cpp
  demos_command.cpp
  train_command.cpp
  eval_command.cpp
  study_command.cpp
  profile_command.cpp
  profile_model.cpp
  forward_command.cpp
)
target_compile_definitions(loom PRIVATE LOOM_VERSION="${PROJECT_VERSION}" LOOM_BUILD_TYPE="${CMAKE_BUILD_TYPE}")
target_link_libraries(loom PRIVATE loom_actions_csv loom_runtime loom_models loom_envs loom_common CLI11::CLI11
  nlohmann_json::nlohmann_json spdlog::spdlog fmt::fmt Eigen3::Eigen TBB::tbb opencv_core Chipmunk::chipmunk
  Blosc::blosc hdf5::hdf5 SUNDIALS::cvode loom_warnings)

# Benchmark programs (never timed assertions in tests).
add_subdirectory(bench)
