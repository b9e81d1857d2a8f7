#include "http_server.h"

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <boost/beast/http.hpp>
#include <cctype>
#include <charconv>
#include <chrono>
#include <filesystem>
#include <type_traits>
#include <vector>

#include "upload.h"

namespace quadcloud::server {
namespace {

namespace asio = boost::asio;
namespace beast = boost::beast;
namespace http = beast::http;
using tcp = asio::ip::tcp;
using Clock = std::chrono::steady_clock;

constexpr auto kTok = asio::as_tuple(asio::use_awaitable);
constexpr size_t kUploadChunkBytes = 1 << 20;   // handed to the blocking pool at a time
constexpr uint64_t kSmallBodyLimit = 64 * 1024;  // bodies of requests other than uploads

// Run `f` on the blocking pool; the awaiting coroutine resumes on its own executor (its strand).
// The result lives in the awaiting frame, which stays suspended until the pool posts the handler back.
template <class F>
asio::awaitable<std::invoke_result_t<F&>> on_pool(asio::thread_pool& pool, F f) {
  using R = std::invoke_result_t<F&>;
  std::optional<R> result;
  std::exception_ptr error;
  co_await asio::async_initiate<const asio::use_awaitable_t<>&, void()>(
      [&pool, &f, &result, &error](auto handler) {
        asio::post(pool, [&f, &result, &error, handler = std::move(handler)]() mutable {
          try {
            result.emplace(f());
          } catch (...) {
            error = std::current_exception();
          }
          auto executor = asio::get_associated_executor(handler);
          asio::post(executor, std::move(handler));
        });
      },
      asio::use_awaitable);
  if (error) std::rethrow_exception(error);
  co_return std::move(*result);
}

// A response body that is a byte range of an open file, read with pread (Content-Length, Range).
struct FileRangeBody {
  struct value_type {
    int fd = -1;
    uint64_t offset = 0;
    uint64_t length = 0;
  };
  static uint64_t size(const value_type& v) { return v.length; }
  class writer {
   public:
    using const_buffers_type = asio::const_buffer;
    template <bool isRequest, class Fields>
    writer(const http::header<isRequest, Fields>&, const value_type& v) : v_(v) {}
    void init(beast::error_code& ec) { ec = {}; }
    boost::optional<std::pair<const_buffers_type, bool>> get(beast::error_code& ec) {
      ec = {};
      if (pos_ >= v_.length) return boost::none;
      const size_t want = static_cast<size_t>(std::min<uint64_t>(sizeof buf_, v_.length - pos_));
      ssize_t n;
      do {
        n = ::pread(v_.fd, buf_, want, static_cast<off_t>(v_.offset + pos_));
      } while (n < 0 && errno == EINTR);
      if (n <= 0) {
        ec = boost::system::errc::make_error_code(boost::system::errc::io_error);
        return boost::none;
      }
      pos_ += static_cast<uint64_t>(n);
      return std::make_pair(asio::const_buffer(buf_, static_cast<size_t>(n)), pos_ < v_.length);
    }

   private:
    const value_type& v_;
    uint64_t pos_ = 0;
    char buf_[64 * 1024];
  };
};

// "bytes=a-b", "bytes=a-", "bytes=-n" against a file of `size` bytes. nullopt: no usable single
// range (serve the whole file); {size, 0}: unsatisfiable (416).
std::optional<std::pair<uint64_t, uint64_t>> parse_range(std::string_view header, uint64_t size) {
  if (header.rfind("bytes=", 0) != 0) return std::nullopt;
  std::string_view spec = header.substr(6);
  if (spec.find(',') != std::string_view::npos) return std::nullopt;  // several ranges: the whole file
  const size_t dash = spec.find('-');
  if (dash == std::string_view::npos) return std::nullopt;
  auto num = [](std::string_view t, uint64_t* v) {
    if (t.empty()) return false;
    auto [p, ec] = std::from_chars(t.data(), t.data() + t.size(), *v);
    return ec == std::errc() && p == t.data() + t.size();
  };
  uint64_t a = 0, b = 0;
  const std::string_view first = spec.substr(0, dash), last = spec.substr(dash + 1);
  if (first.empty()) {
    if (!num(last, &b) || b == 0) return std::make_pair(size, uint64_t{0});
    b = std::min(b, size);
    return std::make_pair(size - b, b);
  }
  if (!num(first, &a)) return std::nullopt;
  if (a >= size) return std::make_pair(size, uint64_t{0});
  if (last.empty()) return std::make_pair(a, size - a);
  if (!num(last, &b) || b < a) return std::nullopt;
  return std::make_pair(a, std::min(b, size - 1) - a + 1);
}

Clock::duration secs(double s) {
  return std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(s));
}

std::string lower(std::string_view s) {
  std::string out(s);
  for (char& c : out) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  return out;
}

std::string trim(std::string_view s) {
  while (!s.empty() && (s.front() == ' ' || s.front() == '\t')) s.remove_prefix(1);
  while (!s.empty() && (s.back() == ' ' || s.back() == '\t')) s.remove_suffix(1);
  return std::string(s);
}

bool sane_request_id(std::string_view id) {
  if (id.empty() || id.size() > 64) return false;
  for (char c : id) {
    if (!std::isalnum(static_cast<unsigned char>(c)) && c != '-' && c != '_' && c != '.') return false;
  }
  return true;
}

// One connection: read a request, answer it, repeat while keep-alive.
class Session {
 public:
  Session(tcp::socket socket, uint64_t id, const ServerConfig& config, Router& router, JobService& jobs,
          JobStore& store, Metrics& metrics, const Logger& logger, asio::thread_pool& pool, std::atomic<int>& streams)
      : pool_(pool),
        streams_(streams),
        stream_(std::move(socket)),
        id_(id),
        config_(config),
        router_(router),
        jobs_(jobs),
        store_(store),
        metrics_(metrics),
        logger_(logger) {}

