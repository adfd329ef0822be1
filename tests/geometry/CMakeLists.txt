# The closed-form primitive distances need nothing; the FCL adapter needs failbank::fcl.
file(GLOB _geometry_tests CONFIGURE_DEPENDS "${CMAKE_CURRENT_SOURCE_DIR}/*.test.cpp")
if(TARGET failbank::fcl)
  failbank_add_test(test_geometry UNITY SOURCES ${_geometry_tests} LIBS failbank::fcl)
else()
  list(FILTER _geometry_tests EXCLUDE REGEX "fcl[^/]*\\.test\\.cpp$")
  if(_geometry_tests)
    failbank_add_test(test_geometry UNITY SOURCES ${_geometry_tests})
  endif()
endif()

# The no-heap-allocation proof replaces the global operator new, so it is its own executable.
if(TARGET failbank::fcl)
  failbank_add_test(test_geometry_alloc SOURCES alloc/no_allocation.cpp LIBS failbank::fcl)
endif()
