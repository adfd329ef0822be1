# Build speed for failbank's own targets (tests, examples, tools, benchmarks). Nothing here touches
# the exported INTERFACE targets: a user's project stays header-only and keeps its own flags.
# Measurements and the reasons for each choice: benchmarks/build/RESULTS.md.
#
# - ccache, when installed, wraps every compile (FAILBANK_CCACHE). CCACHE_BASEDIR is the source
#   tree, so two clones of the project share cache entries; the sloppiness settings are the ones
#   ccache's manual asks for with precompiled headers.
# - Precompiled headers (FAILBANK_PCH): the standard library, Eigen, nlohmann/json and the kind's
#   framework (Catch2 for tests, Google Benchmark for benchmarks) are parsed once per build tree
#   into one PCH per kind, which every target of that kind reuses (REUSE_FROM). Only third-party
#   headers go in: a test that forgets to include a failbank header still fails to compile. The
#   programs' PCH has no CLI11: the examples reach it through examples/cli.hpp (compiled once), and
#   a unit that merely includes <CLI/CLI.hpp> still emits its namespace-scope validators (GCC 12
#   -O2: 6.1 s for a unit of that header alone against 2.1 s to parse it), so the PCH would put
#   CLI11's code back into every example; the tools, which use CLI11, include it themselves.
# - Examples and tools are optimised at FAILBANK_PROGRAM_OPT (-O2 by default) in Release builds
#   instead of CMake's -O3: GCC's back end is most of the time of the heavy translation units, and
#   -O2 keeps the arena's numbers bit-identical (no fast-math, no FMA contraction at the baseline
#   x86-64 ISA). Tests are optimised at FAILBANK_TEST_OPT (-O1 by default): a test checks
#   behaviour, not speed, and -O1 takes 16-46 % less compile CPU on most test units
#   (benchmarks/build/RESULTS.md, session 8); the programs users run, and the examples the tests
#   run, stay at -O2. Benchmarks keep -O3, the level their published figures were measured at.
# - Our programs (examples, tools) and the test areas marked SEPARATE (those that run the data
#   path but do not test it: collect, loop, the served arena) are built in the separate-compilation
#   mode users can choose (FAILBANK_SEPARATE_OWN, failbank/core/compilation.hpp): the data path's
#   heavy functions are compiled once per kind and build tree (failbank_src_program,
#   failbank_src_test: one unit each, failbank/src.hpp) instead of once per program. The tests of
#   the data path itself (records, admit, bank, update, ...) stay header-only, the mode every user
#   gets by default, and so does the outside consumer of tests/cmake_import.
option(FAILBANK_CCACHE "Compile our own targets through ccache when it is installed" ON)
option(FAILBANK_PCH "Precompiled headers for our own targets" ON)
set(FAILBANK_PROGRAM_OPT "-O2" CACHE STRING
    "Optimisation flags of examples and tools in Release builds (benchmarks keep -O3)")
set(FAILBANK_TEST_OPT "-O1" CACHE STRING "Optimisation flags of the test programs in Release builds")
option(FAILBANK_SEPARATE_OWN
       "Compile our examples, tools and the SEPARATE test areas with FAILBANK_SEPARATE_COMPILATION" ON)

if(FAILBANK_CCACHE AND NOT CMAKE_CXX_COMPILER_LAUNCHER AND NOT DEFINED ENV{CMAKE_CXX_COMPILER_LAUNCHER})
  find_program(FAILBANK_CCACHE_PROGRAM ccache)
  if(FAILBANK_CCACHE_PROGRAM)
    set(CMAKE_CXX_COMPILER_LAUNCHER
        ${CMAKE_COMMAND} -E env "CCACHE_BASEDIR=${PROJECT_SOURCE_DIR}"
        "CCACHE_SLOPPINESS=pch_defines,time_macros,include_file_mtime,include_file_ctime"
        ${FAILBANK_CCACHE_PROGRAM})
    message(STATUS "failbank: compiling through ${FAILBANK_CCACHE_PROGRAM} (FAILBANK_CCACHE=OFF to disable)")
  endif()
