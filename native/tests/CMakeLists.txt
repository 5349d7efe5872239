# One GoogleTest binary per source file: test_NAME.cpp against grammar_core (the shipped float
# library), gradcheck_NAME.cpp against grammar_core_double (the networks in double, for the
# finite-difference checks; see native/CMakeLists.txt).
find_package(GTest REQUIRED)
include(GoogleTest)

function(grammar_add_test name core)
  add_executable(${name} ${name}.cpp)
  target_link_libraries(${name} PRIVATE ${core} GTest::gtest_main)
  target_compile_definitions(${name} PRIVATE
    GRAMMAR_SHARED_DATA="${PROJECT_SOURCE_DIR}/../shared/data"
    GRAMMAR_TEST_DATA="${CMAKE_CURRENT_SOURCE_DIR}/data"
    GRAMMAR_MODELS="${PROJECT_SOURCE_DIR}/models")
  gtest_discover_tests(${name} DISCOVERY_TIMEOUT 60 ${ARGN})
endfunction()

file(GLOB GRAMMAR_TEST_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/test_*.cpp)
foreach(src ${GRAMMAR_TEST_SOURCES})
  get_filename_component(name ${src} NAME_WE)
  grammar_add_test(${name} grammar_core)
endforeach()
file(GLOB GRAMMAR_GRADCHECK_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/gradcheck_*.cpp)
foreach(src ${GRAMMAR_GRADCHECK_SOURCES})
  get_filename_component(name ${src} NAME_WE)
  # Batches of a few columns: OpenMP threads only contend with ctest's parallel jobs (one
  # thread runs gradcheck_model 4x faster on a loaded 2-core machine).
  grammar_add_test(${name} grammar_core_double PROPERTIES ENVIRONMENT OMP_NUM_THREADS=1)
endforeach()
# test_init_terms includes the library's internal Ceres terms (native/src).
target_link_libraries(test_init_terms PRIVATE Ceres::ceres)
