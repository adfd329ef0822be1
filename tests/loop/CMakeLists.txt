# Every tests/loop/*.test.cpp joins one executable (files may be added without editing this).
file(GLOB _loop_tests CONFIGURE_DEPENDS "${CMAKE_CURRENT_SOURCE_DIR}/*.test.cpp")
if(_loop_tests)
  failbank_add_test(test_loop SOURCES ${_loop_tests})
endif()
# The loop on the real arena stages (MuJoCo): its own executable, linked to failbank::arena.
if(TARGET failbank::arena)
  failbank_add_test(test_loop_arena SOURCES ${CMAKE_CURRENT_SOURCE_DIR}/arena_loop.arena.cpp LIBS failbank::arena)
  failbank_add_test(test_loop_bank_ablations SOURCES ${CMAKE_CURRENT_SOURCE_DIR}/bank_ablations.arena.cpp LIBS failbank::arena)
  # The collection-mode and accumulated-rounds ablations (loop/collection_ablation.hpp, rounds_ablation.hpp).
  failbank_add_test(test_loop_ablation SOURCES ${CMAKE_CURRENT_SOURCE_DIR}/collection_ablation.arena.cpp
                    ${CMAKE_CURRENT_SOURCE_DIR}/rounds.arena.cpp LIBS failbank::arena)
endif()
