# Every tests/eval/*.test.cpp joins one executable (files may be added without editing this).
file(GLOB _eval_tests CONFIGURE_DEPENDS "${CMAKE_CURRENT_SOURCE_DIR}/*.test.cpp")
if(_eval_tests)
  failbank_add_test(test_eval UNITY SANITIZE_LIGHT SOURCES ${_eval_tests})
endif()
