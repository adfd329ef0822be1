#pragma once
// A client for openpi's websocket policy server (openpi src/openpi/serving/websocket_policy_server.py
// and packages/openpi-client websocket_client_policy.py), so a served pi0 / pi0.5 drives
// observe-only collection, shield-in-the-loop runs and the paired evaluation.
// Wire protocol: plain WebSocket, no compression, no size limit; right after the upgrade the
// server sends one binary msgpack(metadata) frame; then per request the client sends a binary
// msgpack(obs) and gets a binary msgpack(result) with `actions`; on an exception the server sends
// the traceback as a *text* frame and closes with 1011. `GET /healthz` answers 200 "OK\n".
// Needs Boost.Beast and msgpack-cxx: link failbank::openpi.
//
// Every socket operation runs under a deadline (connect, per request); a fault leaves the client
// closed and throws openpi_error naming the server and the caller's context (e.g. the step).
// Pings are answered inside reads (Beast does this), so a long server step does not time out the
// server's keepalive as long as the client waits in infer().
#include <chrono>
#include <cstdint>
#include <memory>
#include <optional>
#include <string>
#include <string_view>
#include <utility>

#include <boost/asio/connect.hpp>
#include <boost/asio/io_context.hpp>
#include <boost/asio/ip/tcp.hpp>
#include <boost/beast/core.hpp>
#include <boost/beast/http.hpp>
#include <boost/beast/websocket.hpp>
#include <nlohmann/json.hpp>

#include "failbank/core/error.hpp"
#include "failbank/serve/msgpack_numpy.hpp"

namespace failbank::serve {

/// Anything that went wrong talking to the server: the message names the server URL and the
/// context the caller gave (step, request).
class openpi_error : public error {
 public:
  using error::error;
};

/// The server closed the connection (died, or closed after an error frame).
class openpi_connection_error : public openpi_error {
 public:
  using openpi_error::openpi_error;
};

/// A deadline passed (connect or request).
class openpi_timeout : public openpi_error {
 public:
  using openpi_error::openpi_error;
};

/// The server's policy raised: `traceback()` is the text frame it sent before closing with 1011.
class openpi_server_error : public openpi_error {
 public:
  openpi_server_error(const std::string& what, std::string traceback) : openpi_error(what), traceback_(std::move(traceback)) {}
  const std::string& traceback() const noexcept { return traceback_; }

