// A small blocking HTTP/1.1 client on Beast for the `quadcloud` remote subcommands: one connection
// per request, a timeout on every exchange, uploads streamed from a file, downloads streamed to a
// file, and retries with exponential backoff that honour Retry-After.
#pragma once

#include <cstdint>
#include <functional>
#include <map>
#include <optional>
#include <string>
#include <string_view>

#include "quadcloud/engine/status.h"

namespace quadcloud::cli {

struct ServerUrl {
  std::string host;       // "127.0.0.1"
  uint16_t port = 80;
  std::string base_path;  // "" or "/prefix" (no trailing slash)
};

// "http://HOST[:PORT][/prefix]". kInvalidArgument otherwise (https is not supported).
StatusOr<ServerUrl> parse_server_url(std::string_view url);

struct HttpResult {
  int status = 0;
  std::map<std::string, std::string> headers;  // names lowercased
  std::string body;                            // empty when the body went to a file
  std::string header(const std::string& name) const {
    auto it = headers.find(name);
    return it == headers.end() ? "" : it->second;
  }
};

struct HttpCall {
  std::string method = "GET";
  std::string target;                          // path and query below base_path: "/v1/jobs"
  std::map<std::string, std::string> headers;
  std::string body;                            // sent when upload_path is empty
  std::string upload_path;                     // a file to send as the body
  std::string download_path;                   // a 2xx body goes to this file (written whole, then renamed)
  double timeout_s = 60;                       // whole exchange
};

struct RetryPolicy {
  int attempts = 5;              // total tries
  double initial_backoff_s = 0.5;
  double max_backoff_s = 30;     // also the cap of Retry-After
  // Called before each sleep with the attempt number, the seconds to sleep, and why.
  std::function<void(int, double, const std::string&)> on_retry;
};

class HttpClient {
 public:
  explicit HttpClient(ServerUrl url) : url_(std::move(url)) {}

  // One exchange. kIoError when the server cannot be reached or the connection breaks;
  // kDeadlineExceeded on timeout. Any HTTP status is a success of the exchange.
  StatusOr<HttpResult> send(const HttpCall& call) const;
  // send() again on connection failures and on 502/503/504, sleeping Retry-After or the backoff.
  StatusOr<HttpResult> send_with_retry(const HttpCall& call, const RetryPolicy& policy) const;

  const ServerUrl& url() const { return url_; }

 private:
  ServerUrl url_;
};

// A fresh random Idempotency-Key (UUID v4 form).
std::string new_idempotency_key();

}  // namespace quadcloud::cli
