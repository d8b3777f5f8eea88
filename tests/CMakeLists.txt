# loom's test suite (GoogleTest, run by ctest). Tests mirror the source tree: tests/<folder>/.
include(GoogleTest)

# loom_add_test(<name> SOURCES a.cpp ... LIBS lib ...): one gtest binary, each case a ctest test.
function(loom_add_test name)
  cmake_parse_arguments(ARG "" "" "SOURCES;LIBS" ${ARGN})
  add_executable(${name} ${ARG_SOURCES})
  target_link_libraries(${name} PRIVATE ${ARG_LIBS} loom_test_util GTest::gtest GTest::gtest_main loom_warnings)
  gtest_discover_tests(${name} DISCOVERY_MODE PRE_TEST DISCOVERY_TIMEOUT 60
                       PROPERTIES TIMEOUT 600)
endfunction()

add_library(loom_test_util STATIC test_util.cpp)
target_include_directories(loom_test_util PUBLIC ${PROJECT_SOURCE_DIR})
target_compile_definitions(loom_test_util PUBLIC LOOM_BINARY="$<TARGET_FILE:loom>"
                           LOOM_TEST_TMP="${CMAKE_CURRENT_BINARY_DIR}/tmp")
target_link_libraries(loom_test_util PUBLIC loom_common GTest::gtest PRIVATE loom_warnings)
add_dependencies(loom_test_util loom)

# One line per test binary; keep them grouped by folder.
loom_add_test(common_test SOURCES common/shared_data_test.cpp common/atomic_file_test.cpp common/rng_test.cpp
              LIBS loom_common nlohmann_json::nlohmann_json)