  asio::awaitable<void> run();

 private:
  struct Outcome {
    int status = 0;
    std::string route = "unmatched";
    bool keep_alive = false;
  };

  using HeaderParser = http::request_parser<http::empty_body>;

  asio::awaitable<bool> serve_one(bool first);
  // Each returns false when the connection is to be closed (answered already, or unanswerable).
  asio::awaitable<bool> read_header(HeaderParser& parser, bool first, Outcome& outcome);
  void take_header(const http::request_header<>& header, Outcome& outcome);
  asio::awaitable<bool> check_framing(const http::request_header<>& header, Outcome& outcome);
  // Spool the body of POST /v1/jobs to a file under the store's tmp/ (request_.body_file).
  asio::awaitable<bool> read_upload(HeaderParser& header_parser, bool& keep_alive, Outcome& outcome);
  // Read and drop the (at most 64 KiB) body of any other request.
  asio::awaitable<bool> read_small_body(HeaderParser& header_parser, bool& keep_alive, Outcome& outcome);
  asio::awaitable<bool> write_response(HttpResponse& response, bool keep_alive, Outcome& outcome);
  asio::awaitable<bool> write_file(HttpResponse& response, bool keep_alive);
  asio::awaitable<bool> write_head_only(HttpResponse& response, bool keep_alive);
  // Waits until `until` or a change. `changed` is set (and the timer cancelled) on the session's strand
  // by the job manager's watch callback: a change that came while the caller was writing is not lost.
  asio::awaitable<void> wait_for_change(asio::steady_timer& timer, bool& changed, Clock::time_point until);
  asio::awaitable<bool> write_events(HttpResponse& response, bool keep_alive);
  asio::awaitable<bool> write_chunk(std::string_view data);
  asio::awaitable<bool> write_header_chunked(int status, const HttpResponse& response, bool keep_alive);
  asio::awaitable<void> send_error(int status, std::string code, std::string detail, Outcome& outcome);
  void finish_request(const Outcome& outcome);

  template <class Message>
  void add_headers(Message& message, const HttpResponse& response, bool keep_alive) const {
    message.set(http::field::server, "quadcloud");
    message.set("X-Request-Id", request_.request_id);
    for (const auto& [name, value] : response.headers) message.set(name, value);
    message.keep_alive(keep_alive);
  }

