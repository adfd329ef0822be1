failbank_add_test(test_shield_alloc SOURCES ${CMAKE_CURRENT_SOURCE_DIR}/no_allocation.cpp)
