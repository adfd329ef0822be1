# Every tests/loop/*.test.cpp joins one executable (files may be added without editing this).
file(GLOB _loop_tests CONFIGURE_DEPENDS "${CMAKE_CURRENT_SOURCE_DIR}/*.test.cpp")
if(_loop_tests)
  failbank_add_test(test_loop SOURCES ${_loop_tests})
endif()
