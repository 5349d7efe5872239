# One GoogleTest binary per source file, registered by grammar_add_test(name).
find_package(GTest REQUIRED)
include(GoogleTest)

function(grammar_add_test name)
  add_executable(${name} ${name}.cpp)
  target_link_libraries(${name} PRIVATE grammar_core GTest::gtest_main)
  target_compile_definitions(${name} PRIVATE
    GRAMMAR_SHARED_DATA="${PROJECT_SOURCE_DIR}/../shared/data"
    GRAMMAR_TEST_DATA="${CMAKE_CURRENT_SOURCE_DIR}/data"
    GRAMMAR_MODELS="${PROJECT_SOURCE_DIR}/models")
  gtest_discover_tests(${name} DISCOVERY_TIMEOUT 60)
endfunction()

file(GLOB GRAMMAR_TEST_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/test_*.cpp)
foreach(src ${GRAMMAR_TEST_SOURCES})
  get_filename_component(name ${src} NAME_WE)
  grammar_add_test(${name})
endforeach()
