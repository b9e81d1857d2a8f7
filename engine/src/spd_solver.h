// A sparse symmetric positive definite factorization, with solves: CHOLMOD (Debian SuiteSparse)
// above a size, Eigen below it. Used by the mesh field (stage 7) and the rounding (stage 8).
#pragma once

#include <Eigen/Core>
#include <Eigen/Sparse>
#include <memory>

#include "quadcloud/engine/status.h"

namespace quadcloud {

// Sparse symmetric positive definite factorization, pattern analysed on the first factorize():
// CHOLMOD (simplicial, its AMD/METIS choice of ordering) for systems of more than
// `kCholmodMinSize` unknowns, Eigen's SimplicialLDLT below. Measured (on a shared, loaded 2-core
// machine): with Eigen's SimplicialLDLT the field stage of a 60k-face torus mesh took 14 s, 81% of
// the profile in its factorization (fill of the periodic grid); with CHOLMOD all four stages on a
// 100k-face torus mesh took 4.3 s user CPU.
class SpdSolver {
 public:
  static constexpr int kCholmodMinSize = 20000;
  SpdSolver();
  ~SpdSolver();
  SpdSolver(const SpdSolver&) = delete;
  SpdSolver& operator=(const SpdSolver&) = delete;
  // `a`: n x n, compressed, both triangles stored; later calls must keep its sparsity pattern.
  Status factorize(const Eigen::SparseMatrix<double>& a);
  Eigen::VectorXd solve(const Eigen::VectorXd& b);
  Eigen::MatrixXd solve_columns(const Eigen::MatrixXd& b);  // one solve per column, in one pass
  // B^T A^-1 B (k x k) for a sparse B (n x k) with local columns: forward solves with the sparse
  // factor touch only what each column reaches in it (its nonzeros' ancestors in the elimination
  // tree), a small part of the factor; columns in parallel.
  Eigen::MatrixXd inverse_form(const Eigen::SparseMatrix<double>& b);

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace quadcloud
