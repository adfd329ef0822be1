failbank_add_test(test_core UNITY SANITIZE_LIGHT SOURCES rng.test.cpp types.test.cpp error.test.cpp)