  asio::thread_pool& pool_;
  std::atomic<int>& streams_;  // open long-polls and progress streams (the drain waits for them)
  beast::tcp_stream stream_;
  beast::flat_buffer buffer_;
  const uint64_t id_;
  uint64_t requests_ = 0;
  const ServerConfig& config_;
  Router& router_;
  JobService& jobs_;
  JobStore& store_;
  Metrics& metrics_;
  const Logger& logger_;
  HttpRequest request_;
  Clock::time_point request_start_;
  uint64_t bytes_in_ = 0;
};

asio::awaitable<void> Session::run() {
  for (bool first = true;; first = false) {
    const bool again = co_await serve_one(first);
    if (!again) break;
  }
  // Lingering close: stop sending, then read and discard what the client still sends for a moment,
  // so an early answer (413, 503) is not destroyed by a reset before the client reads it.
  beast::error_code ec;
  stream_.socket().shutdown(tcp::socket::shutdown_send, ec);
  if (stream_.socket().is_open()) {
    std::vector<char> sink(16 * 1024);
    size_t discarded = 0;
    stream_.expires_after(std::chrono::seconds(1));
    while (discarded < (4u << 20)) {
      auto [read_ec, n] = co_await stream_.async_read_some(asio::buffer(sink), kTok);
      if (read_ec) break;
      discarded += n;
    }
  }
  stream_.close();
}

void Session::finish_request(const Outcome& outcome) {
  if (outcome.status == 0) return;
  metrics_.count_request(outcome.route, outcome.status);
  const double ms = std::chrono::duration<double, std::milli>(Clock::now() - request_start_).count();
  logger_.info("request", {{"request_id", request_.request_id},
                           {"method", request_.method},
                           {"target", request_.target.substr(0, 200)},
                           {"route", outcome.route},
                           {"status", outcome.status},
                           {"ms", std::round(ms * 10) / 10},
                           {"bytes_in", bytes_in_}});
}

asio::awaitable<void> Session::send_error(int status, std::string code, std::string detail, Outcome& outcome) {
  HttpResponse r = Router::problem(proto::make_problem(status, std::move(code), "", std::move(detail), request_.target));
  r.route = outcome.route;
  co_await write_response(r, false, outcome);
}

asio::awaitable<bool> Session::serve_one(bool first) {
  HeaderParser header_parser;
  header_parser.header_limit(static_cast<uint32_t>(config_.max_header_bytes));
  header_parser.body_limit(static_cast<uint64_t>(config_.max_upload_bytes));
  request_ = HttpRequest{};
  request_.request_id = "c" + std::to_string(id_) + "-" + std::to_string(++requests_);
  bytes_in_ = 0;
  Outcome outcome;

  if (!co_await read_header(header_parser, first, outcome)) co_return false;
  take_header(header_parser.get(), outcome);
  if (!co_await check_framing(header_parser.get(), outcome)) co_return false;
  // RFC 9112 3.2: an HTTP/1.1 request has exactly one Host.
  const size_t hosts = header_parser.get().count(http::field::host);
  if ((header_parser.get().version() >= 11 && hosts == 0) || hosts > 1) {
    co_await send_error(400, "bad_request", hosts ? "more than one Host header" : "HTTP/1.1 request without Host", outcome);
    finish_request(outcome);
    co_return false;
  }

  // Admission before the body: a full queue or a draining server answers now, without reading it.
  if (auto early = router_.admit(request_)) {
    co_await write_response(*early, false, outcome);
    finish_request(outcome);
    co_return false;
  }

  const bool expects_body = !header_parser.is_done();
  const bool is_upload = request_.method == "POST" && split_target(request_.target).first == "/v1/jobs";
  if (expects_body && lower(request_.header("expect")) == "100-continue") {
    static constexpr std::string_view kContinue = "HTTP/1.1 100 Continue\r\n\r\n";
    stream_.expires_after(secs(config_.idle_timeout_s));
    auto [write_ec, n] = co_await asio::async_write(stream_, asio::buffer(kContinue.data(), kContinue.size()), kTok);
    if (write_ec) co_return false;
  }

  bool keep_alive = header_parser.get().keep_alive();
  if (is_upload) {
    if (!co_await read_upload(header_parser, keep_alive, outcome)) co_return false;
  } else if (expects_body) {
    if (!co_await read_small_body(header_parser, keep_alive, outcome)) co_return false;
  }

  HttpResponse response;
  auto handle = [this]() -> HttpResponse {
    try {
      return router_.handle(request_);
    } catch (const std::exception& e) {
      logger_.error("request failed with an exception", {{"request_id", request_.request_id}, {"error", e.what()}});
      return Router::problem(proto::make_problem(500, "internal", "", "the request failed inside the server", ""));
    }
  };
  if (needs_blocking_pool(request_)) {
    response = co_await on_pool(pool_, handle);
  } else {
    response = handle();
  }
  outcome.route = response.route.empty() ? outcome.route : response.route;
  const bool ok = co_await write_response(response, keep_alive, outcome);
  finish_request(outcome);
  co_return ok && outcome.keep_alive;
}

asio::awaitable<bool> Session::read_header(HeaderParser& parser, bool first, Outcome& outcome) {
  // Raw reads, parsed here, so that the header's clock starts at its first byte on every request:
  // the first byte within the keep-alive (or, first, the header) timeout, then the whole header
  // within header_timeout, no single read stalling longer than idle_timeout.
  bool got_bytes = false;
  Clock::time_point deadline = Clock::now() + secs(config_.header_timeout_s);
  request_start_ = Clock::now();
  beast::error_code ec;
  for (;;) {
    if (buffer_.size() > 0) {
      if (!got_bytes) {
        got_bytes = true;
        deadline = Clock::now() + secs(config_.header_timeout_s);
        request_start_ = Clock::now();
      }
      beast::error_code put_ec;
      const size_t used = parser.put(buffer_.data(), put_ec);
      buffer_.consume(used);
      if (put_ec && put_ec != http::error::need_more) {
        ec = put_ec;
        break;
      }
      if (parser.is_header_done()) break;
    }
    Clock::duration budget = got_bytes ? std::min(secs(config_.idle_timeout_s), deadline - Clock::now())
                                       : secs(first ? config_.header_timeout_s : config_.keepalive_timeout_s);
    if (budget <= Clock::duration::zero()) {
      ec = beast::error::timeout;
      break;
    }
    stream_.expires_after(budget);
    auto [read_ec, n] = co_await stream_.async_read_some(buffer_.prepare(16 * 1024), kTok);
    buffer_.commit(n);
    if (read_ec) {
      ec = read_ec == asio::error::eof && got_bytes ? http::error::partial_message : read_ec;
      if (read_ec == asio::error::eof && !got_bytes) ec = http::error::end_of_stream;
      break;
    }
  }
  if (!ec) co_return true;
  const bool vanished = ec == http::error::end_of_stream || ec == asio::error::eof || ec == beast::error::timeout ||
                        ec == asio::error::connection_reset || ec == http::error::partial_message;
  if (vanished) {
    // Idle between requests is normal; a half-sent header is logged. A timed-out stream is already
    // closed, so nothing can be answered.
    if (got_bytes) logger_.warn("request header incomplete", {{"request_id", request_.request_id}, {"error", ec.message()}});
    co_return false;
  }
  if (ec == http::error::body_limit) {
    co_await send_error(413, "too_large",
                        "Content-Length exceeds the upload limit of " + std::to_string(config_.max_upload_bytes) + " bytes",
                        outcome);
  } else if (ec == http::error::header_limit) {
    co_await send_error(431, "header_too_large", "request header exceeds " + std::to_string(config_.max_header_bytes) + " bytes",
                        outcome);
  } else {
    co_await send_error(400, "bad_request", "malformed HTTP request: " + ec.message(), outcome);
  }
  finish_request(outcome);
  co_return false;
}

void Session::take_header(const http::request_header<>& header, Outcome& outcome) {
  request_.method = std::string(header.method_string());
  request_.target = std::string(header.target());
  for (const auto& field : header) {
    std::string name = lower(field.name_string());
    auto [it, inserted] = request_.headers.emplace(name, std::string(field.value()));
    if (!inserted) it->second += ", " + std::string(field.value());
  }
  const std::string client_id = request_.header("x-request-id");
  if (sane_request_id(client_id)) request_.request_id = client_id;
  const std::string path = split_target(request_.target).first;
  for (const RouteInfo& route : Router::routes()) {
    if (route.path == path) outcome.route = route.path;
  }
  if (path.rfind("/v1/jobs/", 0) == 0) outcome.route = "/v1/jobs/{id}";
}

asio::awaitable<bool> Session::check_framing(const http::request_header<>& header, Outcome& outcome) {
  // Framing that Debian's Beast does not reject by itself (request smuggling).
  const bool has_length = header.count(http::field::content_length) > 0;
  const bool has_encoding = header.count(http::field::transfer_encoding) > 0;
  std::string problem;
  if (has_length && has_encoding) {
    problem = "Content-Length together with Transfer-Encoding";
  } else if (has_encoding) {
    std::string codings = lower(request_.header("transfer-encoding"));
    size_t comma = codings.rfind(',');
    if (trim(comma == std::string::npos ? codings : codings.substr(comma + 1)) != "chunked") {
      problem = "Transfer-Encoding must end in chunked";
    }
  }
  if (problem.empty()) co_return true;
  co_await send_error(400, "bad_request", problem, outcome);
  finish_request(outcome);
  co_return false;
}

asio::awaitable<bool> Session::read_upload(HeaderParser& header_parser, bool& keep_alive, Outcome& outcome) {
  // The body goes through a 1 MiB buffer to the UploadSink, which hashes, parses multipart and
  // writes on the blocking pool: this I/O thread only reads the socket.
  http::request_parser<http::buffer_body> parser{std::move(header_parser)};
  parser.body_limit(static_cast<uint64_t>(config_.max_upload_bytes));
  // Lambdas handed to on_pool capture only trivially destructible things (a raw pointer): GCC 12
  // may destroy a by-value argument of a coroutine twice, which a shared_ptr capture does not survive.
  UploadSink* sink = new UploadSink(store_.new_spool_path(), multipart_boundary(request_.header("content-type")), &store_);
  // unlink of a large file can take a while: the sink is destroyed on the pool too.
  auto release_sink = [this, sink]() { return on_pool(pool_, [sink] { delete sink; return 0; }); };
  Status sink_status = co_await on_pool(pool_, [sink] { return sink->open(); });
  std::vector<char> chunk(kUploadChunkBytes);
  size_t filled = 0;
  beast::error_code ec;
  const Clock::time_point deadline = Clock::now() + secs(config_.body_timeout_s);
  while (sink_status.is_ok() && !parser.is_done()) {
    parser.get().body().data = chunk.data() + filled;
    parser.get().body().size = chunk.size() - filled;
    parser.get().body().more = true;
    Clock::duration budget = std::min(secs(config_.idle_timeout_s), deadline - Clock::now());
    if (budget <= Clock::duration::zero()) {
      ec = beast::error::timeout;
      break;
    }
    stream_.expires_after(budget);
    auto [read_ec, n] = co_await http::async_read_some(stream_, buffer_, parser, kTok);
    bytes_in_ += n;
    filled = chunk.size() - parser.get().body().size;
    if (read_ec == http::error::need_buffer) read_ec = {};
    if (read_ec) {
      ec = read_ec;
      break;
    }
    if (filled == chunk.size() || (parser.is_done() && filled > 0)) {
      const std::string_view piece(chunk.data(), filled);
      sink_status = co_await on_pool(pool_, [sink, piece] { return sink->write(piece); });
      filled = 0;
    }
  }
  if (!ec && sink_status.is_ok()) {
    StatusOr<UploadInfo> info = co_await on_pool(pool_, [sink] { return sink->finish(); });
    if (info.is_ok()) {
      request_.upload = std::move(info).value();
      keep_alive = parser.get().keep_alive();
      co_await release_sink();
      co_return true;
    }
    sink_status = info.status();
  }
  const UploadFailure failure = sink->failure();
  co_await release_sink();
  if (!sink_status.is_ok()) {
    // Refused while the body was arriving (bad multipart, two file parts, full disk): answered
    // now, the rest of the body is not read (the lingering close drains a little of it).
    request_.upload_failure = failure;
    request_.upload_error = sink_status;
    HttpResponse response = co_await on_pool(pool_, [this] { return router_.handle(request_); });
    outcome.route = "/v1/jobs";
    co_await write_response(response, false, outcome);
    finish_request(outcome);
    co_return false;
  }
  if (ec == http::error::body_limit) {
    co_await send_error(413, "too_large", "body exceeds the upload limit of " + std::to_string(config_.max_upload_bytes) + " bytes",
                        outcome);
  } else if (ec == http::error::partial_message || ec == http::error::end_of_stream) {
    co_await send_error(400, "bad_request", "the body ended before Content-Length bytes arrived", outcome);
  } else if (ec == beast::error::timeout) {
    logger_.warn("upload timed out", {{"request_id", request_.request_id}, {"bytes_in", bytes_in_}});
    outcome.status = 408;  // for the metrics and the log; the stream is closed, nothing can be sent
  } else if (ec != asio::error::connection_reset) {
    co_await send_error(400, "bad_request", "malformed body: " + ec.message(), outcome);
  }
  finish_request(outcome);
  co_return false;
}

asio::awaitable<bool> Session::read_small_body(HeaderParser& header_parser, bool& keep_alive, Outcome& outcome) {
  http::request_parser<http::string_body> parser{std::move(header_parser)};
  parser.body_limit(kSmallBodyLimit);
  const Clock::time_point deadline = Clock::now() + secs(config_.body_timeout_s);
  while (!parser.is_done()) {
    Clock::duration budget = std::min(secs(config_.idle_timeout_s), deadline - Clock::now());
    if (budget <= Clock::duration::zero()) co_return false;
    stream_.expires_after(budget);
    auto [read_ec, n] = co_await http::async_read_some(stream_, buffer_, parser, kTok);
    bytes_in_ += n;
    if (read_ec == http::error::body_limit) {
      co_await send_error(413, "too_large", "this route takes no body", outcome);
      finish_request(outcome);
      co_return false;
    }
    if (read_ec) co_return false;
  }
  keep_alive = parser.get().keep_alive();
  co_return true;
}

asio::awaitable<void> Session::wait_for_change(asio::steady_timer& timer, bool& changed, Clock::time_point until) {
  if (!changed) {
    timer.expires_at(until);
    auto [ec] = co_await timer.async_wait(kTok);
    (void)ec;  // cancelled = something changed; expired = time is up: the caller looks either way
  }
  changed = false;
}

asio::awaitable<bool> Session::write_response(HttpResponse& response, bool keep_alive, Outcome& outcome) {
  if (response.kind == HttpResponse::Kind::kLongPoll && request_.method != "HEAD") {
    // Wait until the job ends or the wait is over, woken by the job manager on every change of the
    // job (no polling); then answer like a plain GET.
    ++streams_;
    auto timer = std::make_shared<asio::steady_timer>(stream_.get_executor());
    auto executor = stream_.get_executor();
    auto changed = std::make_shared<bool>(false);
    const uint64_t token = jobs_.watch(response.job_id, [timer, changed, executor] {
      asio::post(executor, [timer, changed] {
        *changed = true;
        timer->cancel();
      });
    });
    const Clock::time_point end = Clock::now() + secs(response.wait_s);
    for (;;) {
      std::optional<proto::JobRecord> job = jobs_.get(response.job_id);
      if (!job || proto::is_terminal(job->state) || Clock::now() >= end || jobs_.closing()) break;
      co_await wait_for_change(*timer, *changed, end);
    }
    jobs_.unwatch(token);
    --streams_;
    response = router_.job_status(response.job_id);
  } else if (response.kind == HttpResponse::Kind::kLongPoll) {
    response = router_.job_status(response.job_id);
  }
  outcome.status = response.status;
  outcome.keep_alive = keep_alive;
  if (response.kind == HttpResponse::Kind::kFile) co_return co_await write_file(response, keep_alive);
  if (request_.method == "HEAD") co_return co_await write_head_only(response, keep_alive);
  if (response.kind == HttpResponse::Kind::kEvents) co_return co_await write_events(response, keep_alive);
  http::response<http::string_body> message{static_cast<http::status>(response.status), 11};
  add_headers(message, response, keep_alive);
  message.body() = std::move(response.body);
  message.prepare_payload();
  stream_.expires_after(secs(config_.idle_timeout_s));
  auto [ec, n] = co_await http::async_write(stream_, message, kTok);
  co_return !ec;
}

asio::awaitable<bool> Session::write_head_only(HttpResponse& response, bool keep_alive) {
  // HEAD: the GET's status and header fields, Content-Length of the body it would send, no body.
  http::response<http::empty_body> message{static_cast<http::status>(response.status), 11};
  add_headers(message, response, keep_alive && response.kind != HttpResponse::Kind::kEvents);
  if (response.kind == HttpResponse::Kind::kBody) message.content_length(response.body.size());
  stream_.expires_after(secs(config_.idle_timeout_s));
  auto [ec, n] = co_await http::async_write(stream_, message, kTok);
  co_return !ec && response.kind != HttpResponse::Kind::kEvents;
}

asio::awaitable<bool> Session::write_header_chunked(int status, const HttpResponse& response, bool keep_alive) {
  http::response<http::empty_body> message{static_cast<http::status>(status), 11};
  add_headers(message, response, keep_alive);
  message.chunked(true);
  http::response_serializer<http::empty_body> serializer{message};
  stream_.expires_after(secs(config_.idle_timeout_s));
  auto [ec, n] = co_await http::async_write_header(stream_, serializer, kTok);
  co_return !ec;
}

asio::awaitable<bool> Session::write_chunk(std::string_view data) {
  stream_.expires_after(secs(config_.idle_timeout_s));
  auto [ec, n] = co_await asio::async_write(stream_, http::make_chunk(asio::buffer(data.data(), data.size())), kTok);
  co_return !ec;
}

asio::awaitable<bool> Session::write_file(HttpResponse& response, bool keep_alive) {
  int fd = ::open(response.file_path.c_str(), O_RDONLY | O_CLOEXEC);
  struct stat st {};
  if (fd < 0 || ::fstat(fd, &st) != 0) {
    if (fd >= 0) ::close(fd);
    // The router saw the file a moment ago: gone now means retention (or a DELETE) got there first.
    HttpResponse gone = Router::problem(
        proto::make_problem(410, "expired", "", "the file is no longer available", request_.target));
    Outcome ignored;
    co_return co_await write_response(gone, keep_alive, ignored);
  }
  struct Closer {
    int fd;
    ~Closer() { ::close(fd); }
  } closer{fd};
  const uint64_t size = static_cast<uint64_t>(st.st_size);
  http::response<FileRangeBody> message{static_cast<http::status>(response.status), 11};
  add_headers(message, response, keep_alive);
  message.set(http::field::accept_ranges, "bytes");
  message.body() = FileRangeBody::value_type{fd, 0, size};
  const std::string range = request_.header("range");
  if (!range.empty() && response.status == 200) {
    if (auto r = parse_range(range, size)) {
      if (r->first >= size || r->second == 0) {
        HttpResponse unsatisfiable = Router::problem(
            proto::make_problem(416, "range_not_satisfiable", "", "Range " + range + " is outside the " +
                                std::to_string(size) + " bytes of the file", request_.target));
        unsatisfiable.headers.emplace_back("Content-Range", "bytes */" + std::to_string(size));
        Outcome ignored;
        const bool ok = co_await write_response(unsatisfiable, keep_alive, ignored);
        co_return ok;
      }
      message.result(http::status::partial_content);
      message.set(http::field::content_range, "bytes " + std::to_string(r->first) + "-" +
                                                  std::to_string(r->first + r->second - 1) + "/" + std::to_string(size));
      message.body() = FileRangeBody::value_type{fd, r->first, r->second};
    }
  }
  message.content_length(message.body().length);
  if (request_.method == "HEAD") {
    http::response<http::empty_body> head{message.result(), 11};
    for (const auto& field : message) head.set(field.name_string(), field.value());
    stream_.expires_after(secs(config_.idle_timeout_s));
    auto [ec, n] = co_await http::async_write(stream_, head, kTok);
    co_return !ec;
  }
  http::response_serializer<FileRangeBody> serializer{message};
  while (!serializer.is_done()) {
    stream_.expires_after(secs(config_.idle_timeout_s));
    auto [ec, n] = co_await http::async_write_some(stream_, serializer, kTok);
    if (ec) {
      if (ec == boost::system::errc::io_error) {
        logger_.error("result read failed", {{"request_id", request_.request_id}, {"path", response.file_path}});
      }
      co_return false;  // the client sees fewer than Content-Length bytes, not a silent success
    }
  }
  co_return true;
}

asio::awaitable<bool> Session::write_events(HttpResponse& response, bool keep_alive) {
  if (!co_await write_header_chunked(200, response, keep_alive)) co_return false;
  const bool ndjson = response.ndjson;
  if (!ndjson && !co_await write_chunk("retry: 1000\n\n")) co_return false;
  ++streams_;
  struct Leave {
    std::atomic<int>& n;
    JobService& jobs;
    uint64_t token = 0;
    ~Leave() {
      if (token) jobs.unwatch(token);
      --n;
    }
  } leave{streams_, jobs_};
  auto timer = std::make_shared<asio::steady_timer>(stream_.get_executor());
  auto executor = stream_.get_executor();
  auto changed = std::make_shared<bool>(false);
  leave.token = jobs_.watch(response.job_id, [timer, changed, executor] {
    asio::post(executor, [timer, changed] {
      *changed = true;
      timer->cancel();
    });
  });
  uint64_t last_seq = response.last_event_id;
  bool sent_any = false;
  std::string last_state;
  Clock::time_point last_write = Clock::now();
  for (;;) {
    std::optional<proto::JobRecord> job = jobs_.get(response.job_id);
    if (!job) {
      // Deleted while streaming: end with a message that says so.
      std::string gone = ndjson ? "{\"type\":\"end\",\"state\":\"deleted\"}\n"
                                : "event: end\ndata: {\"state\":\"deleted\"}\n\n";
      co_await write_chunk(gone);
      break;
    }
    const std::string state(proto::job_state_name(job->state));
    if (proto::is_terminal(job->state)) {
      if (!co_await write_chunk(Router::format_event(*job, ndjson, true))) co_return false;
      break;
    }
    if (jobs_.closing()) {
      // The server stops with the job unfinished (requeued on disk): the end message says so.
      if (!co_await write_chunk(Router::format_stop_event(*job, ndjson))) co_return false;
      break;
    }
    if (job->progress.seq > last_seq || (!sent_any && last_seq == 0) || state != last_state) {
      if (!co_await write_chunk(Router::format_event(*job, ndjson, false))) co_return false;
      last_seq = job->progress.seq;
      last_state = state;
      sent_any = true;
      last_write = Clock::now();
    } else if (Clock::now() - last_write >= secs(config_.heartbeat_s)) {
      if (!co_await write_chunk(Router::format_heartbeat(ndjson))) co_return false;
      last_write = Clock::now();
    }
    co_await wait_for_change(*timer, *changed, last_write + secs(config_.heartbeat_s));
  }
  stream_.expires_after(secs(config_.idle_timeout_s));
  auto [ec, n] = co_await asio::async_write(stream_, http::make_chunk_last(), kTok);
  co_return !ec;
}

void log_session_exception(const Logger* logger, std::exception_ptr error) {
  if (!error) return;
  try {
    std::rethrow_exception(error);
  } catch (const std::exception& e) {
    logger->error("session ended by an exception", {{"error", e.what()}});
  } catch (...) {
    logger->error("session ended by an unknown exception");
  }
}

}  // namespace

