cmake_minimum_required(VERSION 3.25)
# C is enabled because SUNDIALS' CMake config runs find_dependency(OpenMP) for C.
project(loom VERSION 0.1.0 LANGUAGES C CXX)

set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_POSITION_INDEPENDENT_CODE ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Debug CACHE STRING "Debug or Release" FORCE)
endif()

option(LOOM_SANITIZE "Build with AddressSanitizer and UBSan" OFF)
option(LOOM_NATIVE "Optimize for this machine's CPU (-march=native) in Release builds" ON)
option(LOOM_WARNINGS_AS_ERRORS "Treat compiler warnings as errors" OFF)
option(LOOM_FUZZ "Build the libFuzzer targets (tests/fuzz/; clang only), everything with ASan + UBSan" OFF)

# Debug is for tests: -Og keeps them debuggable yet fast enough to replay the whole dataset.
set(CMAKE_CXX_FLAGS_DEBUG "-Og -g")
set(CMAKE_CXX_FLAGS_RELEASE "-O3 -DNDEBUG")

add_library(loom_warnings INTERFACE)
target_compile_options(loom_warnings INTERFACE -Wall -Wextra)
if(LOOM_WARNINGS_AS_ERRORS)
  target_compile_options(loom_warnings INTERFACE -Werror)
endif()
if(LOOM_NATIVE AND CMAKE_BUILD_TYPE STREQUAL "Release")
  target_compile_options(loom_warnings INTERFACE -march=native)
endif()
if(LOOM_SANITIZE)
  target_compile_options(loom_warnings INTERFACE -fsanitize=address,undefined -fno-omit-frame-pointer)
  target_link_options(loom_warnings INTERFACE -fsanitize=address,undefined)
  # every executable gets the default options (halt on the first report, the suppressions)
  set(LOOM_UBSAN_SUPPRESSIONS ${PROJECT_SOURCE_DIR}/cmake/sanitizers/ubsan.supp)
  configure_file(cmake/sanitizers/sanitizer_options.cpp.in ${PROJECT_BINARY_DIR}/sanitizer_options.cpp @ONLY)
  target_sources(loom_warnings INTERFACE
                 $<$<STREQUAL:$<TARGET_PROPERTY:TYPE>,EXECUTABLE>:${PROJECT_BINARY_DIR}/sanitizer_options.cpp>)
endif()

if(LOOM_FUZZ)
  if(NOT CMAKE_CXX_COMPILER_ID STREQUAL "Clang")
    message(FATAL_ERROR "LOOM_FUZZ needs clang (libFuzzer): use the fuzz preset (cmake --preset fuzz)")
  endif()
  # Every library gets the fuzzer's coverage instrumentation and the sanitizers; only the fuzz
  # targets link libFuzzer itself (tests/fuzz/CMakeLists.txt). UBSan aborts on its first report so
  # that libFuzzer records it as a crash instead of printing it and going on.
  add_compile_options(-fsanitize=fuzzer-no-link,address,undefined -fno-sanitize-recover=undefined
                      -fno-omit-frame-pointer)
  add_link_options(-fsanitize=address,undefined)
endif()

include(cmake/Dependencies.cmake)

# Dependencies point one way: common <- graph <- ops <- models; common <- envs <- runtime <- tools.
add_subdirectory(common)
add_subdirectory(graph)
add_subdirectory(ops)
add_subdirectory(models)
add_subdirectory(envs)
add_subdirectory(runtime)
add_subdirectory(tools)

include(CTest)
if(BUILD_TESTING)
  add_subdirectory(tests)
endif()
if(LOOM_FUZZ)
  add_subdirectory(tests/fuzz)
endif()
