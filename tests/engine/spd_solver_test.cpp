// The sparse SPD solver (engine/src/spd_solver.h) on systems with known answers, on both of its
// back ends (Eigen below kCholmodMinSize unknowns, CHOLMOD above).
#include "spd_solver.h"

#include "support/sparse_systems.h"

#include <gtest/gtest.h>

#include <Eigen/Dense>
#include <algorithm>
#include <cstring>
#include <random>
#include <thread>
#include <vector>

#include "parallel.h"

namespace quadcloud {
namespace {

using test::grid_laplacian;

// k columns, each with a few nonzeros at random nearby rows.
Eigen::SparseMatrix<double> local_columns(int n, int k, unsigned seed) {
  std::mt19937 rng(seed);
  std::uniform_int_distribution<int> row(0, n - 4);
  std::uniform_real_distribution<double> value(-1, 1);
  std::vector<Eigen::Triplet<double>> t;
  for (int c = 0; c < k; ++c) {
    const int r = row(rng);
    for (int d = 0; d < 3; ++d) t.emplace_back(r + d, c, value(rng));
  }
  Eigen::SparseMatrix<double> b(n, k);
  b.setFromTriplets(t.begin(), t.end());
  b.makeCompressed();
  return b;
}

void expect_inverse_form_matches_solves(int side) {
  const Eigen::SparseMatrix<double> a = grid_laplacian(side, 0.01);
  const Eigen::SparseMatrix<double> b = local_columns(a.rows(), 40, 7);
  SpdSolver solver;
  ASSERT_TRUE(solver.factorize(a).is_ok());
  const Eigen::MatrixXd form = solver.inverse_form(b);
  const Eigen::MatrixXd reference = Eigen::MatrixXd(b.transpose()) * solver.solve_columns(Eigen::MatrixXd(b));
  ASSERT_EQ(form.rows(), 40);
  ASSERT_TRUE(form.allFinite());
  EXPECT_LT((form - reference).norm(), 1e-9 * reference.norm());
  EXPECT_LT((form - form.transpose()).norm(), 1e-12 * reference.norm());
  // The solves themselves: A x = b.
  const Eigen::VectorXd rhs = Eigen::VectorXd(b.col(0));
  const Eigen::VectorXd x = solver.solve(rhs);
  EXPECT_LT((a * x - rhs).norm(), 1e-9 * rhs.norm());
}

TEST(SpdSolver, InverseFormMatchesDenseSolvesWithEigen) {
  expect_inverse_form_matches_solves(40);  // 1600 unknowns: Eigen's SimplicialLDLT
  static_assert(40 * 40 <= SpdSolver::kCholmodMinSize);
}

TEST(SpdSolver, InverseFormMatchesDenseSolvesWithCholmod) {
  expect_inverse_form_matches_solves(150);  // 22500 unknowns: CHOLMOD
  static_assert(150 * 150 > SpdSolver::kCholmodMinSize);
}

TEST(SpdSolver, RefactorizesWithNewValues) {
  SpdSolver solver;
  const Eigen::SparseMatrix<double> a = grid_laplacian(150, 0.01);
  ASSERT_TRUE(solver.factorize(a).is_ok());
  const Eigen::SparseMatrix<double> a2 = 3.0 * a;
  ASSERT_TRUE(solver.factorize(a2).is_ok());
  const Eigen::VectorXd rhs = Eigen::VectorXd::Ones(a.rows());
  EXPECT_LT((a2 * solver.solve(rhs) - rhs).norm(), 1e-9 * rhs.norm());
}

// Two grid Laplacians (side x side, their own shifts and scales) with their unknowns interleaved,
// u0 v0 u1 v1 ..., as a parameterization's u and v are when no seam mixes them: two components.
Eigen::SparseMatrix<double> two_interleaved_grids(int side, double scale_v) {
  const Eigen::SparseMatrix<double> u = grid_laplacian(side, 0.01), v = grid_laplacian(side, 0.37);
  std::vector<Eigen::Triplet<double>> t;
  for (int k = 0; k < u.outerSize(); ++k) {
    for (Eigen::SparseMatrix<double>::InnerIterator it(u, k); it; ++it) t.emplace_back(2 * it.row(), 2 * it.col(), it.value());
    for (Eigen::SparseMatrix<double>::InnerIterator it(v, k); it; ++it) {
      t.emplace_back(2 * it.row() + 1, 2 * it.col() + 1, scale_v * it.value());
    }
  }
  Eigen::SparseMatrix<double> a(2 * u.rows(), 2 * u.rows());
  a.setFromTriplets(t.begin(), t.end());
  a.makeCompressed();
  return a;
}

// Solves, the inverse form and a refactorization's solve from a factorization with `workers`.
struct Answers {
  int parts = 0, parts_again = 0;
  Eigen::VectorXd x, x_again;
  Eigen::MatrixXd form;
};
Answers solve_with(int workers, const Eigen::SparseMatrix<double>& a, const Eigen::SparseMatrix<double>& a2) {
  ScopedWorkerLimit limit(workers);
  SpdSolver solver;
  Answers out;
  EXPECT_TRUE(solver.factorize(a).is_ok());
  out.parts = solver.factor_parts();
  const Eigen::VectorXd rhs = Eigen::VectorXd::LinSpaced(a.rows(), -1.0, 2.0);
  out.x = solver.solve(rhs);
  out.form = solver.inverse_form(local_columns(static_cast<int>(a.rows()), 30, 11));
  EXPECT_TRUE(solver.factorize(a2).is_ok());
  out.parts_again = solver.factor_parts();
  out.x_again = solver.solve(rhs);
  EXPECT_LT((a2 * out.x_again - rhs).norm(), 1e-9 * rhs.norm());
  return out;
}

bool same_bits(const Eigen::MatrixXd& a, const Eigen::MatrixXd& b) {
  return a.rows() == b.rows() && a.cols() == b.cols() &&
         std::equal(a.data(), a.data() + a.size(), b.data(), [](double x, double y) {
           return std::memcmp(&x, &y, sizeof x) == 0;
         });
}

TEST(SpdSolver, TwoComponentsFactorInTwoPartsBitForBit) {
  if (std::thread::hardware_concurrency() < 2) GTEST_SKIP() << "one core: the factor is never split";
  const Eigen::SparseMatrix<double> a = two_interleaved_grids(110, 2.5);  // 24200 unknowns: CHOLMOD
  static_assert(2 * 110 * 110 > SpdSolver::kCholmodMinSize);
  const Eigen::SparseMatrix<double> a2 = two_interleaved_grids(110, 0.25);  // the same pattern
  const Answers one = solve_with(1, a, a2), two = solve_with(2, a, a2);
  EXPECT_EQ(one.parts, 1);
  EXPECT_EQ(two.parts, 2);
  EXPECT_EQ(two.parts_again, 2);
  EXPECT_TRUE(same_bits(one.x, two.x));
  EXPECT_TRUE(same_bits(one.form, two.form));
  EXPECT_TRUE(same_bits(one.x_again, two.x_again));
  const Eigen::VectorXd rhs = Eigen::VectorXd::LinSpaced(a.rows(), -1.0, 2.0);
  EXPECT_LT((a * two.x - rhs).norm(), 1e-9 * rhs.norm());
}

TEST(SpdSolver, OneComponentIsOnePart) {
  ScopedWorkerLimit limit(2);
  SpdSolver solver;
  ASSERT_TRUE(solver.factorize(grid_laplacian(150, 0.01)).is_ok());
  EXPECT_EQ(solver.factor_parts(), 1);
}

TEST(SpdSolver, SingularPartFails) {
  // The v grid's entries all zero (kept in the pattern): a zero pivot in its part, which fails the
  // factorization with the factor split or not.
  const Eigen::SparseMatrix<double> a = two_interleaved_grids(110, 0.0);
  for (int workers : {1, 2}) {
    ScopedWorkerLimit limit(workers);
    SpdSolver solver;
    EXPECT_FALSE(solver.factorize(a).is_ok()) << workers << " workers";
  }
}

}  // namespace
}  // namespace quadcloud
