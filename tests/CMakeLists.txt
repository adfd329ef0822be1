find_package(Catch2 2 REQUIRED)
include(Catch)

# One Catch2 main, compiled once (the CATCH_CONFIG_MAIN unit alone costs ~20 s).
add_library(failbank_catch_main STATIC main.cpp)
target_link_libraries(failbank_catch_main PUBLIC Catch2::Catch2)
target_compile_features(failbank_catch_main PUBLIC cxx_std_20)
# The test runner's own code needs no more optimisation than the tests (CMake's Release -O3 made
# this unit alone ~28 s).
separate_arguments(_failbank_test_opt UNIX_COMMAND "${FAILBANK_TEST_OPT}")
target_compile_options(failbank_catch_main PRIVATE $<$<CONFIG:Release>:${_failbank_test_opt}>)

# failbank_add_test(<name> [UNITY] [SANITIZE_LIGHT] [SEPARATE] SOURCES a.test.cpp ... [LIBS lib ...])
# One executable per area; every TEST_CASE becomes a ctest entry via catch_discover_tests.
# UNITY compiles the sources as one translation unit (CMake's unity build): files that include the
# same heavy headers then parse and instantiate them once (benchmarks/build/RESULTS.md). Their
# file-local helpers must then have distinct names; FAILBANK_UNITY_TESTS=OFF turns it off.
option(FAILBANK_UNITY_TESTS "Unity-build the test executables marked UNITY" ON)
# SANITIZE_LIGHT: its tests do little arithmetic, so sanitizer builds compile it at
# FAILBANK_SANITIZE_LIGHT_OPT (cmake/failbankBuildSpeed.cmake). SEPARATE: its tests run the data
# path without testing it, so it links the data path compiled once (FAILBANK_SEPARATE_OWN).
function(failbank_add_test name)
  cmake_parse_arguments(ARG "UNITY;SANITIZE_LIGHT;SEPARATE" "" "SOURCES;LIBS" ${ARGN})
  add_executable(${name} ${ARG_SOURCES})
  if(ARG_UNITY AND FAILBANK_UNITY_TESTS)
    set_target_properties(${name} PROPERTIES UNITY_BUILD ON UNITY_BUILD_BATCH_SIZE 0)
  endif()
  target_link_libraries(${name} PRIVATE failbank::failbank failbank_catch_main ${ARG_LIBS})
  target_compile_definitions(${name} PRIVATE
    FAILBANK_TEST_SOURCE_DIR="${PROJECT_SOURCE_DIR}"
    FAILBANK_PYTHON="/usr/bin/python3")
  set(_own "")
  if(ARG_SANITIZE_LIGHT)
    list(APPEND _own SANITIZE_LIGHT)
  endif()
  if(ARG_SEPARATE)
    list(APPEND _own SEPARATE)
  endif()
  failbank_own_target(${name} test ${_own})
  catch_discover_tests(${name} DISCOVERY_MODE PRE_TEST
    PROPERTIES ENVIRONMENT "FAILBANK_TEST_TMP=${CMAKE_CURRENT_BINARY_DIR}/tmp")
endfunction()

# Areas mirror include/failbank/: each keeps its own CMakeLists.txt.
file(GLOB _areas LIST_DIRECTORIES true RELATIVE "${CMAKE_CURRENT_SOURCE_DIR}" "${CMAKE_CURRENT_SOURCE_DIR}/*")
list(SORT _areas)
foreach(_area IN LISTS _areas)
  if(NOT _area STREQUAL "cmake_import" AND EXISTS "${CMAKE_CURRENT_SOURCE_DIR}/${_area}/CMakeLists.txt")
    add_subdirectory(${_area})
  endif()
endforeach()

# A consumer project that does find_package(failbank CONFIG REQUIRED) against the *installed*
# package (nlohmann/json tests/cmake_import style): the build installs into a private prefix and the
# consumer sees only that prefix, so a header missing from install(), or a target that resolves to
# the source tree, fails here. Without an install target, the build-tree export is used instead.
if(FAILBANK_INSTALL)
  set(_failbank_import_prefix "${CMAKE_CURRENT_BINARY_DIR}/cmake_import_prefix")
  add_test(NAME cmake_import.install
    COMMAND ${CMAKE_COMMAND} --install "${PROJECT_BINARY_DIR}" --prefix "${_failbank_import_prefix}")
  set_tests_properties(cmake_import.install PROPERTIES FIXTURES_SETUP cmake_import_inst)
  set(_failbank_import_where "-DCMAKE_PREFIX_PATH=${_failbank_import_prefix}")
else()
  set(_failbank_import_where "-Dfailbank_DIR=${PROJECT_BINARY_DIR}")
endif()
add_test(NAME cmake_import.configure
  COMMAND ${CMAKE_COMMAND} -S "${CMAKE_CURRENT_SOURCE_DIR}/cmake_import"
          -B "${CMAKE_CURRENT_BINARY_DIR}/cmake_import"
          -G "${CMAKE_GENERATOR}" -DCMAKE_BUILD_TYPE=Release ${_failbank_import_where}
          # The consumer is compiled at -O0, not CMake's -O3: it proves the package and the public
          # headers, its run takes a fraction of a second, and its build was the suite's longest
          # test (73 s at -O3, 54 s at -O1).
          "-DCMAKE_CXX_FLAGS_RELEASE=-O0 -DNDEBUG" --fresh)
add_test(NAME cmake_import.build
  COMMAND ${CMAKE_COMMAND} --build "${CMAKE_CURRENT_BINARY_DIR}/cmake_import")
add_test(NAME cmake_import.run COMMAND "${CMAKE_CURRENT_BINARY_DIR}/cmake_import/consumer")
if(FAILBANK_INSTALL)
  set_tests_properties(cmake_import.configure PROPERTIES FIXTURES_REQUIRED cmake_import_inst)
endif()
set_tests_properties(cmake_import.configure PROPERTIES FIXTURES_SETUP cmake_import_cfg)
set_tests_properties(cmake_import.build PROPERTIES FIXTURES_REQUIRED cmake_import_cfg FIXTURES_SETUP cmake_import_bld)
set_tests_properties(cmake_import.run PROPERTIES FIXTURES_REQUIRED cmake_import_bld)
# Labelled package: the consumer is built without sanitizers and by the default compiler in every
# flavour, so .ci/run's sanitizer flavour leaves it to the first one (it was 87 s of that run).
set_tests_properties(cmake_import.configure cmake_import.build cmake_import.run PROPERTIES LABELS package)
if(FAILBANK_INSTALL)
  set_tests_properties(cmake_import.install PROPERTIES LABELS package)
endif()
