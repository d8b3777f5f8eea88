# loom_cloth: the ClothFold simulator (SUNDIALS CVODE), task, metric and variations.
add_library(loom_cloth STATIC
  cloth_model.cpp
  cloth_mesh.cpp
  cloth_projection.cpp
  cloth_sundials.cpp
  cloth_solver.cpp
  cloth_xpbd.cpp
  fast_nvector.cpp
  line_cholesky.cpp
  precond_linsol.cpp
  cloth_metric.cpp
  cloth_fold.cpp
  cloth_variations.cpp
  cloth_expert.cpp
  cloth_render.cpp
  cloth_config.cpp
)
target_link_libraries(loom_cloth
  PUBLIC loom_common Eigen3::Eigen
  PRIVATE SUNDIALS::cvode SUNDIALS::arkode SUNDIALS::nvecserial SUNDIALS::sunlinsolspgmr loom_warnings)
# the same false GCC 12 -Wmaybe-uninitialized inside avx512fintrin.h as in ops/ (Eigen's AVX-512
# reductions inlined at -O3 -march=native; release builds only)
target_compile_options(loom_cloth PRIVATE $<$<CXX_COMPILER_ID:GNU>:-Wno-maybe-uninitialized>)

# fast_nvector.cpp's element-wise operations must round like SUNDIALS' serial ones: no FMA
# contraction (-march=native would allow it).
set_source_files_properties(fast_nvector.cpp PROPERTIES COMPILE_OPTIONS "-ffp-contract=off")

# cloth_xpbd.cpp's constraint runs vectorize only if sqrt need not set errno (results unchanged).
set_source_files_properties(cloth_xpbd.cpp PROPERTIES COMPILE_OPTIONS "-fno-math-errno")