loom_add_test(common_config_test SOURCES common/config_test.cpp LIBS loom_runtime loom_envs)
target_compile_definitions(common_config_test PRIVATE LOOM_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
loom_add_test(cli_test SOURCES tools/cli_test.cpp LIBS loom_common nlohmann_json::nlohmann_json)
loom_add_test(envs_zarr_test SOURCES envs/zarr_test.cpp LIBS loom_envs loom_dataset)
loom_add_test(runtime_env_pool_test SOURCES runtime/env_pool_test.cpp LIBS loom_runtime)
loom_add_test(envs_pusht_test SOURCES envs/pusht_random_test.cpp envs/pusht_reward_test.cpp
              envs/pusht_env_test.cpp envs/pusht_replay_test.cpp LIBS loom_envs loom_runtime)
loom_add_test(tools_env_command_test SOURCES tools/env_command_test.cpp LIBS loom_envs)
loom_add_test(envs_dataset_subsets_test SOURCES envs/dataset_subsets_test.cpp LIBS loom_envs loom_dataset)
loom_add_test(envs_dataset_hdf5_test SOURCES envs/dataset_hdf5_test.cpp LIBS loom_envs loom_dataset hdf5::hdf5 ZLIB::ZLIB)
target_compile_definitions(envs_dataset_hdf5_test PRIVATE LOOM_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
loom_add_test(envs_dataset_import_test SOURCES envs/dataset_import_test.cpp
              LIBS loom_envs loom_dataset Blosc::blosc nlohmann_json::nlohmann_json)
loom_add_test(runtime_windows_test SOURCES runtime/windows_test.cpp LIBS loom_runtime loom_envs)
loom_add_test(ops_test SOURCES ops/op_harness.cpp ops/golden.cpp ops/conv1d_test.cpp ops/elementwise_test.cpp
              ops/shape_ops_test.cpp LIBS loom_ops nlohmann_json::nlohmann_json)
target_compile_definitions(ops_test PRIVATE LOOM_GOLDEN_DIR="${PROJECT_SOURCE_DIR}/tests/golden")
loom_add_test(ops_vision_test SOURCES ops/op_harness.cpp ops/golden.cpp ops/conv2d_test.cpp ops/pool2d_test.cpp
              LIBS loom_ops nlohmann_json::nlohmann_json)
target_compile_definitions(ops_vision_test PRIVATE LOOM_GOLDEN_DIR="${PROJECT_SOURCE_DIR}/tests/golden")
loom_add_test(models_vision_test SOURCES models/resnet18_gn_test.cpp LIBS loom_models loom_runtime nlohmann_json::nlohmann_json)
target_compile_definitions(models_vision_test PRIVATE LOOM_GOLDEN_DIR="${PROJECT_SOURCE_DIR}/tests/golden")
loom_add_test(ops_gemm_test SOURCES ops/gemm_test.cpp LIBS loom_ops)
# The allocation counter replaces malloc for its binary, as AddressSanitizer's allocator does: the
# two cannot share one (it segfaults at start), so the sanitizer build leaves it out.
if(NOT LOOM_SANITIZE)
  loom_add_test(models_alloc_test SOURCES models/alloc_test.cpp LIBS loom_models loom_runtime)
endif()
loom_add_test(tools_forward_profile_test SOURCES tools/forward_profile_test.cpp LIBS loom_graph)
target_compile_definitions(tools_forward_profile_test PRIVATE LOOM_GOLDEN_DIR="${PROJECT_SOURCE_DIR}/tests/golden")
loom_add_test(models_test SOURCES models/cond_unet1d_test.cpp LIBS loom_models)
loom_add_test(ops_transformer_test SOURCES ops/op_harness.cpp ops/golden.cpp ops/transformer_ops_test.cpp
              LIBS loom_ops loom_runtime nlohmann_json::nlohmann_json)
target_compile_definitions(ops_transformer_test PRIVATE LOOM_GOLDEN_DIR="${PROJECT_SOURCE_DIR}/tests/golden")
loom_add_test(models_transformer_test SOURCES models/transformer_test.cpp LIBS loom_models loom_runtime nlohmann_json::nlohmann_json)
target_compile_definitions(models_transformer_test PRIVATE LOOM_GOLDEN_DIR="${PROJECT_SOURCE_DIR}/tests/golden")
loom_add_test(graph_test SOURCES graph/optim_test.cpp graph/checkpoint_test.cpp graph/graph_test.cpp ops/golden.cpp
              LIBS loom_ops nlohmann_json::nlohmann_json)
target_compile_definitions(graph_test PRIVATE LOOM_GOLDEN_DIR="${PROJECT_SOURCE_DIR}/tests/golden")
loom_add_test(models_train_test SOURCES models/train_step_test.cpp LIBS loom_models loom_runtime)
loom_add_test(models_diffusion_test SOURCES models/noise_scheduler_test.cpp models/normalizer_test.cpp LIBS loom_models)
loom_add_test(envs_pusht_render_test SOURCES envs/pusht_render_test.cpp LIBS loom_envs loom_dataset Chipmunk::chipmunk)
loom_add_test(envs_video_test SOURCES envs/video_test.cpp LIBS loom_envs opencv_core opencv_videoio)
loom_add_test(tools_replay_test SOURCES tools/replay_test.cpp LIBS loom_envs loom_dataset opencv_core opencv_imgproc opencv_videoio)
loom_add_test(runtime_policy_test SOURCES runtime/policy_train_eval_test.cpp LIBS loom_runtime loom_envs)
target_compile_definitions(models_test PRIVATE LOOM_GOLDEN_DIR="${PROJECT_SOURCE_DIR}/tests/golden")
loom_add_test(envs_cloth_test SOURCES envs/cloth_physics_test.cpp envs/cloth_fast_nvector_test.cpp
              LIBS loom_cloth SUNDIALS::nvecserial)
loom_add_test(envs_cloth_env_test SOURCES envs/cloth_env_test.cpp envs/cloth_metric_test.cpp
              envs/cloth_robustness_test.cpp envs/cloth_expert_test.cpp envs/cloth_projection_test.cpp
              LIBS loom_cloth loom_runtime)
loom_add_test(envs_cloth_xpbd_test SOURCES envs/cloth_xpbd_test.cpp LIBS loom_cloth loom_runtime)
loom_add_test(envs_contract_test SOURCES envs/env_contract_test.cpp LIBS loom_envs loom_runtime)
loom_add_test(envs_cloth_render_test SOURCES envs/cloth_render_test.cpp LIBS loom_cloth)
loom_add_test(cloth_cli_test SOURCES tools/cloth_cli_test.cpp LIBS loom_common loom_envs loom_dataset)
loom_add_test(demos_cli_test SOURCES tools/demos_cli_test.cpp LIBS loom_common loom_envs loom_dataset nlohmann_json::nlohmann_json)
loom_add_test(clothfold_task_test SOURCES tools/clothfold_task_test.cpp LIBS loom_runtime loom_envs loom_dataset nlohmann_json::nlohmann_json)
loom_add_test(clothfold_regimes_test SOURCES tools/clothfold_regimes_test.cpp LIBS loom_runtime loom_envs loom_dataset
              nlohmann_json::nlohmann_json opencv_core opencv_imgproc opencv_videoio)
loom_add_test(clothfold_grid_test SOURCES tools/clothfold_grid_test.cpp LIBS loom_cloth loom_dataset nlohmann_json::nlohmann_json)
loom_add_test(runtime_regimes_test SOURCES runtime/regimes_test.cpp LIBS loom_runtime loom_envs)
# Data-parallel training: its own main (MPI when launched by mpiexec). Its one-process cases run as
# every test's; its rank cases run under `mpiexec -n 2` where Open MPI is found, and are reported as
# skipped where it is not.
add_executable(runtime_data_parallel_test runtime/data_parallel_test.cpp)
target_link_libraries(runtime_data_parallel_test PRIVATE loom_runtime loom_envs loom_test_util GTest::gtest loom_warnings)
gtest_discover_tests(runtime_data_parallel_test DISCOVERY_MODE PRE_TEST DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 600)
if(MPI_C_FOUND)
  # --oversubscribe: 2 ranks also on a machine with fewer cores; the timeout ends a hung collective.
  add_test(NAME DataParallel.TwoRanks
           COMMAND ${MPIEXEC_EXECUTABLE} --allow-run-as-root --oversubscribe ${MPIEXEC_NUMPROC_FLAG} 2
                   $<TARGET_FILE:runtime_data_parallel_test> --gtest_filter=DataParallel.*Ranks*)
  set(loom_mpi_test_env LOOM_TEST_EXPECT_RANKS=2)
  if(LOOM_SANITIZE)  # Open MPI's own allocations it never frees are not loom's leaks
    list(APPEND loom_mpi_test_env ASAN_OPTIONS=detect_leaks=0)
  endif()
  set_tests_properties(DataParallel.TwoRanks PROPERTIES TIMEOUT 300 ENVIRONMENT "${loom_mpi_test_env}")
  # `mpiexec -n 2 loom train` through the CLI: equality, a killed rank, --resume.
  add_executable(tools_mpi_cli_test tools/mpi_cli_test.cpp tools/train_cli_util.cpp)
  target_link_libraries(tools_mpi_cli_test PRIVATE loom_envs loom_runtime nlohmann_json::nlohmann_json loom_test_util
                        GTest::gtest GTest::gtest_main loom_warnings)
  target_compile_definitions(tools_mpi_cli_test PRIVATE LOOM_MPIEXEC="${MPIEXEC_EXECUTABLE}")
  set(loom_mpi_cli_env "")
  if(LOOM_SANITIZE)
    set(loom_mpi_cli_env "ASAN_OPTIONS=detect_leaks=0")
  endif()
  gtest_discover_tests(tools_mpi_cli_test DISCOVERY_MODE PRE_TEST DISCOVERY_TIMEOUT 60
                       PROPERTIES TIMEOUT 600 ENVIRONMENT "${loom_mpi_cli_env}")
else()
  add_test(NAME DataParallel.TwoRanks
           COMMAND sh -c "echo 'skipped: loom was built without Open MPI (install libopenmpi-dev openmpi-bin)'; exit 77")
  set_tests_properties(DataParallel.TwoRanks PROPERTIES SKIP_RETURN_CODE 77)
endif()
loom_add_test(runtime_task_adapter_test SOURCES runtime/task_adapter_test.cpp LIBS loom_runtime loom_envs)
loom_add_test(runtime_train_step_test SOURCES runtime/train_step_test.cpp LIBS loom_runtime)
loom_add_test(runtime_transformer_policy_test SOURCES runtime/transformer_policy_test.cpp LIBS loom_runtime loom_envs)
loom_add_test(tools_train_cli_test SOURCES tools/train_cli_test.cpp tools/eval_cli_test.cpp tools/study_cli_test.cpp
              tools/train_backbone_cli_test.cpp tools/config_cli_test.cpp
              tools/train_cli_util.cpp LIBS loom_envs loom_runtime nlohmann_json::nlohmann_json opencv_core
              opencv_imgproc opencv_videoio)
loom_add_test(models_zoo_test SOURCES models/zoo_test.cpp LIBS loom_models)
# tools/cloth_sample.sh (resume, reproducibility, refusals) on the debug build's bench program
add_test(NAME cloth_sample_script COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/tools/cloth_sample_test.sh $<TARGET_FILE:loom_cloth_bench>)
