# The native library: everything numeric, no Python.
file(GLOB GRAMMAR_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/src/*.cpp)
add_library(grammar_core STATIC ${GRAMMAR_SOURCES})
target_include_directories(grammar_core PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_link_libraries(grammar_core PUBLIC Eigen3::Eigen OpenMP::OpenMP_CXX PRIVATE Ceres::ceres)
