# The pybind11 module grammar._native: one binding file per native header, nothing numeric here.
find_package(Python 3.10 REQUIRED COMPONENTS Interpreter Development.Module)
find_package(pybind11 CONFIG REQUIRED)
file(GLOB GRAMMAR_BINDINGS CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/bindings/*.cpp)
pybind11_add_module(_native ${GRAMMAR_BINDINGS})
target_link_libraries(_native PRIVATE grammar_core)
install(TARGETS _native DESTINATION grammar)
# The shipped weights travel with the package (grammar.models_dir() finds them there).
install(FILES ${PROJECT_SOURCE_DIR}/models/grammar.grmw ${PROJECT_SOURCE_DIR}/models/humor.grmw
              ${PROJECT_SOURCE_DIR}/models/pose_prior.grmw ${PROJECT_SOURCE_DIR}/models/lifter.grmw
              ${PROJECT_SOURCE_DIR}/models/lifter_2.grmw
        DESTINATION grammar/models)
# The CPU level it was compiled for (GRAMMAR_MARCH, cmake/grammar_arch.cmake), which grammar/_cpu.py
# checks before the module loads.
file(GENERATE OUTPUT ${CMAKE_CURRENT_BINARY_DIR}/_arch.py CONTENT
     "# Written by python/CMakeLists.txt: the -march grammar._native was compiled for.\nMARCH = \"${GRAMMAR_MARCH}\"\n")
install(FILES ${CMAKE_CURRENT_BINARY_DIR}/_arch.py DESTINATION grammar)
