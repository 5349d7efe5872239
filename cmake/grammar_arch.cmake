# The CPU baseline that every object (library, tests, Python module) is compiled for: one definition.
# GRAMMAR_ARCH is what ships: x86-64-v3 (AVX2, FMA, BMI2; Intel Haswell 2013, AMD Excavator 2015
# and later), so the wheel runs on those CPUs and gives the same floats on each of them. The Python
# package refuses older CPUs by name (python/grammar/_cpu.py). GRAMMAR_NATIVE_ARCH=ON tunes for the
# build machine instead (-march=native, e.g. AVX-512): for local benchmarks only.
set(GRAMMAR_ARCH "x86-64-v3" CACHE STRING "CPU baseline (-march) when GRAMMAR_NATIVE_ARCH is off")
set_property(CACHE GRAMMAR_ARCH PROPERTY STRINGS x86-64 x86-64-v2 x86-64-v3)

if(GRAMMAR_NATIVE_ARCH)
  set(GRAMMAR_MARCH native)
else()
  set(GRAMMAR_MARCH ${GRAMMAR_ARCH})
  # The tests run here: a build machine older than the baseline tests the oldest level it runs.
  if(GRAMMAR_BUILD_TESTS AND NOT CMAKE_CROSSCOMPILING)
    include(CheckCXXSourceRuns)
    set(CMAKE_REQUIRED_QUIET ON)
    check_cxx_source_runs("int main() { return __builtin_cpu_supports(\"${GRAMMAR_ARCH}\") ? 0 : 1; }"
                          GRAMMAR_HOST_RUNS_${GRAMMAR_ARCH})
    if(NOT GRAMMAR_HOST_RUNS_${GRAMMAR_ARCH})
      message(WARNING "This CPU cannot run ${GRAMMAR_ARCH} code; building for x86-64-v2 instead, so "
                      "the tests here do not test the shipped baseline (-DGRAMMAR_ARCH=... to choose)")
      set(GRAMMAR_MARCH x86-64-v2)
    endif()
  endif()
endif()
message(STATUS "GraMMaR: compiling for -march=${GRAMMAR_MARCH}")
add_compile_options(-march=${GRAMMAR_MARCH})
if(NOT GRAMMAR_MARCH MATCHES "^x86-64(-v2)?$")
  # GCC 12 warns falsely about Eigen's AVX2/AVX-512 reductions under -Wall.
  add_compile_options(-Wno-maybe-uninitialized -Wno-uninitialized -Wno-array-bounds)
endif()
# Debian's libceres.a, linked into every binary, is compiled for plain x86-64 (SSE2), where Eigen
# aligns its arrays to 16 bytes; under AVX it would align ours to 32. Eigen's inline allocators and
# fixed-size layouts from both sides then meet in one binary (the linker keeps one copy of each
# inline function), so memory that one side allocated can be freed by the other: a fit with Ceres's
# EIGEN_SPARSE solver aborted with "double free or corruption". One alignment on both sides.
add_compile_definitions(EIGEN_MAX_ALIGN_BYTES=16)
# No contraction of a * b + c into one FMA by the compiler: under gnu++17 GCC contracts wherever it
# sees both operations, so a float depended on which function got inlined where. Moving code
# between files (issue 16) changed the last bit of the root's gradient, and the fits 0.1 mm. Eigen's
# own kernels still use FMA explicitly (pmadd), the same wherever they are inlined.
add_compile_options(-ffp-contract=off)
