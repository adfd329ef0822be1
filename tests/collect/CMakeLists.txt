# Generic collection tests (fakes only, no MuJoCo) and, with failbank::arena, the arena end to end.
file(GLOB _collect_tests CONFIGURE_DEPENDS "${CMAKE_CURRENT_SOURCE_DIR}/*.test.cpp")
list(FILTER _collect_tests EXCLUDE REGEX "arena_[^/]*\\.test\\.cpp$")
failbank_add_test(test_collect UNITY SANITIZE_LIGHT SEPARATE SOURCES ${_collect_tests})
if(TARGET failbank::arena AND EXISTS "${CMAKE_CURRENT_SOURCE_DIR}/arena_collect.test.cpp")
  failbank_add_test(test_collect_arena SANITIZE_LIGHT SEPARATE SOURCES arena_collect.test.cpp LIBS failbank::arena)
endif()
