# loom_cloth: the ClothFold simulator (SUNDIALS CVODE), task, metric and variations.
add_library(loom_cloth STATIC
  cloth_model.cpp
  cloth_sundials.cpp
  line_cholesky.cpp
  precond_linsol.cpp
  cloth_metric.cpp
  cloth_fold.cpp
  cloth_variations.cpp
  cloth_expert.cpp
  cloth_render.cpp
)
target_link_libraries(loom_cloth
  PUBLIC loom_common Eigen3::Eigen
  PRIVATE SUNDIALS::cvode SUNDIALS::arkode SUNDIALS::nvecserial SUNDIALS::sunlinsolspgmr loom_warnings)

# Benchmark / stress program (not a test): see envs/cloth/README.md for the commands.
add_executable(loom_cloth_bench cloth_bench.cpp)
target_link_libraries(loom_cloth_bench PRIVATE loom_cloth loom_envs loom_warnings)
