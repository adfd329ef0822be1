failbank_add_test(test_shield_alglib SOURCES ${CMAKE_CURRENT_SOURCE_DIR}/alglib_qp.test.cpp LIBS failbank::alglib)
