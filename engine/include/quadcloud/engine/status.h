// Status and StatusOr: how every engine, I/O and proto function reports failure.
//
// A Status carries a code (what kind of failure, which the server maps to an HTTP status in one
// table), the pipeline stage it happened in, and a one-line human-readable message. Library code
// never throws across its public surface and never prints: it returns a Status.
#pragma once

#include <optional>
#include <string>
#include <string_view>
#include <utility>

namespace quadcloud {

enum class StatusCode {
  kOk = 0,
  kInvalidArgument,   // bad options or parameters from the caller (HTTP 400)
  kParseError,        // input bytes are not a valid file of their format (HTTP 400)
  kUnsupported,       // a valid file of a format or variant we do not read (HTTP 415)
  kTooLarge,          // input exceeds a configured limit (HTTP 413)
  kDegenerateInput,   // well-formed input the engine cannot mesh: too few points, flat, ... (HTTP 422)
  kCancelled,         // cancelled through Progress (job state "cancelled")
  kDeadlineExceeded,  // ran past its deadline
  kNotFound,          // a file or resource does not exist
  kIoError,           // the operating system refused a read or write
  kInternal,          // a bug or an invariant violated inside the engine (HTTP 500)
};

// Stable lower_snake name of a code, used in JSON and logs ("parse_error").
std::string_view status_code_name(StatusCode code);

class Status {
 public:
  Status() = default;
  Status(StatusCode code, std::string stage, std::string message)
      : code_(code), stage_(std::move(stage)), message_(std::move(message)) {}

  static Status ok() { return Status(); }

  bool is_ok() const { return code_ == StatusCode::kOk; }
  StatusCode code() const { return code_; }
  const std::string& stage() const { return stage_; }
  const std::string& message() const { return message_; }

  // "stage: message" (or just the message when no stage was set).
  std::string to_string() const;

 private:
  StatusCode code_ = StatusCode::kOk;
  std::string stage_;
  std::string message_;
};

// Either a value or a non-ok Status.
template <typename T>
class StatusOr {
 public:
  StatusOr(Status status) : status_(std::move(status)) {}  // NOLINT: implicit by design
  StatusOr(T value) : value_(std::move(value)) {}           // NOLINT: implicit by design

  bool is_ok() const { return value_.has_value(); }
  const Status& status() const { return status_; }

  T& value() & { return *value_; }
  const T& value() const& { return *value_; }
  T&& value() && { return std::move(*value_); }
  T* operator->() { return &*value_; }
  const T* operator->() const { return &*value_; }
  T& operator*() & { return *value_; }
  const T& operator*() const& { return *value_; }

 private:
  Status status_;  // ok when value_ is set
  std::optional<T> value_;
};

}  // namespace quadcloud

#define QC_CONCAT_INNER_(a, b) a##b
#define QC_CONCAT_(a, b) QC_CONCAT_INNER_(a, b)

// Return the Status of `expr` from the enclosing function if it is not ok.
#define QC_RETURN_IF_ERROR(expr)                      \
  do {                                                \
    ::quadcloud::Status qc_status_ = (expr);          \
    if (!qc_status_.is_ok()) return qc_status_;       \
  } while (0)

// `lhs = value of expr`, or return its Status from the enclosing function.
#define QC_ASSIGN_OR_RETURN(lhs, expr) \
  QC_ASSIGN_OR_RETURN_IMPL_(QC_CONCAT_(qc_statusor_, __LINE__), lhs, expr)
#define QC_ASSIGN_OR_RETURN_IMPL_(tmp, lhs, expr) \
  auto tmp = (expr);                              \
  if (!tmp.is_ok()) return tmp.status();          \
  lhs = std::move(tmp).value()
