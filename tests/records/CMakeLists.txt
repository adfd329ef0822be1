# Every tests/records/*.test.cpp joins one executable.
file(GLOB _records_tests CONFIGURE_DEPENDS "${CMAKE_CURRENT_SOURCE_DIR}/*.test.cpp")
failbank_add_test(test_records UNITY SANITIZE_LIGHT SOURCES ${_records_tests})
