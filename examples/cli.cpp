// CLI11 for every example, compiled once per build tree (examples/cli.hpp says why). Each call
// forwards to CLI11's call of the same name with the argument types the example's own code would
// have passed, so the help text, the messages and the exit codes are CLI11's.
#include "cli.hpp"

#include <CLI/CLI.hpp>

#include <deque>
#include <iostream>
#include <utility>

namespace failbank::examples::cli {

Validator::Validator(std::function<std::string(std::string&)> op, std::string description, std::string name)
    : validator_(std::make_shared<const CLI::Validator>(std::move(op), std::move(description), std::move(name))) {}

Validator::Validator(std::shared_ptr<const CLI::Validator> validator) : validator_(std::move(validator)) {}

Validator Range(int min_value, int max_value) {
  return Validator(std::make_shared<const CLI::Validator>(CLI::Range(min_value, max_value)));
}
Validator Range(double min_value, double max_value) {
  return Validator(std::make_shared<const CLI::Validator>(CLI::Range(min_value, max_value)));
}
Validator IsMember(std::initializer_list<const char*> values) {
  // CLI::IsMember(std::initializer_list<T>) is IsMember(std::vector<T>(values)): the same set type.
  return Validator(std::make_shared<const CLI::Validator>(CLI::IsMember(std::vector<const char*>(values))));
}
const Validator PositiveNumber(std::make_shared<const CLI::Validator>(CLI::PositiveNumber));
const Validator NonNegativeNumber(std::make_shared<const CLI::Validator>(CLI::NonNegativeNumber));

Option* Option::check(const Validator& validator) {
  option_->check(validator.cli11());
  return this;
}
Option* Option::required(bool value) {
  option_->required(value);
  return this;
}
Option* Option::expected(int count) {
  option_->expected(count);
  return this;
}
Option* Option::excludes(Option* other) {
  option_->excludes(other->option_);
  return this;
}
std::size_t Option::count() const { return option_->count(); }
Option::operator bool() const { return static_cast<bool>(*option_); }

OptionDefaults* OptionDefaults::always_capture_default(bool value) {
  defaults_->always_capture_default(value);
  return this;
}

struct App::Impl {
  std::unique_ptr<CLI::App> owned;  // the program's App; a subcommand's belongs to its parent
  CLI::App* app = nullptr;
  std::deque<Option> options;  // stable addresses: add_option hands out pointers
  std::vector<std::unique_ptr<App>> subcommands;
  std::optional<cli::OptionDefaults> defaults;

  Option* wrap(CLI::Option* option) { return &options.emplace_back(option); }
};

App::App(std::string description, std::string name) : impl_(std::make_unique<Impl>()) {
  impl_->owned = std::make_unique<CLI::App>(std::move(description), std::move(name));
  impl_->app = impl_->owned.get();
}
App::App(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}
App::~App() = default;

Option* App::add_option(std::string name, int& value, std::string description) {
  return impl_->wrap(impl_->app->add_option(std::move(name), value, std::move(description)));
}
Option* App::add_option(std::string name, std::int64_t& value, std::string description) {
  return impl_->wrap(impl_->app->add_option(std::move(name), value, std::move(description)));
}
Option* App::add_option(std::string name, std::uint64_t& value, std::string description) {
  return impl_->wrap(impl_->app->add_option(std::move(name), value, std::move(description)));
}
Option* App::add_option(std::string name, double& value, std::string description) {
  return impl_->wrap(impl_->app->add_option(std::move(name), value, std::move(description)));
}
Option* App::add_option(std::string name, std::string& value, std::string description) {
  return impl_->wrap(impl_->app->add_option(std::move(name), value, std::move(description)));
}
Option* App::add_option(std::string name, std::filesystem::path& value, std::string description) {
  return impl_->wrap(impl_->app->add_option(std::move(name), value, std::move(description)));
}
Option* App::add_option(std::string name, std::vector<int>& value, std::string description) {
  return impl_->wrap(impl_->app->add_option(std::move(name), value, std::move(description)));
}
Option* App::add_option(std::string name, std::vector<double>& value, std::string description) {
  return impl_->wrap(impl_->app->add_option(std::move(name), value, std::move(description)));
}
Option* App::add_option(std::string name, std::vector<std::string>& value, std::string description) {
  return impl_->wrap(impl_->app->add_option(std::move(name), value, std::move(description)));
}
Option* App::add_flag(std::string name, bool& value, std::string description) {
  return impl_->wrap(impl_->app->add_flag(std::move(name), value, std::move(description)));
}

App* App::add_subcommand(std::string name, std::string description) {
  auto impl = std::make_unique<Impl>();
  impl->app = impl_->app->add_subcommand(std::move(name), std::move(description));
  impl_->subcommands.push_back(std::unique_ptr<App>(new App(std::move(impl))));
  return impl_->subcommands.back().get();
}
App* App::require_subcommand(int count) {
  impl_->app->require_subcommand(count);
  return this;
}
OptionDefaults* App::option_defaults() {
  if (!impl_->defaults) impl_->defaults.emplace(impl_->app->option_defaults());
  return &*impl_->defaults;
}

std::size_t App::count(const std::string& option_name) const { return impl_->app->count(option_name); }
bool App::parsed() const { return impl_->app->parsed(); }

std::optional<int> App::parse_or_exit(int argc, const char* const* argv) {
  // CLI11_PARSE(app, argc, argv), CLI11 2.1.2's App.hpp.
  try {
    impl_->app->parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    return impl_->app->exit(e);
  }
  return std::nullopt;
}

}  // namespace failbank::examples::cli