 private:
  std::string traceback_;
};

struct OpenpiClientOptions {
  std::string host = "127.0.0.1";
  std::uint16_t port = 8000;                         ///< openpi's serve_policy.py default
  std::string path = "/";                            ///< any path but /healthz upgrades
  std::optional<std::string> api_key;                ///< sent as `Authorization: Api-Key <key>` when set
  std::chrono::milliseconds connect_timeout{10000};  ///< TCP connect + upgrade + metadata frame
  std::chrono::milliseconds request_timeout{30000};  ///< one infer() round trip
};

namespace detail {
namespace beast = boost::beast;
namespace asio = boost::asio;
using tcp = asio::ip::tcp;

/// Run one async operation on `ioc` under `timeout`. On expiry `cancel()` aborts it and the
/// function returns with timed_out set. Returns the operation's error code.
template <class Start, class Cancel>
boost::system::error_code run_with_deadline(asio::io_context& ioc, Start&& start, Cancel&& cancel, std::chrono::milliseconds timeout,
                                            bool& timed_out) {
  bool done = false;
  boost::system::error_code result;
  start([&](boost::system::error_code ec, auto&&...) {
    result = ec;
    done = true;
  });
  ioc.restart();
  ioc.run_for(timeout);
  timed_out = false;
  if (!done) {
    timed_out = true;
    cancel();
    ioc.restart();
    ioc.run();  // let the aborted handler run so nothing dangles
  }
  return result;
}
}  // namespace detail

/// `GET /healthz` on host:port: true when the server answers 200. Throws openpi_error when it
/// cannot be reached within `timeout`.
inline bool openpi_healthz(const std::string& host, std::uint16_t port, std::chrono::milliseconds timeout = std::chrono::milliseconds(5000)) {
  namespace beast = detail::beast;
  namespace http = beast::http;
  const std::string url = "http://" + host + ":" + std::to_string(port) + "/healthz";
  detail::asio::io_context ioc;
  beast::tcp_stream stream(ioc);
  detail::tcp::resolver resolver(ioc);
  detail::tcp::resolver::results_type endpoints;
  bool timed_out = false;
  auto cancel = [&] {
    resolver.cancel();
    stream.close();
  };
  auto fail = [&](const std::string& what) -> bool { throw openpi_connection_error(url + ": " + what); };
  auto ec = detail::run_with_deadline(
      ioc,
      [&](auto h) {
        resolver.async_resolve(host, std::to_string(port), [&, h](boost::system::error_code e, detail::tcp::resolver::results_type r) mutable {
          endpoints = std::move(r);
          h(e);
        });
      },
      cancel, timeout, timed_out);
  if (timed_out) throw openpi_timeout(url + ": resolve timed out");
  if (ec) return fail("cannot resolve: " + ec.message());
  ec = detail::run_with_deadline(ioc, [&](auto h) { stream.async_connect(endpoints, h); }, cancel, timeout, timed_out);
  if (timed_out) throw openpi_timeout(url + ": connect timed out");
  if (ec) return fail("cannot connect: " + ec.message());
  http::request<http::empty_body> req{http::verb::get, "/healthz", 11};
  req.set(http::field::host, host + ":" + std::to_string(port));
  ec = detail::run_with_deadline(ioc, [&](auto h) { http::async_write(stream, req, h); }, cancel, timeout, timed_out);
  if (timed_out) throw openpi_timeout(url + ": request timed out");
  if (ec) return fail("cannot send: " + ec.message());
  beast::flat_buffer buffer;
  http::response<http::string_body> res;
  ec = detail::run_with_deadline(ioc, [&](auto h) { http::async_read(stream, buffer, res, h); }, cancel, timeout, timed_out);
  if (timed_out) throw openpi_timeout(url + ": response timed out");
  if (ec) return fail("no response: " + ec.message());
  boost::system::error_code ignored;
  stream.socket().shutdown(detail::tcp::socket::shutdown_both, ignored);
  return res.result() == http::status::ok;
}

/// One connection to an openpi policy server. Not thread-safe: one client per worker thread.
class OpenpiClient {
 public:
  /// Connects, upgrades and reads the metadata frame, all within options.connect_timeout.
  explicit OpenpiClient(OpenpiClientOptions options)
      : options_(std::move(options)), ioc_(std::make_unique<detail::asio::io_context>()),
        ws_(std::make_unique<Ws>(*ioc_)) {
    connect();
  }

  OpenpiClient(OpenpiClient&&) noexcept = default;
  OpenpiClient& operator=(OpenpiClient&&) = delete;  // the old stream must go before its io_context

  ~OpenpiClient() { close(); }

  /// "ws://host:port/path".
  std::string url() const { return "ws://" + options_.host + ":" + std::to_string(options_.port) + options_.path; }
  const OpenpiClientOptions& options() const noexcept { return options_; }
  bool is_open() const noexcept { return ws_ && ws_->is_open() && !broken_; }

  /// The server's metadata (ndarrays inside it in metadata_arrays()).
  const nlohmann::json& metadata() const noexcept { return metadata_.values; }
  const std::map<std::string, NdArray>& metadata_arrays() const noexcept { return metadata_.arrays; }

