# libFuzzer harnesses for the file readers (BVH, weight files), built with ASan and UBSan.
# Clang only, in a build folder of its own; scripts/fuzz.sh configures and runs them:
#   CXX=clang++ cmake -S . -B build/fuzz -G Ninja -DGRAMMAR_FUZZ=ON && cmake --build build/fuzz
if(NOT CMAKE_CXX_COMPILER_ID MATCHES "Clang")
  message(FATAL_ERROR "GRAMMAR_FUZZ needs clang (libFuzzer); configure with CXX=clang++, got ${CMAKE_CXX_COMPILER_ID}")
endif()
find_package(Eigen3 3.3 REQUIRED NO_MODULE)

# UBSan reports abort (-fno-sanitize-recover), so libFuzzer records them as crashes.
set(GRAMMAR_FUZZ_FLAGS -g -O1 -fno-omit-frame-pointer -fsanitize=address,undefined -fno-sanitize-recover=all)

# Only the readers and what they need: no Ceres, no OpenMP (forward kinematics runs serially here).
set(src ${PROJECT_SOURCE_DIR}/native/src)
add_library(grammar_fuzz_readers STATIC ${src}/bvh.cpp ${src}/weights.cpp ${src}/rotation.cpp)
target_include_directories(grammar_fuzz_readers PUBLIC ${PROJECT_SOURCE_DIR}/native/include)
target_link_libraries(grammar_fuzz_readers PUBLIC Eigen3::Eigen)
target_compile_options(grammar_fuzz_readers PRIVATE ${GRAMMAR_FUZZ_FLAGS} -fsanitize=fuzzer-no-link
                       -Wno-unknown-pragmas -Wno-unused-variable)  # OpenMP pragmas and their if() flags

foreach(target fuzz_bvh fuzz_weights)
  add_executable(${target} ${target}.cpp)
  target_link_libraries(${target} PRIVATE grammar_fuzz_readers)
  target_compile_options(${target} PRIVATE ${GRAMMAR_FUZZ_FLAGS} -fsanitize=fuzzer)
  target_link_options(${target} PRIVATE -fsanitize=fuzzer,address,undefined)
endforeach()
