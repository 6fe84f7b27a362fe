cmake_minimum_required(VERSION 3.20)
project(spreadlab VERSION 0.1.0 LANGUAGES C CXX)

set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()

option(SPREADLAB_WERROR "Treat warnings as errors" OFF)
add_compile_options(-Wall -Wextra)
if(SPREADLAB_WERROR)
  add_compile_options(-Werror)
endif()

# Sanitizer builds (docs in README, "Hardening"): SPREADLAB_SANITIZE=address,undefined or thread.
# Any finding aborts the process, so a test that triggers one fails. SPREADLAB_FUZZ adds the
# libFuzzer targets of tests/fuzz (clang only) and instruments all code for their coverage.
set(SPREADLAB_SANITIZE "" CACHE STRING "Sanitizers to build with (address,undefined | thread)")
option(SPREADLAB_FUZZ "Build the libFuzzer targets (needs clang)" OFF)
if(SPREADLAB_SANITIZE)
  add_compile_options(-fsanitize=${SPREADLAB_SANITIZE} -fno-sanitize-recover=all
                      -fno-omit-frame-pointer)
  add_link_options(-fsanitize=${SPREADLAB_SANITIZE})
  set(SPREADLAB_SANITIZER_OPTIONS ${PROJECT_SOURCE_DIR}/tests/sanitizer_options.cpp)
endif()
option(SPREADLAB_BENCH "Build the benchmarks of bench/" ON)
if(SPREADLAB_FUZZ)
  if(NOT CMAKE_CXX_COMPILER_ID STREQUAL "Clang")
    message(FATAL_ERROR "SPREADLAB_FUZZ needs clang: -DCMAKE_CXX_COMPILER=clang++ "
                        "-DCMAKE_C_COMPILER=clang")
  endif()
  add_compile_options(-fsanitize=fuzzer-no-link)
endif()

find_package(PkgConfig REQUIRED)
find_package(Eigen3 3.3 REQUIRED NO_MODULE)
find_package(SQLite3 REQUIRED)
find_package(HDF5 REQUIRED COMPONENTS C CXX)
find_package(OpenCV REQUIRED COMPONENTS core imgproc imgcodecs)
find_package(CLI11 2 REQUIRED)
find_package(OpenMP REQUIRED)
find_package(tomlplusplus REQUIRED)
find_package(nlohmann_json 3 REQUIRED)
find_package(OpenSSL REQUIRED)
find_package(MPI REQUIRED COMPONENTS CXX)
pkg_check_modules(XRL REQUIRED IMPORTED_TARGET libxrl)
pkg_check_modules(FFTW3 REQUIRED IMPORTED_TARGET fftw3)

# Code version (git describe), refreshed at every build, rewritten only when it changes.
add_custom_target(spreadlab_version_gen
  COMMAND ${CMAKE_COMMAND} -DSRC=${CMAKE_SOURCE_DIR} -DOUT=${CMAKE_BINARY_DIR}/generated/version.cpp
          -P ${CMAKE_SOURCE_DIR}/cmake/version.cmake
  BYPRODUCTS ${CMAKE_BINARY_DIR}/generated/version.cpp
  COMMENT "code version")

add_subdirectory(layer)
add_subdirectory(db)
add_subdirectory(xray)
add_subdirectory(dem)
add_subdirectory(calibration)
add_subdirectory(pipeline)

include(CTest)
if(BUILD_TESTING)
  find_package(Catch2 2 REQUIRED)
  include(Catch)
  add_subdirectory(tests)
endif()
if(SPREADLAB_FUZZ)
  add_subdirectory(tests/fuzz)
endif()
if(SPREADLAB_SANITIZE MATCHES "thread")
  add_subdirectory(tests/tsan)
endif()
if(SPREADLAB_BENCH)
  add_subdirectory(bench)
endif()
