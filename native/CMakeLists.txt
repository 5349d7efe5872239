# The native library: everything numeric, no Python.
#
# grammar_core is what ships: the networks in float (nn::Scalar, nn.h). grammar_core_double, built
# with the tests only, is the same library with GRAMMAR_NN_DOUBLE, the networks in double, for the
# finite-difference tests (native/tests/gradcheck_*.cpp). The sources that never see nn.h are
# compiled once into grammar_common and shared by both; they are built with GRAMMAR_SCALAR_FREE,
# which makes nn.h refuse to be included, so a source that starts to need it must move to
# GRAMMAR_SCALAR_SOURCES.
set(GRAMMAR_SCALAR_SOURCES fit.cpp fit2d.cpp lifter.cpp model.cpp nn.cpp rollout_check.cpp rollout_objective.cpp train.cpp)
list(TRANSFORM GRAMMAR_SCALAR_SOURCES PREPEND ${CMAKE_CURRENT_SOURCE_DIR}/src/)
file(GLOB GRAMMAR_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/src/*.cpp)
set(GRAMMAR_COMMON_SOURCES ${GRAMMAR_SOURCES})
list(REMOVE_ITEM GRAMMAR_COMMON_SOURCES ${GRAMMAR_SCALAR_SOURCES})

add_library(grammar_common OBJECT ${GRAMMAR_COMMON_SOURCES})
target_compile_definitions(grammar_common PRIVATE GRAMMAR_SCALAR_FREE)
target_include_directories(grammar_common PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_link_libraries(grammar_common PUBLIC Eigen3::Eigen OpenMP::OpenMP_CXX PRIVATE Ceres::ceres ${CMAKE_DL_LIBS})

function(grammar_add_core name)
  add_library(${name} STATIC ${GRAMMAR_SCALAR_SOURCES} $<TARGET_OBJECTS:grammar_common>)
  target_include_directories(${name} PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
  target_link_libraries(${name} PUBLIC Eigen3::Eigen OpenMP::OpenMP_CXX PRIVATE Ceres::ceres ${CMAKE_DL_LIBS})
endfunction()

grammar_add_core(grammar_core)
if(GRAMMAR_BUILD_TESTS)
  grammar_add_core(grammar_core_double)
  target_compile_definitions(grammar_core_double PUBLIC GRAMMAR_NN_DOUBLE)
endif()
