// failbank/core/compilation.hpp: header-only by default, or the data path compiled once.
//
// The library is header-only: include a header and its code is compiled into your unit. The
// data path's large non-template functions (the store reader and writer, the blob store, derive,
// admit, merge, calibration, the held-out batch, the flow-matching loss, the safetensors files, the
// JSON reports) are then compiled again in every unit and every program that uses them, which is
// most of a program's compile time (benchmarks/build/RESULTS.md). A program that is rebuilt often
// can compile them once instead, the way Asio and Beast offer it:
//
//   - define FAILBANK_SEPARATE_COMPILATION for every unit of the program (e.g.
//     target_compile_definitions(app PRIVATE FAILBANK_SEPARATE_COMPILATION));
//   - add one unit of its own that contains only `#include <failbank/src.hpp>`.
//
// With the macro, those functions are declared, not defined, in the headers (FAILBANK_DECL is
// empty and FAILBANK_DEFINITIONS is 0) and failbank/src.hpp's unit defines them (it sets
// FAILBANK_SOURCE), with the bundled defaults' instances (MlpFlowPolicy, its train_base and
// update, ActiveSetQp3<32>). Other templates, and everything your own env, policy and solver
// instantiate, stay in the headers either way. Without the macro nothing changes: FAILBANK_DECL is
// `inline` and every definition is in the header.
//
// A function of the data path is written where it always was, as
//
//   FAILBANK_DECL R f(args)
//   #if FAILBANK_DEFINITIONS
//   { body }
//   #else
//   ;
//   #endif
//
// and a member function as a FAILBANK_DECL declaration in the class with its definition after the
// class, under #if FAILBANK_DEFINITIONS. A class template's default instantiation (the bundled
// policy, BasicMlpFlowPolicy<double>) is compiled once the same way: its heavy members are defined
// after the class (not inline, so an explicit instantiation declaration keeps them out of the
// unit), and
//
//   FAILBANK_EXTERN_TEMPLATE(class BasicMlpFlowPolicy<double>);
//
// is nothing header-only, `extern template` in separate mode and the explicit instantiation in
// failbank/src.hpp's unit. failbank/src.hpp includes every header that has either (ctest
// core.separate_compilation_list checks it).
#pragma once

#define FAILBANK_COMPILATION_HPP_INCLUDED 1

#if defined(FAILBANK_SEPARATE_COMPILATION)
#define FAILBANK_DECL
#if defined(FAILBANK_SOURCE)
#define FAILBANK_DEFINITIONS 1
#define FAILBANK_EXTERN_TEMPLATE(...) template __VA_ARGS__
#else
#define FAILBANK_DEFINITIONS 0
#define FAILBANK_EXTERN_TEMPLATE(...) extern template __VA_ARGS__
#endif
#else
#define FAILBANK_DECL inline
#define FAILBANK_DEFINITIONS 1
#define FAILBANK_EXTERN_TEMPLATE(...) static_assert(true)
#endif
