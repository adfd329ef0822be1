// The one Catch2 main for every test executable (linked as failbank_catch_main).
#define CATCH_CONFIG_MAIN
#include <catch2/catch.hpp>
