# Every tests/bank/*.test.cpp joins one executable (shares tests/records/test_support.hpp).
file(GLOB _bank_tests CONFIGURE_DEPENDS "${CMAKE_CURRENT_SOURCE_DIR}/*.test.cpp")
failbank_add_test(test_bank UNITY SANITIZE_LIGHT SOURCES ${_bank_tests})
target_include_directories(test_bank PRIVATE "${CMAKE_CURRENT_SOURCE_DIR}/../records")
