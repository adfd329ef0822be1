# Every tests/loop/*.test.cpp joins one executable (files may be added without editing this).
file(GLOB _loop_tests CONFIGURE_DEPENDS "${CMAKE_CURRENT_SOURCE_DIR}/*.test.cpp")
if(_loop_tests)
  failbank_add_test(test_loop SOURCES ${_loop_tests})
endif()
# The loop on the real arena stages (MuJoCo), linked to failbank::arena; tiny_arena.hpp holds
# their shared fixtures.
if(TARGET failbank::arena)
  # The loop's accept / reject / resume paths and the evaluation's CC_init glue.
  failbank_add_test(test_loop_arena SOURCES ${CMAKE_CURRENT_SOURCE_DIR}/arena_loop.arena.cpp
                    ${CMAKE_CURRENT_SOURCE_DIR}/arena_eval.arena.cpp LIBS failbank::arena)
  failbank_add_test(test_loop_bank_ablations SOURCES ${CMAKE_CURRENT_SOURCE_DIR}/bank_ablations.arena.cpp LIBS failbank::arena)
  # The collection-mode and accumulated-rounds ablations (loop/collection_ablation.hpp,
  # rounds_ablation.hpp) and a round whose admission keeps no record.
  failbank_add_test(test_loop_ablation SOURCES ${CMAKE_CURRENT_SOURCE_DIR}/collection_ablation.arena.cpp
                    ${CMAKE_CURRENT_SOURCE_DIR}/rounds.arena.cpp ${CMAKE_CURRENT_SOURCE_DIR}/empty_bank.arena.cpp
                    LIBS failbank::arena)
  # Any other tests/loop/<name>.arena.cpp becomes its own executable test_loop_<name>.
  file(GLOB _loop_arena_extra CONFIGURE_DEPENDS "${CMAKE_CURRENT_SOURCE_DIR}/*.arena.cpp")
  foreach(_src IN LISTS _loop_arena_extra)
    get_filename_component(_file "${_src}" NAME)
    if(_file MATCHES "^(arena_loop|arena_eval|bank_ablations|collection_ablation|rounds|empty_bank)\\.arena\\.cpp$")
      continue()
    endif()
    string(REGEX REPLACE "\\.arena\\.cpp$" "" _stem "${_file}")
    failbank_add_test(test_loop_${_stem} SOURCES ${_src} LIBS failbank::arena)
  endforeach()
endif()
