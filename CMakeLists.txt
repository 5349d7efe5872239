# GraMMaR for Blender: the native library, its tests, and the Python module.
cmake_minimum_required(VERSION 3.18)
project(grammar VERSION 0.1.0 LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_POSITION_INDEPENDENT_CODE ON)
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()

option(GRAMMAR_BUILD_TESTS "Build the GoogleTest suite" ON)
option(GRAMMAR_BUILD_PYTHON "Build the pybind11 module" OFF)
option(GRAMMAR_SANITIZE "Build with address and undefined-behaviour sanitizers" OFF)
option(GRAMMAR_NATIVE_ARCH "Tune for this machine (-march=native): an opt-in for local benchmarks, never for what ships or CI" OFF)

add_compile_options(-Wall -Wextra -Wpedantic)
if(GRAMMAR_SANITIZE)
  add_compile_options(-fsanitize=address,undefined -fno-omit-frame-pointer)
  add_link_options(-fsanitize=address,undefined)
endif()
# The fuzz harnesses build the readers alone (plain x86-64, no Ceres), before the CPU baseline.
option(GRAMMAR_FUZZ "Build only the libFuzzer harnesses of native/fuzz (clang, its own build folder)" OFF)
if(GRAMMAR_FUZZ)
  add_subdirectory(native/fuzz)
  return()
endif()
include(cmake/grammar_arch.cmake)  # GRAMMAR_ARCH, the shipped CPU baseline

find_package(Eigen3 3.3 REQUIRED NO_MODULE)
find_package(OpenMP REQUIRED)
include(cmake/grammar_ceres.cmake)  # Ceres, on the system's BLAS (not ATLAS's by name)

add_subdirectory(native)
if(GRAMMAR_BUILD_TESTS)
  enable_testing()
  add_subdirectory(native/tests)
endif()
if(GRAMMAR_BUILD_PYTHON)
  add_subdirectory(python)
endif()
