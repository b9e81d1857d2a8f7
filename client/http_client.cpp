#include "http_client.h"

#include <boost/asio.hpp>
#include <boost/beast/core.hpp>
#include <boost/beast/http.hpp>
#include <charconv>
#include <chrono>
#include <cstdio>
#include <filesystem>
#include <random>
#include <thread>

namespace quadcloud::cli {
namespace {

namespace asio = boost::asio;
namespace beast = boost::beast;
namespace http = beast::http;
using tcp = asio::ip::tcp;

constexpr auto kTok = asio::as_tuple(asio::use_awaitable);

std::string lower(std::string_view s) {
  std::string out(s);
  for (char& c : out) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  return out;
}

struct Exchange {
  const ServerUrl& url;
  const HttpCall& call;
  Status status;
  HttpResult result;
};

template <class Body>
void set_request(http::request<Body>& req, const ServerUrl& url, const HttpCall& call) {
  req.method_string(call.method);
  req.target(url.base_path + call.target);
  req.version(11);
  req.set(http::field::host, url.host + ":" + std::to_string(url.port));
  req.set(http::field::user_agent, "quadcloud-client");
  req.set(http::field::connection, "close");
  for (const auto& [k, v] : call.headers) req.set(k, v);
}

asio::awaitable<void> run_exchange(Exchange& x) {
  auto executor = co_await asio::this_coro::executor;
  tcp::resolver resolver(executor);
  beast::tcp_stream stream(executor);
  stream.expires_after(std::chrono::duration_cast<std::chrono::steady_clock::duration>(
      std::chrono::duration<double>(x.call.timeout_s)));
  auto [resolve_ec, endpoints] = co_await resolver.async_resolve(x.url.host, std::to_string(x.url.port), kTok);
  if (resolve_ec) {
    x.status = Status(StatusCode::kIoError, "http", "cannot resolve " + x.url.host + ": " + resolve_ec.message());
    co_return;
  }
  auto [connect_ec, endpoint] = co_await stream.async_connect(endpoints, kTok);
  if (connect_ec) {
    x.status = Status(StatusCode::kIoError, "http",
                      "cannot connect to " + x.url.host + ":" + std::to_string(x.url.port) + ": " + connect_ec.message());
    co_return;
  }
  beast::error_code ec;
  if (!x.call.upload_path.empty()) {
    http::request<http::file_body> req;
    set_request(req, x.url, x.call);
    req.body().open(x.call.upload_path.c_str(), beast::file_mode::scan, ec);
    if (ec) {
      x.status = Status(StatusCode::kNotFound, "http", "cannot open " + x.call.upload_path + ": " + ec.message());
      co_return;
    }
    req.prepare_payload();
    auto [write_ec, n] = co_await http::async_write(stream, req, kTok);
    ec = write_ec;
  } else {
    http::request<http::string_body> req;
    set_request(req, x.url, x.call);
    req.body() = x.call.body;
    if (!x.call.body.empty() || x.call.method == "POST" || x.call.method == "PUT") req.prepare_payload();
    auto [write_ec, n] = co_await http::async_write(stream, req, kTok);
    ec = write_ec;
  }
  // A server may answer (413, 503) before reading the whole body and close; read the answer anyway.
  beast::flat_buffer buffer;
  http::response_parser<http::empty_body> header_parser;
  header_parser.body_limit(boost::none);
  auto [header_ec, hn] = co_await http::async_read_header(stream, buffer, header_parser, kTok);
  if (header_ec) {
    const beast::error_code& why = ec ? ec : header_ec;
    x.status = Status(why == beast::error::timeout ? StatusCode::kDeadlineExceeded : StatusCode::kIoError, "http",
                      "no response from the server: " + why.message());
    co_return;
  }
  x.result.status = static_cast<int>(header_parser.get().result_int());
  for (const auto& field : header_parser.get()) x.result.headers[lower(field.name_string())] = std::string(field.value());
  const bool to_file = !x.call.download_path.empty() && x.result.status >= 200 && x.result.status < 300;
  if (to_file) {
    const std::string tmp = x.call.download_path + ".part";
    http::response_parser<http::file_body> body_parser{std::move(header_parser)};
    body_parser.get().body().open(tmp.c_str(), beast::file_mode::write, ec);
    if (ec) {
      x.status = Status(StatusCode::kIoError, "http", "cannot create " + tmp + ": " + ec.message());
      co_return;
    }
    auto [read_ec, rn] = co_await http::async_read(stream, buffer, body_parser, kTok);
    body_parser.get().body().close();
    if (read_ec) {
      std::error_code fs_ec;
      std::filesystem::remove(tmp, fs_ec);
      x.status = Status(StatusCode::kIoError, "http", "download broken off: " + read_ec.message());
      co_return;
    }
    std::error_code fs_ec;
    std::filesystem::rename(tmp, x.call.download_path, fs_ec);
    if (fs_ec) x.status = Status(StatusCode::kIoError, "http", "cannot rename " + tmp + ": " + fs_ec.message());
  } else {
    http::response_parser<http::string_body> body_parser{std::move(header_parser)};
    body_parser.body_limit(64u << 20);
    auto [read_ec, rn] = co_await http::async_read(stream, buffer, body_parser, kTok);
    if (read_ec && read_ec != http::error::end_of_stream) {
      x.status = Status(StatusCode::kIoError, "http", "response broken off: " + read_ec.message());
      co_return;
    }
    x.result.body = std::move(body_parser.get().body());
  }
  stream.socket().shutdown(tcp::socket::shutdown_both, ec);
}

}  // namespace

StatusOr<ServerUrl> parse_server_url(std::string_view url) {
  auto bad = [&](const std::string& why) {
    return Status(StatusCode::kInvalidArgument, "url", "--server " + std::string(url) + ": " + why);
  };
  constexpr std::string_view kScheme = "http://";
  if (url.substr(0, kScheme.size()) != kScheme) return bad("wants http://HOST[:PORT]");
  std::string_view rest = url.substr(kScheme.size());
  size_t slash = rest.find('/');
  std::string_view authority = rest.substr(0, slash);
  ServerUrl out;
  if (slash != std::string_view::npos) {
    out.base_path = std::string(rest.substr(slash));
    while (!out.base_path.empty() && out.base_path.back() == '/') out.base_path.pop_back();
  }
  size_t colon = authority.rfind(':');
  if (!authority.empty() && authority.front() == '[') {
    size_t close = authority.find(']');
    if (close == std::string_view::npos) return bad("unclosed [");
    out.host = std::string(authority.substr(1, close - 1));
    colon = authority.find(':', close);
  } else {
    out.host = std::string(authority.substr(0, colon));
  }
  if (out.host.empty()) return bad("no host");
  if (colon != std::string_view::npos) {
    std::string_view port = authority.substr(colon + 1);
    unsigned value = 0;
    auto [ptr, ec] = std::from_chars(port.data(), port.data() + port.size(), value);
    if (ec != std::errc() || ptr != port.data() + port.size() || value == 0 || value > 65535) return bad("bad port");
    out.port = static_cast<uint16_t>(value);
  }
  return out;
}

StatusOr<HttpResult> HttpClient::send(const HttpCall& call) const {
  asio::io_context io;
  Exchange x{url_, call, Status::ok(), {}};
  auto on_done = [&x](std::exception_ptr e) {
    if (!e) return;
    try {
      std::rethrow_exception(e);
    } catch (const std::exception& ex) {
      x.status = Status(StatusCode::kInternal, "http", ex.what());
    }
  };
  asio::co_spawn(io, run_exchange(x), on_done);
  io.run();
  if (!x.status.is_ok()) return x.status;
  return x.result;
}

StatusOr<HttpResult> HttpClient::send_with_retry(const HttpCall& call, const RetryPolicy& policy) const {
  static thread_local std::mt19937_64 rng{std::random_device{}()};
  double backoff = policy.initial_backoff_s;
  for (int attempt = 1;; ++attempt) {
    StatusOr<HttpResult> r = send(call);
    std::string why;
    double sleep_s = backoff;
    if (!r.is_ok()) {
      if (r.status().code() != StatusCode::kIoError && r.status().code() != StatusCode::kDeadlineExceeded) return r;
      why = r.status().message();
    } else if (r->status == 502 || r->status == 503 || r->status == 504) {
      why = "HTTP " + std::to_string(r->status);
      const std::string after = r->header("retry-after");
      double seconds = 0;
      auto [ptr, ec] = std::from_chars(after.data(), after.data() + after.size(), seconds);
      if (!after.empty() && ec == std::errc() && seconds >= 0) sleep_s = seconds;
    } else {
      return r;
    }
    if (attempt >= policy.attempts) return r;
    sleep_s = std::min(sleep_s, policy.max_backoff_s);
    // Jitter (up to +25%) so that many clients do not retry in lockstep.
    sleep_s *= 1.0 + std::uniform_real_distribution<double>(0, 0.25)(rng);
    if (policy.on_retry) policy.on_retry(attempt, sleep_s, why);
    std::this_thread::sleep_for(std::chrono::duration<double>(sleep_s));
    backoff = std::min(backoff * 2, policy.max_backoff_s);
  }
}

std::string new_idempotency_key() {
  std::mt19937_64 rng{std::random_device{}()};
  static constexpr char kHex[] = "0123456789abcdef";
  std::string key;
  for (int i = 0; i < 32; ++i) {
    if (i == 8 || i == 12 || i == 16 || i == 20) key += '-';
    int v = static_cast<int>(rng() & 0xf);
    if (i == 12) v = 4;
    if (i == 16) v = 8 | (v & 3);
    key += kHex[v];
  }
  return key;
}

}  // namespace quadcloud::cli
