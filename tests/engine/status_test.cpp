#include "quadcloud/engine/status.h"

#include <gtest/gtest.h>

#include "quadcloud/engine/progress.h"

namespace quadcloud {
namespace {

StatusOr<int> parse_positive(int x) {
  if (x <= 0) return Status(StatusCode::kInvalidArgument, "parse", "not positive: " + std::to_string(x));
  return x;
}

Status twice(int x, int* out) {
  QC_ASSIGN_OR_RETURN(int v, parse_positive(x));
  *out = 2 * v;
  return Status::ok();
}

TEST(Status, CarriesCodeStageAndMessage) {
  Status s(StatusCode::kParseError, "ply", "missing end_header");
  EXPECT_FALSE(s.is_ok());
  EXPECT_EQ(s.to_string(), "ply: missing end_header");
  EXPECT_EQ(status_code_name(s.code()), "parse_error");
  EXPECT_TRUE(Status::ok().is_ok());
}

TEST(Status, AssignOrReturnPropagates) {
  int out = 0;
  EXPECT_TRUE(twice(21, &out).is_ok());
  EXPECT_EQ(out, 42);
  Status s = twice(-1, &out);
  EXPECT_EQ(s.code(), StatusCode::kInvalidArgument);
  EXPECT_EQ(s.message(), "not positive: -1");
}

class CancelAfter : public Progress {
 public:
  explicit CancelAfter(int n) : left_(n) {}
  void report(std::string_view, double) override { --left_; }
  bool cancelled() const override { return left_ < 0; }

 private:
  int left_;
};

TEST(Progress, CheckProgressTurnsCancellationIntoStatus) {
  EXPECT_TRUE(check_progress(nullptr, "normals", 0.5).is_ok());
  CancelAfter p(1);
  EXPECT_TRUE(check_progress(&p, "normals", 0.1).is_ok());
  Status s = check_progress(&p, "normals", 0.2);
  EXPECT_EQ(s.code(), StatusCode::kCancelled);
  EXPECT_EQ(s.stage(), "normals");
}

}  // namespace
}  // namespace quadcloud
