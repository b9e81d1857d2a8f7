// The sparse SPD solver (engine/src/spd_solver.h) on systems with known answers, on both of its
// back ends (Eigen below kCholmodMinSize unknowns, CHOLMOD above).
#include "spd_solver.h"

#include "support/sparse_systems.h"

#include <gtest/gtest.h>

#include <Eigen/Dense>
#include <random>
#include <vector>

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

}  // namespace
}  // namespace quadcloud