HttpServer::HttpServer(asio::io_context& io, const ServerConfig& config, Router& router, JobService& jobs,
                       JobStore& store, Metrics& metrics, const Logger& logger)
    : io_(io),
      config_(config),
      router_(router),
      jobs_(jobs),
      store_(store),
      metrics_(metrics),
      logger_(logger),
      acceptor_(io),
      pool_(static_cast<size_t>(std::max(2, config.io_threads))) {}

HttpServer::~HttpServer() {
  pool_.stop();
  pool_.join();
}

Status HttpServer::listen(const std::string& host, uint16_t port) {
  beast::error_code ec;
  auto address = asio::ip::make_address(host == "localhost" ? "127.0.0.1" : host, ec);
  if (ec) return Status(StatusCode::kInvalidArgument, "listen", "bad address '" + host + "': " + ec.message());
  tcp::endpoint endpoint(address, port);
  acceptor_.open(endpoint.protocol(), ec);
  if (!ec) acceptor_.set_option(asio::socket_base::reuse_address(true), ec);
  if (!ec) acceptor_.bind(endpoint, ec);
  if (!ec) acceptor_.listen(asio::socket_base::max_listen_connections, ec);
  if (ec) return Status(StatusCode::kIoError, "listen", host + ":" + std::to_string(port) + ": " + ec.message());
  return Status::ok();
}