  /// One round trip. `context` goes into every error message (e.g. "episode X step 12").
  Decoded infer(const ObsDict& obs, const std::string& context = "") {
    namespace websocket = detail::beast::websocket;
    if (broken_ || !ws_) fail<openpi_connection_error>(context, "the connection was closed by an earlier error");
    // The request and reply buffers live as long as the client: a fresh ~300 KB buffer per call
    // (two 224×224×3 images) made glibc trim and regrow the heap on every request, ~150 page
    // faults each (benchmarks/serve/RESULTS.md).
    pack_obs_into(obs, send_buf_);
    ws_->binary(true);
    bool timed_out = false;
    auto ec = detail::run_with_deadline(
        *ioc_, [&](auto h) { ws_->async_write(detail::asio::buffer(send_buf_.data(), send_buf_.size()), h); }, [&] { abort_socket(); },
        options_.request_timeout, timed_out);
    if (timed_out) fail<openpi_timeout>(context, "sending the observation timed out after " + ms(options_.request_timeout));
    if (ec) fail_io(context, "sending the observation failed", ec);
    read_buf_.consume(read_buf_.size());
    ec = detail::run_with_deadline(
        *ioc_, [&](auto h) { ws_->async_read(read_buf_, h); }, [&] { abort_socket(); }, options_.request_timeout, timed_out);
    if (timed_out) fail<openpi_timeout>(context, "no reply within the request timeout of " + ms(options_.request_timeout));
    if (ec) fail_io(context, "waiting for the reply failed", ec);
    const std::string_view reply(static_cast<const char*>(read_buf_.data().data()), read_buf_.size());
    if (ws_->got_text()) server_error(context, std::string(reply));
    try {
      return unpack_dict(reply);
    } catch (const format_error& e) {
      broken_ = true;
      abort_socket();
      fail<openpi_error>(context, std::string("malformed reply: ") + e.what());
    }
  }

  /// Close politely (normal closure); never throws.
  void close() noexcept {
    if (!ws_ || broken_ || !ws_->is_open()) {
      abort_socket();
      return;
    }
    try {
      bool timed_out = false;
      detail::run_with_deadline(
          *ioc_, [&](auto h) { ws_->async_close(detail::beast::websocket::close_code::normal, h); }, [&] { abort_socket(); },
          std::chrono::milliseconds(1000), timed_out);
    } catch (...) {
    }
    abort_socket();
    broken_ = true;
  }

 private:
  using Ws = detail::beast::websocket::stream<detail::beast::tcp_stream>;

  static std::string ms(std::chrono::milliseconds t) { return std::to_string(t.count()) + " ms"; }

  template <class E>
  [[noreturn]] void fail(const std::string& context, const std::string& what) {
    broken_ = true;
    throw E(url() + (context.empty() ? "" : ": " + context) + ": " + what);
  }

  void abort_socket() noexcept {
    if (!ws_) return;
    boost::system::error_code ignored;
    auto& sock = detail::beast::get_lowest_layer(*ws_).socket();
    if (sock.is_open()) {
      sock.shutdown(detail::tcp::socket::shutdown_both, ignored);
      sock.close(ignored);
    }
  }

  [[noreturn]] void fail_io(const std::string& context, const std::string& what, boost::system::error_code ec) {
    namespace websocket = detail::beast::websocket;
    if (ec == websocket::error::closed) {
      const auto& r = ws_->reason();
      fail<openpi_connection_error>(context, what + ": the server closed the connection (code " + std::to_string(r.code) +
                                                 (r.reason.empty() ? "" : ", \"" + std::string(r.reason.c_str()) + "\"") + ")");
    }
    fail<openpi_connection_error>(context, what + ": connection lost (" + ec.message() + ")");
  }

  // The server sent its traceback as text; it closes with 1011 next. Read that close (briefly)
  // so the message can state the code, then fail.
  [[noreturn]] void server_error(const std::string& context, std::string traceback) {
    detail::beast::flat_buffer b;
    bool timed_out = false;
    const auto ec = detail::run_with_deadline(
        *ioc_, [&](auto h) { ws_->async_read(b, h); }, [&] { abort_socket(); }, std::chrono::milliseconds(2000), timed_out);
    std::string close = "no close frame followed";
    if (ec == detail::beast::websocket::error::closed) close = "closed with code " + std::to_string(ws_->reason().code);
    broken_ = true;
    abort_socket();
    const std::string what = url() + (context.empty() ? "" : ": " + context) + ": the server's policy raised (" + close + "):\n" + traceback;
    throw openpi_server_error(what, std::move(traceback));
  }

