// HttpServer: the Beast/Asio listener and sessions (C++20 coroutines).
//
// Per connection, per request: one request_parser with header_limit and body_limit set before the
// header is read (an oversized Content-Length is a 413 before any body byte is read); Content-Length
// together with Transfer-Encoding, or a Transfer-Encoding not ending in chunked, is a 400; the body
// of POST /v1/jobs is spooled to disk; `Expect: 100-continue` is answered; every read and write has
// an inactivity timeout and the header and the body each a total deadline (slowloris). One response
// is in flight per connection (requests are read only after the previous response is written), so
// the write queue is bounded at one message; streamed bodies are written chunk after chunk, each with
// the inactivity timeout, so a client that never reads is dropped.
#pragma once

#include <atomic>
#include <boost/asio.hpp>
#include <boost/beast/core.hpp>
#include <memory>
#include <string>

#include "config.h"
#include "log.h"
#include "metrics.h"
#include "router.h"

namespace quadcloud::server {

class HttpServer {
 public:
  HttpServer(boost::asio::io_context& io, const ServerConfig& config, Router& router, JobService& jobs,
             JobStore& store, Metrics& metrics, const Logger& logger);
  ~HttpServer();

  // Bind and listen; port 0 picks a free port (see local_endpoint()).
  Status listen(const std::string& host, uint16_t port);
  boost::asio::ip::tcp::endpoint local_endpoint() const;
  // Start accepting (on the io_context's threads).
  void start();
  // Close the listening socket; open connections continue.
  void stop_accepting();
  int open_connections() const { return connections_.load(); }
  // Long-polls and progress streams in progress (on shutdown they are ended with a message).
  int open_streams() const { return streams_.load(); }

 private:
  boost::asio::awaitable<void> accept_loop();
  boost::asio::awaitable<void> session(boost::asio::ip::tcp::socket socket, uint64_t connection_id);
  boost::asio::awaitable<void> refuse(boost::asio::ip::tcp::socket socket);

  boost::asio::io_context& io_;
  const ServerConfig& config_;
  Router& router_;
  JobService& jobs_;
  JobStore& store_;
  Metrics& metrics_;
  const Logger& logger_;
  boost::asio::ip::tcp::acceptor acceptor_;
  std::atomic<int> connections_{0};
  std::atomic<int> streams_{0};
  // Disk work of requests (spooling, fsync, rename, conversion, deletion): never on the I/O threads.
  boost::asio::thread_pool pool_;
  std::atomic<uint64_t> next_connection_{1};
};

}  // namespace quadcloud::server