tcp::endpoint HttpServer::local_endpoint() const {
  beast::error_code ec;
  return acceptor_.local_endpoint(ec);
}

void HttpServer::start() {
  auto on_done = [this](std::exception_ptr e) { log_session_exception(&logger_, e); };
  asio::co_spawn(acceptor_.get_executor(), accept_loop(), on_done);
}

void HttpServer::stop_accepting() {
  auto close = [this] {
    beast::error_code ec;
    acceptor_.close(ec);
  };
  asio::post(acceptor_.get_executor(), close);
}

asio::awaitable<void> HttpServer::refuse(tcp::socket socket) {
  beast::tcp_stream stream(std::move(socket));
  const std::string body =
      "{\"type\":\"https://quadcloud.dev/problems/too_many_connections\",\"title\":\"Service Unavailable\","
      "\"status\":503,\"detail\":\"too many open connections\",\"instance\":\"\"}\n";
  const std::string refusal =
      "HTTP/1.1 503 Service Unavailable\r\nContent-Type: application/problem+json\r\nRetry-After: 1\r\n"
      "Connection: close\r\nContent-Length: " + std::to_string(body.size()) + "\r\n\r\n" + body;
  stream.expires_after(std::chrono::seconds(2));
  auto [ec, n] = co_await asio::async_write(stream, asio::buffer(refusal), kTok);
  if (ec) logger_.log(LogLevel::kDebug, "refusal not written", {{"error", ec.message()}, {"bytes", n}});
  beast::error_code ignored;
  stream.socket().shutdown(tcp::socket::shutdown_both, ignored);
  metrics_.count_request("refused", 503);
}

