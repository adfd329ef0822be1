failbank_add_test(test_core SOURCES rng.test.cpp types.test.cpp error.test.cpp)