endif()

set(_failbank_pch_common
  <algorithm> <array> <atomic> <chrono> <cmath> <cstddef> <cstdint> <cstdio> <cstdlib> <cstring>
  <filesystem> <fstream> <functional> <iostream> <limits> <map> <memory> <mutex> <numeric>
  <optional> <set> <span> <sstream> <string> <string_view> <system_error> <thread>
  <unordered_map> <utility> <variant> <vector>
  <Eigen/Core> <nlohmann/json.hpp>)

# One PCH per kind, made on first use: an object library of one empty file with the same flags as
# the targets that reuse it (GCC refuses a PCH built with other sanitizer or -m options).
function(_failbank_pch_target kind out)
  set(_t failbank_pch_${kind})
  if(NOT TARGET ${_t})
    set(_src "${PROJECT_BINARY_DIR}/failbank_pch/${kind}.cpp")
    if(NOT EXISTS "${_src}")
      file(WRITE "${_src}" "// Carries the ${kind} precompiled header (cmake/failbankBuildSpeed.cmake).\n")
    endif()
    add_library(${_t} OBJECT "${_src}")
    target_link_libraries(${_t} PRIVATE failbank::failbank)
    set(_headers ${_failbank_pch_common})
    if(kind STREQUAL "test")
      target_link_libraries(${_t} PRIVATE Catch2::Catch2)
      list(APPEND _headers <catch2/catch.hpp>)
    elseif(kind STREQUAL "benchmark")
      target_link_libraries(${_t} PRIVATE benchmark::benchmark)
      list(APPEND _headers <benchmark/benchmark.h>)
    endif()
    target_precompile_headers(${_t} PRIVATE ${_headers})
    _failbank_apply_flags(${_t} ${kind})
  endif()
  set(${out} ${_t} PARENT_SCOPE)
endfunction()

function(_failbank_apply_flags target kind)
  failbank_target_warnings(${target})
  if(kind STREQUAL "test")
    separate_arguments(_opt UNIX_COMMAND "${FAILBANK_TEST_OPT}")
    target_compile_options(${target} PRIVATE $<$<CONFIG:Release>:${_opt}>)
  elseif(NOT kind STREQUAL "benchmark")
    separate_arguments(_opt UNIX_COMMAND "${FAILBANK_PROGRAM_OPT}")
    target_compile_options(${target} PRIVATE $<$<CONFIG:Release>:${_opt}>)
  endif()
endfunction()

# Sanitizer builds: ASan + UBSan code takes 2-3x the compile time at -O1 that it takes at -O0
# (benchmarks/build/RESULTS.md, session 8), but the arena loops, geometry sampling and training run
# many times slower at -O0 (an arena-loop test: 292 s against ~15 s). Targets marked
# SANITIZE_LIGHT (tests and tools whose tests do little arithmetic: stores, admit, bank, CLI) are
# therefore compiled at FAILBANK_SANITIZE_LIGHT_OPT there; the rest keep the build type's level.
set(FAILBANK_SANITIZE_LIGHT_OPT "-O0" CACHE STRING
    "Optimisation flags of SANITIZE_LIGHT targets in FAILBANK_SANITIZE builds (empty: the build type's)")

