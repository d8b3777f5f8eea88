# Benchmarks: separate programs, run from the release build (build/release/tools/bench/), never
# from ctest. Each prints its figures; docs/results.md names the commands.
add_executable(loom_bench_train_step bench_train_step.cpp)
target_link_libraries(loom_bench_train_step PRIVATE loom_models loom_runtime fmt::fmt loom_warnings)
add_executable(loom_bench_gemm bench_gemm.cpp)
target_link_libraries(loom_bench_gemm PRIVATE loom_ops loom_runtime Eigen3::Eigen DNNL::dnnl Xsmm::xsmm gomp fmt::fmt loom_warnings)
target_compile_options(loom_bench_gemm PRIVATE $<$<CXX_COMPILER_ID:GNU>:-Wno-maybe-uninitialized>)  # see ops/CMakeLists.txt
add_executable(loom_bench_resnet bench_resnet.cpp)
target_link_libraries(loom_bench_resnet PRIVATE loom_models loom_runtime fmt::fmt loom_warnings)
add_executable(loom_bench_transformer_step bench_transformer_step.cpp)
target_link_libraries(loom_bench_transformer_step PRIVATE loom_models loom_runtime fmt::fmt loom_warnings)
add_executable(loom_bench_dots bench_dots.cpp)
target_link_libraries(loom_bench_dots PRIVATE loom_ops loom_graph loom_warnings)
add_executable(loom_bench_conv_dnnl bench_conv_dnnl.cpp)
target_link_libraries(loom_bench_conv_dnnl PRIVATE DNNL::dnnl gomp loom_warnings)
# Rendering benchmark (Google Benchmark).
add_executable(loom_render_bench render_bench.cpp)
target_link_libraries(loom_render_bench PRIVATE loom_envs loom_dataset loom_common benchmark::benchmark loom_warnings)
# ClothFold: speed, solver work, the expert's scores, stress runs (envs/cloth/README.md), and the
# line Cholesky against CHOLMOD's supernodal factorization (measured, not adopted).
add_executable(loom_cloth_bench cloth_bench.cpp)
target_link_libraries(loom_cloth_bench PRIVATE loom_cloth loom_envs loom_warnings)
add_executable(loom_cloth_cholmod_bench cholmod_bench.cpp)
target_link_libraries(loom_cloth_cholmod_bench PRIVATE loom_cloth SuiteSparse::cholmod OpenBLAS::openblas loom_warnings)
# A trained state policy's open-loop actions on recorded demos against the demos' own.
add_executable(loom_policy_open_loop policy_open_loop.cpp)
target_link_libraries(loom_policy_open_loop PRIVATE loom_runtime loom_envs loom_dataset loom_warnings)
