cmake_minimum_required(VERSION 3.25)
project(failbank VERSION 0.1.0 LANGUAGES C CXX
        DESCRIPTION "FailBank: turn a CBF shield's observe-only feedback into lasting policy improvement")

cmake_policy(SET CMP0077 NEW)
list(APPEND CMAKE_MODULE_PATH "${PROJECT_SOURCE_DIR}/cmake")
include(GNUInstallDirs)
include(CMakePackageConfigHelpers)

if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()

option(FAILBANK_BUILD_TESTS "Build the Catch2 test suite" ${PROJECT_IS_TOP_LEVEL})
option(FAILBANK_BUILD_EXAMPLES "Build the numbered examples and the main demo" ${PROJECT_IS_TOP_LEVEL})
# Benchmarks are opt-in: they are a third of a fresh build's compile time and no test runs them.
# .ci/run builds them (warnings are errors there too); benchmarks/build/RESULTS.md has the figures.
option(FAILBANK_BUILD_BENCHMARKS "Build Google Benchmark programs (not run by ctest)" OFF)
option(FAILBANK_BUILD_TOOLS "Build the failbank command-line tool" ${PROJECT_IS_TOP_LEVEL})
option(FAILBANK_WITH_FCL "Provide the failbank::fcl target (needs libfcl-dev)" ON)
option(FAILBANK_WITH_ALGLIB "Provide the failbank::alglib target (needs libalglib-dev)" ON)
option(FAILBANK_WITH_ARENA "Provide the failbank::arena target (needs libmujoco-dev)" ON)
option(FAILBANK_WITH_OPENPI "Provide the failbank::openpi target (needs libboost-dev, libmsgpack-cxx-dev)" ON)
option(FAILBANK_WERROR "Warnings are errors on our own targets" ${PROJECT_IS_TOP_LEVEL})
option(FAILBANK_SANITIZE "Build tests with AddressSanitizer + UBSan" OFF)
option(FAILBANK_INSTALL "Generate the install target" ${PROJECT_IS_TOP_LEVEL})

include(failbankWarnings)   # failbank_target_warnings(<target>)
include(failbankDeps)       # finds Eigen, nlohmann_json, OpenSSL, optional fcl/mujoco
include(failbankBuildSpeed)  # ccache, precompiled headers, -O2 for programs: failbank_own_target()

# ---- core: header-only, policy-agnostic ---------------------------------------------------
add_library(failbank INTERFACE)
add_library(failbank::failbank ALIAS failbank)
target_include_directories(failbank INTERFACE
  $<BUILD_INTERFACE:${PROJECT_SOURCE_DIR}/include>
  $<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}>)
target_compile_features(failbank INTERFACE cxx_std_20)
target_link_libraries(failbank INTERFACE Eigen3::Eigen nlohmann_json::nlohmann_json OpenSSL::Crypto)
set(_failbank_export_targets failbank)

# ---- failbank::fcl: barriers from arbitrary FCL shapes -------------------------------------
if(FAILBANK_WITH_FCL AND FAILBANK_HAVE_FCL)
  add_library(failbank_fcl INTERFACE)
  add_library(failbank::fcl ALIAS failbank_fcl)
  set_target_properties(failbank_fcl PROPERTIES EXPORT_NAME fcl)
  target_link_libraries(failbank_fcl INTERFACE failbank ${FAILBANK_FCL_TARGET})
  list(APPEND _failbank_export_targets failbank_fcl)
endif()

# ---- failbank::alglib: ALGLIB's QP behind the QpSolver concept (shield/alglib_qp.hpp) --------
if(FAILBANK_WITH_ALGLIB AND FAILBANK_HAVE_ALGLIB)
  add_library(failbank_alglib INTERFACE)
  add_library(failbank::alglib ALIAS failbank_alglib)
  set_target_properties(failbank_alglib PROPERTIES EXPORT_NAME alglib)
  target_link_libraries(failbank_alglib INTERFACE failbank ALGLIB::alglib)
  list(APPEND _failbank_export_targets failbank_alglib)
endif()

# ---- failbank::arena: the MuJoCo static-obstacle suite --------------------------------------
if(FAILBANK_WITH_ARENA AND FAILBANK_HAVE_MUJOCO)
  add_library(failbank_arena INTERFACE)
  add_library(failbank::arena ALIAS failbank_arena)
  set_target_properties(failbank_arena PROPERTIES EXPORT_NAME arena)
  target_link_libraries(failbank_arena INTERFACE failbank mujoco::mujoco)
  list(APPEND _failbank_export_targets failbank_arena)
