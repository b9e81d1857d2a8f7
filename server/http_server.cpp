#include "http_server.h"

#include <fcntl.h>
#include <unistd.h>

#include <boost/beast/http.hpp>
#include <cctype>
#include <chrono>
#include <filesystem>
#include <vector>

namespace quadcloud::server {
namespace {

namespace asio = boost::asio;
namespace beast = boost::beast;
namespace http = beast::http;
using tcp = asio::ip::tcp;
using Clock = std::chrono::steady_clock;

constexpr auto kTok = asio::as_tuple(asio::use_awaitable);
constexpr size_t kChunkBytes = 64 * 1024;
constexpr uint64_t kSmallBodyLimit = 64 * 1024;  // bodies of requests other than uploads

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
  Session(tcp::socket socket, uint64_t id, const ServerConfig& config, Router& router, JobManager& jobs,
          JobStore& store, Metrics& metrics, const Logger& logger)
      : stream_(std::move(socket)),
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

  beast::tcp_stream stream_;
  beast::flat_buffer buffer_;
  const uint64_t id_;
  uint64_t requests_ = 0;
  const ServerConfig& config_;
  Router& router_;
  JobManager& jobs_;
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

  HttpResponse response = router_.handle(request_);
  outcome.route = response.route.empty() ? outcome.route : response.route;
  const bool ok = co_await write_response(response, keep_alive, outcome);
  finish_request(outcome);
  co_return ok && outcome.keep_alive;
}

asio::awaitable<bool> Session::read_header(HeaderParser& parser, bool first, Outcome& outcome) {
  // The first byte within the keep-alive (or header) timeout, then the whole header within
  // header_timeout, no single read stalling longer than idle_timeout.
  bool got_bytes = buffer_.size() > 0;
  Clock::time_point deadline = Clock::now() + secs(config_.header_timeout_s);
  request_start_ = Clock::now();
  beast::error_code ec;
  while (!parser.is_header_done()) {
    Clock::duration budget = got_bytes ? std::min(secs(config_.idle_timeout_s), deadline - Clock::now())
                                       : secs(first ? config_.header_timeout_s : config_.keepalive_timeout_s);
    if (budget <= Clock::duration::zero()) {
      ec = beast::error::timeout;
      break;
    }
    stream_.expires_after(budget);
    auto [read_ec, n] = co_await http::async_read_some(stream_, buffer_, parser, kTok);
    if (!got_bytes && (n > 0 || buffer_.size() > 0)) {
      got_bytes = true;
      deadline = Clock::now() + secs(config_.header_timeout_s);
      request_start_ = Clock::now();
    }
    if (read_ec) {
      ec = read_ec;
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
  const std::string spool = store_.new_spool_path();
  http::request_parser<http::file_body> parser{std::move(header_parser)};
  parser.body_limit(static_cast<uint64_t>(config_.max_upload_bytes));
  beast::error_code ec;
  parser.get().body().open(spool.c_str(), beast::file_mode::write, ec);
  if (ec) {
    co_await send_error(500, "io_error", "cannot spool the upload: " + ec.message(), outcome);
    finish_request(outcome);
    co_return false;
  }
  const Clock::time_point deadline = Clock::now() + secs(config_.body_timeout_s);
  while (!parser.is_done()) {
    Clock::duration budget = std::min(secs(config_.idle_timeout_s), deadline - Clock::now());
    if (budget <= Clock::duration::zero()) {
      ec = beast::error::timeout;
      break;
    }
    stream_.expires_after(budget);
    auto [read_ec, n] = co_await http::async_read_some(stream_, buffer_, parser, kTok);
    bytes_in_ += n;
    if (read_ec) {
      ec = read_ec;
      break;
    }
  }
  parser.get().body().close();
  if (!ec) {
    request_.body_file = spool;
    keep_alive = parser.get().keep_alive();
    co_return true;
  }
  std::error_code fs_ec;
  std::filesystem::remove(spool, fs_ec);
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

asio::awaitable<bool> Session::write_response(HttpResponse& response, bool keep_alive, Outcome& outcome) {
  if (response.kind == HttpResponse::Kind::kLongPoll) {
    // Poll the job until it ends or the wait is over; then answer like a plain GET.
    asio::steady_timer timer(stream_.get_executor());
    const Clock::time_point end = Clock::now() + secs(response.wait_s);
    const std::string job_id = response.job_id;
    for (;;) {
      std::optional<proto::JobRecord> job = jobs_.get(job_id);
      if (!job || proto::is_terminal(job->state) || Clock::now() >= end) break;
      timer.expires_after(std::min(secs(0.05), end - Clock::now()));
      auto [timer_ec] = co_await timer.async_wait(kTok);
      if (timer_ec) break;
    }
    response = router_.job_status(job_id);
  }
  outcome.status = response.status;
  outcome.keep_alive = keep_alive;
  if (response.kind == HttpResponse::Kind::kFile) co_return co_await write_file(response, keep_alive);
  if (response.kind == HttpResponse::Kind::kEvents) co_return co_await write_events(response, keep_alive);
  http::response<http::string_body> message{static_cast<http::status>(response.status), 11};
  add_headers(message, response, keep_alive);
  message.body() = std::move(response.body);
  message.prepare_payload();
  stream_.expires_after(secs(config_.idle_timeout_s));
  auto [ec, n] = co_await http::async_write(stream_, message, kTok);
  co_return !ec;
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
  if (fd < 0) {
    HttpResponse gone = Router::problem(
        proto::make_problem(410, "expired", "", "the file is no longer available", request_.target));
    Outcome ignored;
    co_return co_await write_response(gone, keep_alive, ignored);
  }
  struct Closer {
    int fd;
    ~Closer() { ::close(fd); }
  } closer{fd};
  if (!co_await write_header_chunked(response.status, response, keep_alive)) co_return false;
  std::vector<char> chunk(kChunkBytes);
  for (;;) {
    ssize_t n = ::read(fd, chunk.data(), chunk.size());
    if (n < 0 && errno == EINTR) continue;
    if (n < 0) {
      logger_.error("result read failed", {{"request_id", request_.request_id}, {"path", response.file_path}});
      co_return false;  // the client sees a truncated chunked body, not a silent success
    }
    if (n == 0) break;
    if (!co_await write_chunk(std::string_view(chunk.data(), static_cast<size_t>(n)))) co_return false;
  }
  stream_.expires_after(secs(config_.idle_timeout_s));
  auto [ec, written] = co_await asio::async_write(stream_, http::make_chunk_last(), kTok);
  co_return !ec;
}

asio::awaitable<bool> Session::write_events(HttpResponse& response, bool keep_alive) {
  if (!co_await write_header_chunked(200, response, keep_alive)) co_return false;
  const bool ndjson = response.ndjson;
  if (!ndjson && !co_await write_chunk("retry: 1000\n\n")) co_return false;
  asio::steady_timer timer(stream_.get_executor());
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
    timer.expires_after(std::chrono::milliseconds(100));
    auto [timer_ec] = co_await timer.async_wait(kTok);
    if (timer_ec) co_return false;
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

HttpServer::HttpServer(asio::io_context& io, const ServerConfig& config, Router& router, JobManager& jobs,
                       JobStore& store, Metrics& metrics, const Logger& logger)
    : io_(io),
      config_(config),
      router_(router),
      jobs_(jobs),
      store_(store),
      metrics_(metrics),
      logger_(logger),
      acceptor_(io) {}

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
    if (connections_.load() >= config_.max_connections) {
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
  ++connections_;
  struct Count {
    std::atomic<int>& n;
    ~Count() { --n; }
  } count{connections_};
  beast::error_code ec;
  socket.set_option(tcp::no_delay(true), ec);
  Session s(std::move(socket), connection_id, config_, router_, jobs_, store_, metrics_, logger_);
  co_await s.run();
}

}  // namespace quadcloud::server
