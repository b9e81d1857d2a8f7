// rounding: a quadratic energy under sparse linear constraints with integer variables, solved by
// greedy mixed-integer rounding (stage 8, the "MI" of MIQ, Bommes et al. 2009).
//
// minimize x^T A x - 2 b^T x  subject to  C x = d,  x_i integer for i in I.
// The constraints are eliminated once (sparse Gaussian elimination, x = P y + c): real variables are
// preferred as pivots; an integer variable is only a pivot when its coefficient is +-1, so that the
// eliminated integer stays an integer combination of free integers (our constraints are all of this
// kind: rotations by quarter turns and integer translations). The reduced system P^T A P is solved
// through the Schur complement on the integers: K_RR (the real unknowns) is factored once
// (SpdSolver), S = K_II - K_IR K_RR^-1 K_RI formed with one solve per integer; the free integers are
// then fixed in batches on the small dense system, those nearest to an integer first, re-solving in
// between (CoMISo's "multiple rounding"), and the reals are solved last. A later call with the
// integers kept (a foldover repair round) refactorizes K_RR, or, when its values changed in at most
// kLowRankColumns columns, corrects the last factorization by a low-rank update (Woodbury).
#pragma once

#include <Eigen/Core>
#include <Eigen/Dense>
#include <Eigen/Sparse>
#include <functional>
#include <memory>
#include <utility>
#include <vector>

#include "quadcloud/engine/progress.h"
#include "spd_solver.h"
#include "quadcloud/engine/status.h"

namespace quadcloud::param {

using quadcloud::SpdSolver;

// sum terms[i].second * x[terms[i].first] = rhs
struct LinearConstraint {
  std::vector<std::pair<int, double>> terms;
  double rhs = 0;
};

struct RoundingOptions {
  // Share of the still unrounded integers fixed per batch (at least one per batch); variables
  // within `snap_distance` of an integer are fixed as well. 1 = round everything in one batch.
  double batch_fraction = 0.2;
  double snap_distance = 0.02;
};

struct RoundingStats {
  int variables = 0;           // n
  int free_variables = 0;      // after elimination (columns of P)
  int integer_variables = 0;   // free integer columns to round
  int rounded = 0;             // integers fixed by rounding
  int solves = 0;              // sparse factorizations (at most one per solve() call)
  int low_rank_solves = 0;     // solve() calls that corrected the last factorization instead
  int batches = 0;             // rounding batches (dense re-solves of the integer Schur complement)
  int redundant_constraints = 0;
  int inconsistent_constraints = 0;  // contradicted by earlier ones (ignored)
  int integrality_lost = 0;    // integer pivots without a unit coefficient (left real)
  double max_rounding_offset = 0;  // largest |y - round(y)| when fixed
};

class MixedIntegerSolver {
 public:
  // Repair rounds that change K_RR in at most this many columns correct the last factorization
  // (Woodbury) instead of refactorizing.
  static constexpr int kLowRankColumns = 512;
  explicit MixedIntegerSolver(int variables);

  void set_integer(int var) { is_integer_[var] = 1; }
  bool is_integer(int var) const { return is_integer_[var] != 0; }
  // Constraints are eliminated as they are added, in order.
  void add_constraint(const LinearConstraint& constraint);

  // Minimizes x^T A x - 2 b^T x (A: n x n symmetric positive semi-definite, b: n) under the
  // constraints; rounds all free integers when `round_integers`, otherwise keeps the integers
  // already fixed by an earlier call (and leaves the others real). Returns x (n).
  // `rhs_scale`, when given, sees the relaxed minimizer (integers not yet rounded) and returns a
  // factor for b; the rounding then uses that scaled b, on the same factorization.
  using RhsScale = std::function<double(const Eigen::VectorXd& relaxed)>;
  StatusOr<Eigen::VectorXd> solve(const Eigen::SparseMatrix<double>& a, const Eigen::VectorXd& b,
                                  bool round_integers, const RoundingOptions& options,
                                  Progress* progress, const RhsScale& rhs_scale = nullptr);

  const RoundingStats& stats() const { return stats_; }

 private:
  using Expr = std::vector<std::pair<int, double>>;  // sorted by variable
  void substitute(int pivot);
  void build_reduction();
  Status round_greedy(const Eigen::MatrixXd& schur, const Eigen::VectorXd& g, const std::vector<int>& icol,
                      int remaining, const RoundingOptions& options, Progress* progress, Eigen::VectorXd& yi);

  int n_;
  std::vector<char> is_integer_;
  std::vector<char> eliminated_;
  std::vector<Expr> expr_;          // eliminated var -> combination of free vars
  std::vector<double> constant_;    // eliminated var -> constant part
  std::vector<std::vector<int>> occurrences_;  // free var -> eliminated vars whose expr uses it
  std::vector<int> column_;         // free var -> column of P, -1 otherwise
  std::vector<int> column_var_;     // column -> var
  Eigen::SparseMatrix<double> p_;   // n x m
  Eigen::SparseMatrix<double> pt_;  // P^T, made once
  Eigen::VectorXd c_;               // n
  std::vector<char> fixed_;         // column -> fixed by rounding
  std::vector<double> fixed_value_;
  bool reduced_ = false;
  RoundingStats stats_;
  std::unique_ptr<SpdSolver> solver_;  // the last K_RR factorization, and the split and pattern it is for
  std::vector<int> solver_icol_, solver_outer_, solver_inner_;
  // Values of the factored K_RR and its regularization, for the low-rank repair solves.
  std::vector<double> factored_values_;
  double factored_regularization_ = 0;
};

}  // namespace quadcloud::param
