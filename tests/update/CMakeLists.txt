# Every tests/update/*.test.cpp joins one executable (files may be added without editing this).
file(GLOB _update_tests CONFIGURE_DEPENDS "${CMAKE_CURRENT_SOURCE_DIR}/*.test.cpp")
if(_update_tests)
  failbank_add_test(test_update UNITY SOURCES ${_update_tests})
endif()
