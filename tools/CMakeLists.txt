# The `failbank` command-line tool (CLI11). The target is failbank_cli because `failbank` is the
# library's INTERFACE target; the executable is still called `failbank`.
find_package(CLI11 CONFIG REQUIRED)
add_executable(failbank_cli failbank.cpp)
set_target_properties(failbank_cli PROPERTIES OUTPUT_NAME failbank)
target_link_libraries(failbank_cli PRIVATE failbank::failbank CLI11::CLI11)
failbank_own_target(failbank_cli program SANITIZE_LIGHT)  # its tests run small stores

# A tiny synthetic-store generator for the CLI smoke test (and for trying the tool by hand).
add_executable(failbank_make_synthetic_store make_synthetic_store.cpp)
target_link_libraries(failbank_make_synthetic_store PRIVATE failbank::failbank CLI11::CLI11)
failbank_own_target(failbank_make_synthetic_store program SANITIZE_LIGHT)

if(FAILBANK_BUILD_TESTS)
  add_test(NAME tools.cli_smoke
           COMMAND ${CMAKE_COMMAND}
             -DFAILBANK=$<TARGET_FILE:failbank_cli>
             -DMAKE_STORE=$<TARGET_FILE:failbank_make_synthetic_store>
             -DWORK=${CMAKE_CURRENT_BINARY_DIR}/cli_smoke
             -P ${CMAKE_CURRENT_SOURCE_DIR}/cli_smoke.cmake)
  # Issue 14: no command destroys an input, accepts a damaged bank or takes a bad argument.
  add_test(NAME tools.cli_fail_closed
           COMMAND ${CMAKE_COMMAND}
             -DFAILBANK=$<TARGET_FILE:failbank_cli>
             -DMAKE_STORE=$<TARGET_FILE:failbank_make_synthetic_store>
             -DWORK=${CMAKE_CURRENT_BINARY_DIR}/cli_fail_closed
             -P ${CMAKE_CURRENT_SOURCE_DIR}/cli_fail_closed.cmake)
endif()
