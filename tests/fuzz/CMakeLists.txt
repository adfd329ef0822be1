# libFuzzer targets, one per reader (tests/fuzz/README.md). A separate project, because libFuzzer
# needs clang while the main build uses GCC; scripts/fuzz.sh configures it with clang++:
#   cmake -S tests/fuzz -B build-fuzz -DCMAKE_CXX_COMPILER=clang++ && cmake --build build-fuzz
# tests/CMakeLists.txt also adds this directory to the main build: there it does nothing unless
# FAILBANK_BUILD_FUZZ=ON and the compiler is clang.
cmake_minimum_required(VERSION 3.20)
if(CMAKE_CURRENT_SOURCE_DIR STREQUAL CMAKE_SOURCE_DIR)
  project(failbank_fuzz LANGUAGES CXX)
  find_package(Eigen3 3.3 REQUIRED NO_MODULE)
  find_package(nlohmann_json 3 REQUIRED)
  find_package(OpenSSL REQUIRED)
  add_library(failbank INTERFACE)
  target_include_directories(failbank INTERFACE "${CMAKE_CURRENT_SOURCE_DIR}/../../include")
  target_compile_features(failbank INTERFACE cxx_std_20)
  target_link_libraries(failbank INTERFACE Eigen3::Eigen nlohmann_json::nlohmann_json OpenSSL::Crypto)
  add_library(failbank::failbank ALIAS failbank)
else()
  option(FAILBANK_BUILD_FUZZ "Build the libFuzzer targets (needs clang)" OFF)
  if(NOT FAILBANK_BUILD_FUZZ)
    return()
  endif()
endif()
if(NOT CMAKE_CXX_COMPILER_ID MATCHES "Clang")
  message(WARNING "failbank fuzz targets need clang (libFuzzer); ${CMAKE_CXX_COMPILER_ID} found, targets skipped")
  return()
endif()

set(_fuzz_flags -fsanitize=fuzzer,address,undefined -fno-sanitize-recover=undefined -fno-omit-frame-pointer)
foreach(_t raw_step derived_record episode_files safetensors policy_metadata)
  add_executable(fuzz_${_t} fuzz_${_t}.cpp)
  target_link_libraries(fuzz_${_t} PRIVATE failbank::failbank)
  target_compile_options(fuzz_${_t} PRIVATE ${_fuzz_flags} -Wall -Wextra -Werror)
  target_link_options(fuzz_${_t} PRIVATE ${_fuzz_flags})
endforeach()
# The seed generator is an ordinary program (no libFuzzer main), built on request only.
add_executable(fuzz_make_seeds EXCLUDE_FROM_ALL make_seeds.cpp)
target_link_libraries(fuzz_make_seeds PRIVATE failbank::failbank)
