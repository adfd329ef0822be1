# Every tests/admit/*.test.cpp joins one executable (files may be added without editing this).
file(GLOB _admit_tests CONFIGURE_DEPENDS "${CMAKE_CURRENT_SOURCE_DIR}/*.test.cpp")
failbank_add_test(test_admit UNITY SANITIZE_LIGHT SOURCES ${_admit_tests})
