# Every tests/loop/*.test.cpp joins one executable (files may be added without editing this).
file(GLOB _loop_tests CONFIGURE_DEPENDS "${CMAKE_CURRENT_SOURCE_DIR}/*.test.cpp")
if(_loop_tests)
  failbank_add_test(test_loop UNITY SANITIZE_LIGHT SEPARATE SOURCES ${_loop_tests})
endif()
# The loop on the real arena stages (MuJoCo), linked to failbank::arena; tiny_arena.hpp holds
# their shared fixtures: the accept / reject / resume paths, the evaluation's CC_init glue, the
# base cache, the bank-variant, collection-mode and accumulated-rounds ablations (examples/paper/)
# and a round whose admission keeps no record. Every tests/loop/*.arena.cpp joins one unity-built
# executable: each file instantiates the whole arena loop stack, so compiling them as one
# translation unit does that once instead of seven times (benchmarks/build/RESULTS.md).
if(TARGET failbank::arena)
  file(GLOB _loop_arena_tests CONFIGURE_DEPENDS "${CMAKE_CURRENT_SOURCE_DIR}/*.arena.cpp")
  failbank_add_test(test_loop_arena UNITY SEPARATE SOURCES ${_loop_arena_tests} LIBS failbank::arena)
endif()
