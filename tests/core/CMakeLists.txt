failbank_add_test(test_core UNITY SOURCES rng.test.cpp types.test.cpp error.test.cpp)
