// The examples' command line: CLI11's names (App, add_option, add_flag, check, Range, IsMember,
// required, subcommands, ...) behind a header that does not include <CLI/CLI.hpp>. Debian's
// CLI11 (2.1.2) defines every App, Option and Formatter member inline, and App's vtable pulls the
// whole parser and help formatter into each unit that constructs an App: 9-13 s of every
// example's compile at -O2 (11_point_mass, GCC 12: 35.8 s with CLI11, 26.5 s without it). Here
// CLI11 is compiled once per build tree, in examples/cli.cpp (the failbank_examples_cli library
// every example links), and an example reads as ordinary CLI11 code:
//
//   namespace cli = failbank::examples::cli;
//   cli::App app{"what this program does"};
//   int offsets = 10;
//   app.add_option("--offsets", offsets, "initial states per task")->check(cli::Range(1, 50));
//   FAILBANK_CLI_PARSE(app, argc, argv);  // CLI11_PARSE: help / errors printed, exit code returned
//
// Every call forwards to the CLI11 call of the same name with the same argument types, so the
// help text, the error messages and the exit codes are CLI11's own. add_option takes the value
// types the examples use (non-template overloads: another type is a compile error naming these).
// Not part of the library: examples only (examples/CMakeLists.txt globs NN_name.cpp).
#pragma once

#include <cstddef>
#include <cstdint>
#include <filesystem>
#include <functional>
#include <initializer_list>
#include <memory>
#include <optional>
#include <string>
#include <vector>

namespace CLI {
class App;
class Option;
class OptionDefaults;
class Validator;
}  // namespace CLI

namespace failbank::examples::cli {

/// CLI::Validator: a check of one value, "" when it passes, else the error text.
class Validator {
 public:
  /// CLI::Validator(op, description, name): `description` is what --help shows after the type.
  Validator(std::function<std::string(std::string&)> op, std::string description, std::string name = "");
  /// Wraps a CLI11 validator (examples/cli.cpp makes Range, IsMember, ... this way).
  explicit Validator(std::shared_ptr<const CLI::Validator> validator);
  const CLI::Validator& cli11() const { return *validator_; }

 private:
  std::shared_ptr<const CLI::Validator> validator_;
};

/// CLI::Range(min, max) for an int or a double option (CLI11's text differs by type: "INT in
/// [1 - 50]" and "Value 0 not in range 1 to 50" for int, "FLOAT" and 6 decimals for double).
Validator Range(int min_value, int max_value);
Validator Range(double min_value, double max_value);
/// CLI::IsMember({"a", "b"}) over string literals.
Validator IsMember(std::initializer_list<const char*> values);
/// CLI::PositiveNumber, CLI::NonNegativeNumber.
extern const Validator PositiveNumber;
extern const Validator NonNegativeNumber;

/// CLI::Option: the handle add_option / add_flag return, owned by its App.
class Option {
 public:
  explicit Option(CLI::Option* option) : option_(option) {}
  Option* check(const Validator& validator);
  Option* required(bool value = true);
  Option* expected(int count);
  Option* excludes(Option* other);
  std::size_t count() const;
  explicit operator bool() const;

 private:
  CLI::Option* option_;
};

/// CLI::OptionDefaults (App::option_defaults()).
class OptionDefaults {
 public:
  explicit OptionDefaults(CLI::OptionDefaults* defaults) : defaults_(defaults) {}
  OptionDefaults* always_capture_default(bool value = true);

 private:
  CLI::OptionDefaults* defaults_;
};

/// CLI::App: the program, or a subcommand of it (add_subcommand; owned by its parent).
class App {
 public:
  explicit App(std::string description = "", std::string name = "");
  ~App();
  App(const App&) = delete;
  App& operator=(const App&) = delete;

  Option* add_option(std::string name, int& value, std::string description = "");
  Option* add_option(std::string name, std::int64_t& value, std::string description = "");
  Option* add_option(std::string name, std::uint64_t& value, std::string description = "");  // and std::size_t
  Option* add_option(std::string name, double& value, std::string description = "");
  Option* add_option(std::string name, std::string& value, std::string description = "");
  Option* add_option(std::string name, std::filesystem::path& value, std::string description = "");
  Option* add_option(std::string name, std::vector<int>& value, std::string description = "");
  Option* add_option(std::string name, std::vector<double>& value, std::string description = "");
  Option* add_option(std::string name, std::vector<std::string>& value, std::string description = "");
  Option* add_flag(std::string name, bool& value, std::string description = "");

  App* add_subcommand(std::string name, std::string description = "");
  App* require_subcommand(int count);
  OptionDefaults* option_defaults();

  /// Times the option was given (CLI::App::count: throws CLI::OptionNotFound for an unknown name).
  std::size_t count(const std::string& option_name) const;
  /// This (sub)command was on the command line.
  bool parsed() const;
  explicit operator bool() const { return parsed(); }

  /// CLI11_PARSE as a call: parses; nullopt when the program goes on, else the exit code after
  /// CLI::App::exit printed the help (stdout, 0) or the error (stderr, CLI11's code).
  std::optional<int> parse_or_exit(int argc, const char* const* argv);

 private:
  struct Impl;
  explicit App(std::unique_ptr<Impl> impl);
  std::unique_ptr<Impl> impl_;
};

}  // namespace failbank::examples::cli

/// CLI11_PARSE(app, argc, argv) for a cli::App: returns from the calling function (main) with the
/// exit code when the command line asked for help or was wrong.
#define FAILBANK_CLI_PARSE(app, argc, argv)                                          \
  do {                                                                               \
    if (const auto failbank_cli_exit_code_ = (app).parse_or_exit((argc), (argv))) \
      return *failbank_cli_exit_code_;                                               \
  } while (false)
