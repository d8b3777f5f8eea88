add_library(loom_models STATIC cond_unet1d.cpp zoo.cpp diffusion/noise_scheduler.cpp normalizer.cpp
  policy/diffusion_policy.cpp policy/obs_encoder.cpp policy/encoders.cpp vision/resnet18_gn.cpp
  transformer/mlp.cpp transformer/transformer_layers.cpp transformer/transformer_encoder.cpp
  transformer/transformer_for_diffusion.cpp)
target_link_libraries(loom_models PUBLIC loom_ops loom_graph loom_common nlohmann_json::nlohmann_json PRIVATE loom_warnings)

# Benchmarks: separate programs, never timed assertions in tests.
add_executable(loom_bench_train_step bench/bench_train_step.cpp)
target_link_libraries(loom_bench_train_step PRIVATE loom_models loom_runtime fmt::fmt loom_warnings)
add_executable(loom_bench_gemm bench/bench_gemm.cpp)
target_link_libraries(loom_bench_gemm PRIVATE loom_ops loom_runtime Eigen3::Eigen DNNL::dnnl Xsmm::xsmm gomp fmt::fmt loom_warnings)
target_compile_options(loom_bench_gemm PRIVATE $<$<CXX_COMPILER_ID:GNU>:-Wno-maybe-uninitialized>)  # see ops/CMakeLists.txt
add_executable(loom_bench_resnet bench/bench_resnet.cpp)
target_link_libraries(loom_bench_resnet PRIVATE loom_models loom_runtime fmt::fmt loom_warnings)
add_executable(loom_bench_transformer_step bench/bench_transformer_step.cpp)
target_link_libraries(loom_bench_transformer_step PRIVATE loom_models loom_runtime fmt::fmt loom_warnings)
add_executable(loom_bench_dots bench/bench_dots.cpp)
target_link_libraries(loom_bench_dots PRIVATE loom_ops loom_graph loom_warnings)
add_executable(loom_bench_conv_dnnl bench/bench_conv_dnnl.cpp)
target_link_libraries(loom_bench_conv_dnnl PRIVATE DNNL::dnnl gomp loom_warnings)