endif()

# ---- failbank::openpi: client for openpi's websocket policy server -----------------------------
if(FAILBANK_WITH_OPENPI AND FAILBANK_HAVE_OPENPI)
  add_library(failbank_openpi INTERFACE)
  add_library(failbank::openpi ALIAS failbank_openpi)
  set_target_properties(failbank_openpi PROPERTIES EXPORT_NAME openpi)
  target_link_libraries(failbank_openpi INTERFACE failbank Boost::headers msgpackc-cxx Threads::Threads)
  list(APPEND _failbank_export_targets failbank_openpi)
endif()

# ---- failbank::mpi: collection and evaluation across MPI ranks (mpi/runner.hpp) --------------
option(FAILBANK_WITH_MPI "Provide the failbank::mpi target (needs libopenmpi-dev)" ON)
if(FAILBANK_WITH_MPI AND FAILBANK_HAVE_MPI)
  add_library(failbank_mpi INTERFACE)
  add_library(failbank::mpi ALIAS failbank_mpi)
  set_target_properties(failbank_mpi PROPERTIES EXPORT_NAME mpi)
  target_link_libraries(failbank_mpi INTERFACE failbank MPI::MPI_CXX Threads::Threads)
  list(APPEND _failbank_export_targets failbank_mpi)
endif()

# ---- subprojects -------------------------------------------------------------------------------
# Each area keeps its own CMakeLists.txt in tests/<area>/, benchmarks/<area>/, so areas can be
# added without touching this file.
# ctest also runs the examples' --help checks of a tree built without the test suite
# (FAILBANK_BUILD_ALL_EXAMPLES, as .ci/run's compile-check tree does).
if(FAILBANK_BUILD_TESTS OR FAILBANK_BUILD_EXAMPLES)
  enable_testing()
endif()
if(FAILBANK_BUILD_TESTS)
  add_subdirectory(tests)
endif()
if(FAILBANK_BUILD_EXAMPLES)
  add_subdirectory(examples)
endif()
if(FAILBANK_BUILD_BENCHMARKS)
  add_subdirectory(benchmarks)
endif()
if(FAILBANK_BUILD_TOOLS AND EXISTS "${PROJECT_SOURCE_DIR}/tools/CMakeLists.txt")
  add_subdirectory(tools)
endif()

# ---- install / export ----------------------------------------------------------------------------
set(FAILBANK_CMAKE_DIR "${CMAKE_INSTALL_DATADIR}/cmake/failbank")
configure_package_config_file(cmake/failbankConfig.cmake.in
  "${PROJECT_BINARY_DIR}/failbankConfig.cmake" INSTALL_DESTINATION "${FAILBANK_CMAKE_DIR}")
write_basic_package_version_file("${PROJECT_BINARY_DIR}/failbankConfigVersion.cmake"
  COMPATIBILITY SameMajorVersion ARCH_INDEPENDENT)
configure_file(cmake/failbank.pc.in "${PROJECT_BINARY_DIR}/failbank.pc" @ONLY)
# Build-tree export so tests/cmake_import can find_package(failbank) against this build.
export(TARGETS ${_failbank_export_targets} NAMESPACE failbank::
  FILE "${PROJECT_BINARY_DIR}/failbankTargets.cmake")
configure_file(cmake/failbankDeps.cmake "${PROJECT_BINARY_DIR}/failbankDeps.cmake" COPYONLY)

if(FAILBANK_INSTALL)
  install(DIRECTORY include/ DESTINATION "${CMAKE_INSTALL_INCLUDEDIR}")
  install(TARGETS ${_failbank_export_targets} EXPORT failbankTargets)
  install(EXPORT failbankTargets NAMESPACE failbank:: DESTINATION "${FAILBANK_CMAKE_DIR}")
  install(FILES "${PROJECT_BINARY_DIR}/failbankConfig.cmake"
                "${PROJECT_BINARY_DIR}/failbankConfigVersion.cmake"
                cmake/failbankDeps.cmake
          DESTINATION "${FAILBANK_CMAKE_DIR}")
  install(FILES "${PROJECT_BINARY_DIR}/failbank.pc" DESTINATION "${CMAKE_INSTALL_DATADIR}/pkgconfig")
endif()
