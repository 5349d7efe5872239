# Ceres, on the system's BLAS: libblas.so.3, whichever Debian alternative provides it (OpenBLAS,
# which install_deps.sh installs, else ATLAS). The sparse Cholesky (CHOLMOD) spends its time there.
# Debian's Ceres names ATLAS's own libf77blas and libatlas in its link interface, and so does
# FindBLAS for SuiteSparse when ATLAS is installed; linked ahead of libblas.so.3, ATLAS's dgemm_
# would serve every caller in the module whatever the alternative says. FindBLAS is held to the
# generic libblas here (unless -DBLA_VENDOR says otherwise) and ATLAS's two libraries are dropped
# from Ceres's interface. (init_terms.h sets OpenBLAS to one thread.)
if(NOT DEFINED BLA_VENDOR)
  set(BLA_VENDOR Generic)
endif()
find_package(Ceres 2.0 REQUIRED)
get_target_property(_grammar_ceres_libs Ceres::ceres INTERFACE_LINK_LIBRARIES)
if(_grammar_ceres_libs)
  list(FILTER _grammar_ceres_libs EXCLUDE REGEX "/lib(f77blas|atlas)\\.so(\\.[0-9]+)*$")
  set_target_properties(Ceres::ceres PROPERTIES INTERFACE_LINK_LIBRARIES "${_grammar_ceres_libs}")
endif()
