# Every tests/shield/*.test.cpp joins one executable (files may be added without editing this).
file(GLOB _shield_tests CONFIGURE_DEPENDS "${CMAKE_CURRENT_SOURCE_DIR}/*.test.cpp")
failbank_add_test(test_shield UNITY SOURCES ${_shield_tests})

# The no-heap-allocation proof replaces the global operator new, so it lives in its own executable.
add_subdirectory(alloc)

# The ALGLIB adapter's agreement tests need failbank::alglib (optional component).
if(TARGET failbank::alglib)
  add_subdirectory(alglib)
endif()
