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
//
// A CHOLMOD factor whose rows fall in two independent parts of about equal work (a system of two
// connected components, e.g. a parameterization whose u and v do not mix) is computed on two cores,
// each part by CHOLMOD's own row-by-row factorization: the same factor bit for bit (1M tube at 32k
// quads: 155.9k unknowns in parts of 78.3k and 77.5k).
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
  // In how many parts the last factorize() computed the factor (1 or 2; 0 before any; 1 for Eigen).
  int factor_parts() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace quadcloud