asio::awaitable<void> HttpServer::accept_loop() {
  for (;;) {
    auto [ec, socket] = co_await acceptor_.async_accept(asio::make_strand(io_), kTok);
    if (ec) {
      if (ec == asio::error::operation_aborted || !acceptor_.is_open()) co_return;
      logger_.warn("accept failed", {{"error", ec.message()}});
      // Out of file descriptors and the like: back off instead of spinning.
      asio::steady_timer backoff(acceptor_.get_executor(), std::chrono::milliseconds(50));
      co_await backoff.async_wait(kTok);
      continue;
    }
    auto on_done = [this](std::exception_ptr e) { log_session_exception(&logger_, e); };
    // Counted here, before the session starts, so that a burst of accepts cannot overshoot.
    if (connections_.fetch_add(1) >= config_.max_connections) {
      --connections_;
      auto executor = socket.get_executor();
      asio::co_spawn(executor, refuse(std::move(socket)), on_done);
      continue;
    }
    const uint64_t id = next_connection_++;
    auto executor = socket.get_executor();
    asio::co_spawn(executor, session(std::move(socket), id), on_done);
  }
}

asio::awaitable<void> HttpServer::session(tcp::socket socket, uint64_t connection_id) {
  struct Count {
    std::atomic<int>& n;
    ~Count() { --n; }
  } count{connections_};
  beast::error_code ec;
  socket.set_option(tcp::no_delay(true), ec);
  Session s(std::move(socket), connection_id, config_, router_, jobs_, store_, metrics_, logger_, pool_, streams_);
  co_await s.run();
}

}  // namespace quadcloud::server
