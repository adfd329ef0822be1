# The MPI runner (mpi/runner.hpp) under a real mpirun: equality of 1, 2 and 4 ranks with the
# single-process run, a rank killed mid-collection and the rerun, and the Slurm-style slices.
# Skipped, with the reason, when Open MPI or the arena is absent.
find_program(FAILBANK_MPIEXEC NAMES mpirun mpiexec)
find_package(CLI11 CONFIG QUIET)
if(TARGET failbank::mpi AND TARGET failbank::arena AND TARGET CLI11::CLI11 AND FAILBANK_MPIEXEC)
  add_executable(mpi_collect mpi_collect.cpp)
  target_link_libraries(mpi_collect PRIVATE failbank::mpi failbank::arena CLI11::CLI11)
  failbank_target_warnings(mpi_collect)
  failbank_own_target(mpi_collect program)
  # A test driver, optimised as the tests are (FAILBANK_TEST_OPT comes after the programs' level).
  target_compile_options(mpi_collect PRIVATE $<$<CONFIG:Release>:${_failbank_test_opt}>)
  add_test(NAME mpi.runner
    COMMAND bash "${CMAKE_CURRENT_SOURCE_DIR}/run_mpi_tests.sh" "${FAILBANK_MPIEXEC}" "$<TARGET_FILE:mpi_collect>"
            "${CMAKE_CURRENT_BINARY_DIR}/mpi_runs")
  # Labelled slow: the Release flavour runs it; under ASan, Open MPI's own allocations would be
  # reported as leaks by LeakSanitizer.
  set_tests_properties(mpi.runner PROPERTIES TIMEOUT 600 LABELS slow)
else()
  add_test(NAME mpi.runner COMMAND ${CMAKE_COMMAND} -E echo
    "mpi.runner skipped: needs Open MPI (libopenmpi-dev, openmpi-bin: scripts/install-deps.sh) and MuJoCo")
  set_tests_properties(mpi.runner PROPERTIES SKIP_REGULAR_EXPRESSION "skipped")
endif()
