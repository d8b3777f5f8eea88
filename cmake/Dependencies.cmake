# Every third-party library loom uses, found once. Targets and quirks: ../shared/reference/deps.md.
# Install them with tools/setup.sh.

find_package(Eigen3 3.4 REQUIRED NO_MODULE)                     # Eigen3::Eigen
find_package(TBB 2021 REQUIRED COMPONENTS tbb)                  # TBB::tbb
find_package(OpenCV 4 REQUIRED COMPONENTS core imgproc imgcodecs videoio)  # opencv_* (no namespace)
find_package(HDF5 1.10 REQUIRED COMPONENTS C CXX)               # hdf5::hdf5, hdf5::hdf5_cpp (FindHDF5)
find_package(ZLIB 1.2 REQUIRED)                                 # ZLIB::ZLIB (the dataset reader inflates chunks itself)
find_package(CLI11 2 REQUIRED CONFIG)                           # CLI11::CLI11
find_package(nlohmann_json 3.11 REQUIRED CONFIG)                # nlohmann_json::nlohmann_json
find_package(fmt 9 REQUIRED CONFIG)                             # fmt::fmt
find_package(spdlog 1.10 REQUIRED CONFIG)                       # spdlog::spdlog
find_package(SUNDIALS 6.4 REQUIRED CONFIG COMPONENTS cvode arkode nvecserial sunlinsolspgmr
             sunlinsolpcg sunlinsolklu sunmatrixsparse sunnonlinsolnewton)
option(LOOM_MPI "Build with Open MPI when it is installed (data-parallel runs across processes)" ON)
if(LOOM_MPI)
  find_package(MPI 3.1 COMPONENTS C)                            # MPI::MPI_C (optional: multi-machine runs)
endif()
if(NOT MPI_C_FOUND)
  message(STATUS "loom: building without MPI (single-process runs only; the MPI tests are skipped)")
endif()
# GEMM backends (ops/gemm.h; measurements in docs/results.md). OpenBLAS: the OpenMP build, its
# threads switched off at run time. oneDNN and libxsmm: measured by loom_bench_gemm only.
find_library(OPENBLAS_LIBRARY NAMES openblas PATHS /usr/lib/x86_64-linux-gnu/openblas-openmp NO_DEFAULT_PATH REQUIRED)
find_path(OPENBLAS_INCLUDE_DIR cblas.h PATHS /usr/include/x86_64-linux-gnu/openblas-openmp NO_DEFAULT_PATH REQUIRED)
add_library(OpenBLAS::openblas UNKNOWN IMPORTED)
set_target_properties(OpenBLAS::openblas PROPERTIES
  IMPORTED_LOCATION "${OPENBLAS_LIBRARY}" INTERFACE_INCLUDE_DIRECTORIES "${OPENBLAS_INCLUDE_DIR}")
find_package(dnnl 2.6 REQUIRED CONFIG)                          # DNNL::dnnl
find_path(XSMM_INCLUDE_DIR libxsmm.h REQUIRED)
find_library(XSMM_LIBRARY NAMES libxsmm.a xsmm REQUIRED)
add_library(Xsmm::xsmm UNKNOWN IMPORTED)
set_target_properties(Xsmm::xsmm PROPERTIES
  IMPORTED_LOCATION "${XSMM_LIBRARY}" INTERFACE_INCLUDE_DIRECTORIES "${XSMM_INCLUDE_DIR}"
  INTERFACE_LINK_LIBRARIES "OpenBLAS::openblas;pthread;rt;dl;m")
# CHOLMOD (SuiteSparse, installed beside SUNDIALS' KLU): measured against the cloth's line Cholesky
# by loom_cloth_cholmod_bench only.
find_path(CHOLMOD_INCLUDE_DIR cholmod.h PATH_SUFFIXES suitesparse REQUIRED)
find_library(CHOLMOD_LIBRARY NAMES cholmod REQUIRED)
add_library(SuiteSparse::cholmod UNKNOWN IMPORTED)
set_target_properties(SuiteSparse::cholmod PROPERTIES
  IMPORTED_LOCATION "${CHOLMOD_LIBRARY}" INTERFACE_INCLUDE_DIRECTORIES "${CHOLMOD_INCLUDE_DIR}")
find_package(GTest REQUIRED)                                    # GTest::gtest, GTest::gtest_main
find_package(benchmark REQUIRED)                                # benchmark::benchmark

# Chipmunk2D ships neither a CMake config nor a .pc file: an imported target by hand.
find_path(CHIPMUNK_INCLUDE_DIR chipmunk/chipmunk.h REQUIRED)
find_library(CHIPMUNK_LIBRARY NAMES chipmunk REQUIRED)
add_library(Chipmunk::chipmunk UNKNOWN IMPORTED)
set_target_properties(Chipmunk::chipmunk PROPERTIES
  IMPORTED_LOCATION "${CHIPMUNK_LIBRARY}" INTERFACE_INCLUDE_DIRECTORIES "${CHIPMUNK_INCLUDE_DIR}")

# c-blosc (reads Diffusion Policy's Zarr datasets): no CMake config either.
find_path(BLOSC_INCLUDE_DIR blosc.h REQUIRED)
find_library(BLOSC_LIBRARY NAMES blosc REQUIRED)
add_library(Blosc::blosc UNKNOWN IMPORTED)
set_target_properties(Blosc::blosc PROPERTIES
  IMPORTED_LOCATION "${BLOSC_LIBRARY}" INTERFACE_INCLUDE_DIRECTORIES "${BLOSC_INCLUDE_DIR}")
