add_library(loom_ops STATIC op_table.cpp binary.cpp broadcast.cpp matmul.cpp conv1d.cpp conv1d_winograd.cpp group_norm.cpp
            mish.cpp activation.cpp gemm.cpp shape_ops.cpp embedding.cpp loss.cpp autodiff_ops.cpp
            conv2d.cpp conv2d_dnnl.cpp conv2d_winograd.cpp pool2d.cpp spatial_softmax.cpp
            layer_norm.cpp softmax.cpp dropout.cpp attention.cpp)
target_link_libraries(loom_ops PUBLIC loom_graph loom_common Eigen3::Eigen PRIVATE Xsmm::xsmm OpenBLAS::openblas DNNL::dnnl gomp loom_warnings)
# oneDNN's direct kernels for conv2d (ops/conv2d_dnnl.h); OFF keeps every convolution on im2col + GEMM
option(LOOM_DNNL_CONV "conv2d through oneDNN's direct kernels" ON)
target_compile_definitions(loom_ops PRIVATE LOOM_DNNL_CONV=$<BOOL:${LOOM_DNNL_CONV}>)
# GCC 12 reports false -Wmaybe-uninitialized inside avx512fintrin.h when Eigen's AVX-512 GEMM and
# packet math are inlined at -O3 -march=native (a known GCC 12 / Eigen 3.4 interaction).
target_compile_options(loom_ops PRIVATE $<$<CXX_COMPILER_ID:GNU>:-Wno-maybe-uninitialized>)