# One compiled unit of the data path per kind (FAILBANK_SEPARATE_OWN), made on first use: the
# programs' at the programs' level, the tests' at the tests'. Sanitizer builds compile the
# programs' at the SANITIZE_LIGHT level (the tools are light; the examples whose loops compute are
# not built there) and the tests' at the build type's: the arena-loop tests run three rounds of
# derive, admit and merge through it (one took 54 s under ASan with it at -O0, 16 s at -O1:
# benchmarks/build/RESULTS.md, session 10).
function(_failbank_src_target kind out)
  set(_t failbank_src_${kind})
  if(NOT TARGET ${_t})
    set(_src "${PROJECT_BINARY_DIR}/failbank_src/${kind}.cpp")
    if(NOT EXISTS "${_src}")
      file(WRITE "${_src}" "// The data path, compiled once for our ${kind}s (cmake/failbankBuildSpeed.cmake).\n#include <failbank/src.hpp>\n")
    endif()
    add_library(${_t} STATIC "${_src}")
    target_link_libraries(${_t} PUBLIC failbank::failbank)
    target_compile_definitions(${_t} PRIVATE FAILBANK_SEPARATE_COMPILATION)
    _failbank_apply_flags(${_t} ${kind})
    if(kind STREQUAL "program" AND FAILBANK_SANITIZE AND NOT FAILBANK_SANITIZE_LIGHT_OPT STREQUAL "")
      separate_arguments(_light_opt UNIX_COMMAND "${FAILBANK_SANITIZE_LIGHT_OPT}")
      target_compile_options(${_t} PRIVATE ${_light_opt})
    elseif(FAILBANK_PCH)
      if(kind STREQUAL "test")
        target_link_libraries(${_t} PRIVATE Catch2::Catch2)  # the PCH's headers
      endif()
      _failbank_pch_target(${kind} _pch)
      target_precompile_headers(${_t} REUSE_FROM ${_pch})
    endif()
  endif()
  set(${out} ${_t} PARENT_SCOPE)
endfunction()

# failbank_own_target(<target> test|program|benchmark [SANITIZE_LIGHT] [SEPARATE] [HEADER_ONLY]
#                     [NO_PCH]):
# warnings, optimisation level and the kind's precompiled header for one of our own targets;
# programs (unless HEADER_ONLY), and tests marked SEPARATE, are compiled with
# FAILBANK_SEPARATE_COMPILATION against their kind's unit. HEADER_ONLY is for a program that is
# built alone (the README's demo command): make builds a target's dependencies before it, so the
# shared unit would be compiled first, in series, instead of beside the rest of the build. NO_PCH
# is for a support library such a program links (examples/cli.cpp): reusing the PCH would order
# it after the PCH, so it could not be compiled beside it.
function(failbank_own_target target kind)
  cmake_parse_arguments(ARG "SANITIZE_LIGHT;SEPARATE;HEADER_ONLY;NO_PCH" "" "" ${ARGN})
  _failbank_apply_flags(${target} ${kind})
  if(FAILBANK_SEPARATE_OWN AND NOT ARG_HEADER_ONLY AND (kind STREQUAL "program" OR ARG_SEPARATE))
    _failbank_src_target(${kind} _src)
    target_compile_definitions(${target} PRIVATE FAILBANK_SEPARATE_COMPILATION)
    target_link_libraries(${target} PRIVATE ${_src})
  endif()
  set(_light_opt "")
  if(ARG_SANITIZE_LIGHT AND FAILBANK_SANITIZE AND NOT FAILBANK_SANITIZE_LIGHT_OPT STREQUAL "")
    separate_arguments(_light_opt UNIX_COMMAND "${FAILBANK_SANITIZE_LIGHT_OPT}")
    target_compile_options(${target} PRIVATE ${_light_opt})
  endif()
  get_target_property(_opts ${target} COMPILE_OPTIONS)
  # A target with its own -m flags (e.g. -march=native) cannot use the shared PCH, nor one with
  # another optimisation level than the PCH's (GCC refuses a PCH whose __OPTIMIZE__ differs).
  if(FAILBANK_PCH AND NOT ARG_NO_PCH AND NOT "${_opts}" MATCHES "-march=|-mtune=" AND NOT _light_opt)
    _failbank_pch_target(${kind} _pch)
    target_precompile_headers(${target} REUSE_FROM ${_pch})
  endif()
endfunction()
