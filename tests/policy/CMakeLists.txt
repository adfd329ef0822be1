# Every tests/policy/*.test.cpp joins one executable. The allocation-counting test lives in its own
# executable because it replaces malloc for the whole program.
file(GLOB _policy_tests CONFIGURE_DEPENDS "${CMAKE_CURRENT_SOURCE_DIR}/*.test.cpp")
failbank_add_test(test_policy UNITY SOURCES ${_policy_tests})
if(EXISTS "${CMAKE_CURRENT_SOURCE_DIR}/no_alloc.cpp")
  failbank_add_test(test_policy_no_alloc SOURCES no_alloc.cpp)
endif()
