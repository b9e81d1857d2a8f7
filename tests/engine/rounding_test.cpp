// The mixed-integer rounding of stage 8 on systems with known answers (its sparse solver:
// spd_solver_test.cpp).
#include "stages/rounding.h"

#include "support/sparse_systems.h"

#include <gtest/gtest.h>

#include <cmath>
#include <random>
#include <vector>

namespace quadcloud::param {
namespace {

using test::grid_laplacian;

// minimize sum_i (x_i - t_i)^2 + sum_i (x_{i+1} - x_i - 1)^2 with x_0 integer and x_{i+1} = x_i + 1
// for integer steps: the answer is the integer chain nearest the targets.
TEST(MixedIntegerSolver, RoundsAChainToTheNearestIntegers) {
  const int n = 5;
  std::vector<Eigen::Triplet<double>> t;
  Eigen::VectorXd b(n);
  const double targets[n] = {2.2, 3.1, 4.3, 5.2, 6.1};
  for (int i = 0; i < n; ++i) {
    t.emplace_back(i, i, 1.0);
    b[i] = targets[i];
  }
  Eigen::SparseMatrix<double> a(n, n);
  a.setFromTriplets(t.begin(), t.end());
  MixedIntegerSolver mi(n);
  for (int i = 0; i < n; ++i) mi.set_integer(i);
  for (int i = 0; i + 1 < n; ++i) mi.add_constraint({{{i + 1, 1.0}, {i, -1.0}}, 1.0});
  StatusOr<Eigen::VectorXd> x = mi.solve(a, b, true, RoundingOptions{}, nullptr);
  ASSERT_TRUE(x.is_ok()) << x.status().message();
  for (int i = 0; i < n; ++i) EXPECT_NEAR((*x)[i], 2.0 + i, 1e-9);
}

// The right-hand-side hook sees the relaxed minimizer and scales b before the rounding.
TEST(MixedIntegerSolver, RhsScaleSeesTheRelaxedSolution) {
  const int n = 2;
  std::vector<Eigen::Triplet<double>> t = {{0, 0, 1.0}, {1, 1, 1.0}};
  Eigen::SparseMatrix<double> a(n, n);
  a.setFromTriplets(t.begin(), t.end());
  Eigen::VectorXd b(n);
  b << 1.4, 0.7;  // relaxed minimizer (1.4, 0.7)
  MixedIntegerSolver mi(n);
  mi.set_integer(0);
  Eigen::VectorXd seen;
  StatusOr<Eigen::VectorXd> x = mi.solve(a, b, true, RoundingOptions{}, nullptr, [&](const Eigen::VectorXd& r) {
    seen = r;
    return 2.0;  // b becomes (2.8, 1.4): x_0 rounds to 3
  });
  ASSERT_TRUE(x.is_ok()) << x.status().message();
  ASSERT_EQ(seen.size(), n);
  EXPECT_NEAR(seen[0], 1.4, 1e-6);
  EXPECT_NEAR(seen[1], 0.7, 1e-6);
  EXPECT_NEAR((*x)[0], 3.0, 1e-9);
  EXPECT_NEAR((*x)[1], 1.4, 1e-6);
}

// A repair round (integers kept) on a grid energy whose values changed on a few unknowns (a patch
// stiffened 4x) corrects the last factorization instead of refactorizing, and lands on the
// solution of a fresh factorization; a change on many unknowns refactorizes.
void expect_repair_matches_fresh_solve(int patch, bool low_rank) {
  const int side = 150, n = side * side;  // CHOLMOD
  const Eigen::SparseMatrix<double> a = grid_laplacian(side, 0.01);
  Eigen::VectorXd b(n);
  for (int i = 0; i < n; ++i) b[i] = std::sin(0.01 * i) + 0.3 * std::cos(0.037 * i);
  // Stiffen the block of a patch x patch square in the middle: a + 3 a_SS stays SPD.
  std::vector<char> in_patch(n, 0);
  for (int y = 0; y < patch; ++y) {
    for (int x = 0; x < patch; ++x) in_patch[(side / 2 + y) * side + side / 2 + x] = 1;
  }
  Eigen::SparseMatrix<double> stiff = a;
  for (int col = 0; col < n; ++col) {
    for (Eigen::SparseMatrix<double>::InnerIterator it(stiff, col); it; ++it) {
      if (in_patch[it.row()] && in_patch[col]) it.valueRef() *= 4.0;
    }
  }
  auto make = [&](MixedIntegerSolver& mi) {
    mi.set_integer(0);
    mi.set_integer(n - 1);
    mi.add_constraint({{{1, 1.0}, {0, -1.0}}, 0.0});  // x_1 = x_0: one elimination
  };
  MixedIntegerSolver repaired(n);
  make(repaired);
  ASSERT_TRUE(repaired.solve(a, b, true, RoundingOptions{}, nullptr).is_ok());
  StatusOr<Eigen::VectorXd> x = repaired.solve(stiff, b, false, RoundingOptions{}, nullptr);
  ASSERT_TRUE(x.is_ok()) << x.status().message();
  EXPECT_EQ(repaired.stats().solves, low_rank ? 1 : 2);
  EXPECT_EQ(repaired.stats().low_rank_solves, low_rank ? 1 : 0);
  // A fresh solver on the stiffened energy with the integers held at the repaired values.
  MixedIntegerSolver reference(n);
  make(reference);
  reference.add_constraint({{{0, 1.0}}, (*x)[0]});
  reference.add_constraint({{{n - 1, 1.0}}, (*x)[n - 1]});
  StatusOr<Eigen::VectorXd> y = reference.solve(stiff, b, false, RoundingOptions{}, nullptr);
  ASSERT_TRUE(y.is_ok()) << y.status().message();
  EXPECT_LT((*x - *y).norm(), 1e-8 * y->norm());
  EXPECT_NEAR((*x)[0], std::round((*x)[0]), 1e-12);
}

TEST(MixedIntegerSolver, RepairOfAFewUnknownsCorrectsTheFactorization) {
  expect_repair_matches_fresh_solve(6, true);  // 36 unknowns changed
}

TEST(MixedIntegerSolver, RepairOfManyUnknownsRefactorizes) {
  expect_repair_matches_fresh_solve(30, false);  // 900 > kLowRankColumns
  static_assert(30 * 30 > MixedIntegerSolver::kLowRankColumns);
}

}  // namespace
}  // namespace quadcloud::param
