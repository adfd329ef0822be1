# Numbered examples, one idea each: examples/NN_topic.cpp. Those whose name contains "arena",
# "demo", "loop", "ablation" or "rounds" need failbank::arena; "fcl" needs failbank::fcl; "mpi"
# needs failbank::mpi (Open MPI); "openpi" needs failbank::openpi (Boost.Beast, msgpack-cxx).
find_package(CLI11 CONFIG REQUIRED)
# The examples' command line (cli.hpp: CLI11's names without <CLI/CLI.hpp>): CLI11's parser and
# help formatter compiled once per build tree here, not again in every example's unit. No PCH: a
# target that reuses the programs' PCH is built after it, and the README's demo command
# (`--target 00_demo`) would then compile this unit in series; without, make (-j2) builds it
# beside the PCH. Not in `all` by itself: built when an example in `all` needs it.
add_library(failbank_examples_cli STATIC EXCLUDE_FROM_ALL cli.cpp)
target_link_libraries(failbank_examples_cli PRIVATE CLI11::CLI11)
target_compile_features(failbank_examples_cli PUBLIC cxx_std_20)
failbank_own_target(failbank_examples_cli program HEADER_ONLY NO_PCH)
option(FAILBANK_BUILD_ALL_EXAMPLES
       "Build every example with the default target (otherwise only those the tests run)" OFF)
# The examples ctest runs (below): always built with the tests.
set(_failbank_tested_examples 06_arena_collect 11_point_mass 14_mpi_loop 17_point_mass_study)
file(GLOB _examples RELATIVE "${CMAKE_CURRENT_SOURCE_DIR}" "${CMAKE_CURRENT_SOURCE_DIR}/[0-9][0-9]_*.cpp")
list(SORT _examples)
foreach(_src IN LISTS _examples)
  get_filename_component(_name "${_src}" NAME_WE)
  set(_libs failbank::failbank)
  if(_name MATCHES "arena|demo|loop|ablation|rounds")
    if(NOT TARGET failbank::arena)
      continue()
    endif()
    list(APPEND _libs failbank::arena)
  endif()
  if(_name MATCHES "mpi")
    if(NOT TARGET failbank::mpi)
      continue()
    endif()
    list(APPEND _libs failbank::mpi)
  endif()
  if(_name MATCHES "fcl")
    if(NOT TARGET failbank::fcl)
      continue()
    endif()
    list(APPEND _libs failbank::fcl)
  endif()
  if(_name MATCHES "openpi")
    if(NOT TARGET failbank::openpi)
      continue()
    endif()
    list(APPEND _libs failbank::openpi)
  endif()
  # Only the examples the test suite runs are part of `all` by default (issue 15: the README's test
  # command builds what its tests need); the rest build on request (`--target 00_demo`, as the
  # README's demo command does) or all at once with FAILBANK_BUILD_ALL_EXAMPLES=ON, as .ci/run does.
  if(FAILBANK_BUILD_ALL_EXAMPLES OR (FAILBANK_BUILD_TESTS AND _name IN_LIST _failbank_tested_examples))
    add_executable(${_name} ${_src})
  else()
    add_executable(${_name} EXCLUDE_FROM_ALL ${_src})
  endif()
  target_link_libraries(${_name} PRIVATE ${_libs} failbank_examples_cli)
  if(_name STREQUAL "00_demo")
    # The README's demo command builds it alone: one header-only unit, no shared unit before it.
    failbank_own_target(${_name} program HEADER_ONLY)
  else()
    failbank_own_target(${_name} program)
  endif()
  # Every example takes --help and exits 0 (checked where every example is built).
  if(FAILBANK_BUILD_ALL_EXAMPLES)
    # Exit 0 and a usage text: an example that ignored --help would run its whole job instead.
    add_test(NAME examples.${_name}.help
             COMMAND bash -c "out=$(\"$1\" --help) && grep -qi usage <<< \"$out\"" _ $<TARGET_FILE:${_name}>)
    set_tests_properties(examples.${_name}.help PROPERTIES LABELS example_help TIMEOUT 30)
  endif()
endforeach()

# Issue 12: the second env (a point-mass reacher, no MuJoCo) through all four stages and the
# evaluation in its tiny configuration; --check fails unless the bank has its blobs, the η
# histogram is not degenerate and the guard's verdict matches its limits.
if(FAILBANK_BUILD_TESTS AND TARGET 11_point_mass)
  add_test(NAME examples.11_point_mass
           COMMAND 11_point_mass --tiny --check --out ${CMAKE_CURRENT_BINARY_DIR}/point_mass_run)
endif()
# Issue 18: the study's chain on the point mass in its tiny configuration; --check fails unless the
# replays reproduce the recorded episodes, every triggered record is replayed, the study's guard
# measure reproduces the update's drift and the scaled SHAM adapter reaches the real one's within 1 %.
if(FAILBANK_BUILD_TESTS AND TARGET 17_point_mass_study)
  add_test(NAME examples.17_point_mass_study
           COMMAND 17_point_mass_study --tiny --check --force --out ${CMAKE_CURRENT_BINARY_DIR}/pm_study_run)
endif()
# Issue 15: the examples reach CLI11 through examples/cli.hpp; a refused value, a missing required
# option, excluded options and --help's defaults still come out as CLI11 prints them, with its codes.
if(FAILBANK_BUILD_TESTS AND TARGET 11_point_mass AND TARGET 06_arena_collect)
  add_test(NAME examples.cli
           COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/cli_test.sh $<TARGET_FILE:11_point_mass>
                   $<TARGET_FILE:06_arena_collect>)
  set_tests_properties(examples.cli PROPERTIES TIMEOUT 120)
endif()
# Issue 17: the Slurm recipe's slice / gather commands, without Slurm.
if(FAILBANK_BUILD_TESTS AND TARGET 06_arena_collect)
  add_test(NAME examples.06_arena_collect.slices
           COMMAND bash ${PROJECT_SOURCE_DIR}/tests/collect/run_slices_06.sh $<TARGET_FILE:06_arena_collect>
                   ${CMAKE_CURRENT_BINARY_DIR}/slices_run)
endif()
# Issue 17: a whole round (collect, derive, admit, merge, update, guard, evaluate) at 1, 2 and 4
# ranks: banks, adapters and the evaluation table identical.
if(FAILBANK_BUILD_TESTS AND TARGET 14_mpi_loop AND TARGET mpi_collect)
  add_test(NAME examples.14_mpi_loop
           COMMAND bash ${PROJECT_SOURCE_DIR}/tests/mpi/run_mpi_loop_test.sh ${FAILBANK_MPIEXEC}
                   $<TARGET_FILE:14_mpi_loop> $<TARGET_FILE:mpi_collect> ${CMAKE_CURRENT_BINARY_DIR}/mpi_loop_runs)
  set_tests_properties(examples.14_mpi_loop PROPERTIES TIMEOUT 900 COST 500)  # long: started early
endif()
