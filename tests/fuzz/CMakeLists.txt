# libFuzzer targets (LOOM_FUZZ, the fuzz preset; run by tools/fuzz.sh, see README.md here): one
# <loader>_fuzz per loader, linked with libFuzzer's main; the libraries were compiled with its
# coverage instrumentation and ASan + UBSan (the top-level CMakeLists.txt). `loom_fuzz` builds them
# all and loom_fuzz_seeds, which writes their seed corpora.
add_custom_target(loom_fuzz)

function(loom_add_fuzz_target name)
  add_executable(${name}_fuzz ${name}_fuzz.cpp)
  target_link_libraries(${name}_fuzz PRIVATE ${ARGN} loom_warnings)
  target_link_options(${name}_fuzz PRIVATE -fsanitize=fuzzer)
  add_dependencies(loom_fuzz ${name}_fuzz)
endfunction()

loom_add_fuzz_target(safetensors loom_graph)
loom_add_fuzz_target(checkpoint loom_runtime_eval loom_runtime_train)
loom_add_fuzz_target(config loom_runtime_train loom_envs)
loom_add_fuzz_target(hdf5_dataset loom_runtime_train loom_dataset)
loom_add_fuzz_target(zarr loom_dataset)
loom_add_fuzz_target(actions_csv loom_actions_csv)

add_executable(loom_fuzz_seeds fuzz_seeds.cpp)
target_link_libraries(loom_fuzz_seeds PRIVATE loom_runtime_train loom_envs loom_dataset loom_graph Blosc::blosc
                      nlohmann_json::nlohmann_json loom_warnings)
add_dependencies(loom_fuzz loom_fuzz_seeds)