  void connect() {
    namespace beast = detail::beast;
    namespace websocket = beast::websocket;
    const auto deadline = std::chrono::steady_clock::now() + options_.connect_timeout;
    auto left = [&] {
      const auto d = std::chrono::duration_cast<std::chrono::milliseconds>(deadline - std::chrono::steady_clock::now());
      return d.count() > 0 ? d : std::chrono::milliseconds(1);
    };
    detail::tcp::resolver resolver(*ioc_);
    detail::tcp::resolver::results_type endpoints;
    bool timed_out = false;
    auto cancel = [&] {
      resolver.cancel();
      abort_socket();
    };
    const std::string ctx = "connect";
    auto ec = detail::run_with_deadline(
        *ioc_,
        [&](auto h) {
          resolver.async_resolve(options_.host, std::to_string(options_.port),
                                 [&, h](boost::system::error_code e, detail::tcp::resolver::results_type r) mutable {
                                   endpoints = std::move(r);
                                   h(e);
                                 });
        },
        cancel, left(), timed_out);
    if (timed_out) fail<openpi_timeout>(ctx, "resolving the host timed out");
    if (ec) fail<openpi_connection_error>(ctx, "cannot resolve the host: " + ec.message());
    ec = detail::run_with_deadline(*ioc_, [&](auto h) { beast::get_lowest_layer(*ws_).async_connect(endpoints, h); }, cancel, left(),
                                   timed_out);
    if (timed_out) fail<openpi_timeout>(ctx, "TCP connect timed out after " + ms(options_.connect_timeout));
    if (ec) fail<openpi_connection_error>(ctx, "cannot connect: " + ec.message());
    // Without TCP_NODELAY, Nagle's algorithm and the peer's delayed ACK stall a large message's
    // last segment by up to 40 ms (Python's asyncio sets it on every TCP transport).
    boost::system::error_code nodelay_ec;
    beast::get_lowest_layer(*ws_).socket().set_option(detail::tcp::no_delay(true), nodelay_ec);
    ws_->read_message_max(0);   // openpi has no message size limit
    ws_->auto_fragment(false);  // one frame per message, as openpi's own client sends
    // A client masks what it sends through this buffer (Beast's default is 4 KiB): small chunks
    // mean hundreds of writes per image pair, each waking the server's event loop.
    ws_->write_buffer_bytes(std::size_t{1} << 20);
    if (options_.api_key) {
      const std::string key = *options_.api_key;
      ws_->set_option(websocket::stream_base::decorator(
          [key](websocket::request_type& req) { req.set(beast::http::field::authorization, "Api-Key " + key); }));
    }
    const std::string host = options_.host + ":" + std::to_string(options_.port);
    ec = detail::run_with_deadline(*ioc_, [&](auto h) { ws_->async_handshake(host, options_.path, h); }, cancel, left(), timed_out);
    if (timed_out) fail<openpi_timeout>(ctx, "the WebSocket upgrade timed out after " + ms(options_.connect_timeout));
    if (ec) fail<openpi_connection_error>(ctx, "the WebSocket upgrade failed: " + ec.message());
    beast::flat_buffer buffer;
    ec = detail::run_with_deadline(*ioc_, [&](auto h) { ws_->async_read(buffer, h); }, cancel, left(), timed_out);
    if (timed_out) fail<openpi_timeout>(ctx, "no metadata frame within " + ms(options_.connect_timeout));
    if (ec) fail_io(ctx, "reading the metadata frame failed", ec);
    const std::string bytes = beast::buffers_to_string(buffer.data());
    if (ws_->got_text()) server_error(ctx, bytes);
    try {
      metadata_ = unpack_dict(bytes);
    } catch (const format_error& e) {
      fail<openpi_error>(ctx, std::string("malformed metadata frame: ") + e.what());
    }
  }

  OpenpiClientOptions options_;
  std::unique_ptr<detail::asio::io_context> ioc_;
  std::unique_ptr<Ws> ws_;
  Decoded metadata_;
  msgpack::sbuffer send_buf_;
  detail::beast::flat_buffer read_buf_;
  bool broken_ = false;
};

}  // namespace failbank::serve
