#pragma once
// failbank version (kept in step with project(VERSION) in CMakeLists.txt).
#define FAILBANK_VERSION_MAJOR 0
#define FAILBANK_VERSION_MINOR 1
#define FAILBANK_VERSION_PATCH 0
namespace failbank {
inline constexpr const char* version_string = "0.1.0";
}  // namespace failbank
