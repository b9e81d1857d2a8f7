#include "stages/rounding.h"

#include <suitesparse/cholmod.h>

#include <Eigen/SparseCholesky>
#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>
#include <map>
#include <string>

namespace quadcloud::param {
namespace {

constexpr char kStage[] = "rounding";
constexpr double kZero = 1e-12;

}  // namespace

struct SpdSolver::Impl {
  bool use_cholmod = false;
  bool analysed = false;
  Eigen::SimplicialLDLT<Eigen::SparseMatrix<double>> ldlt;
  cholmod_common common;
  cholmod_factor* factor = nullptr;
  int n = 0;

  Impl() {
    cholmod_start(&common);
    common.print = 0;  // the engine never prints
  }
  ~Impl() {
    if (factor != nullptr) cholmod_free_factor(&factor, &common);
    cholmod_finish(&common);
  }
};

SpdSolver::SpdSolver() : impl_(std::make_unique<Impl>()) {}
SpdSolver::~SpdSolver() = default;

Status SpdSolver::factorize(const Eigen::SparseMatrix<double>& a) {
  Impl& m = *impl_;
  if (!m.analysed) {
    m.n = static_cast<int>(a.rows());
    m.use_cholmod = m.n > kCholmodMinSize;
  }
  if (!m.use_cholmod) {
    if (!m.analysed) m.ldlt.analyzePattern(a);
    m.analysed = true;
    m.ldlt.factorize(a);
    if (m.ldlt.info() != Eigen::Success) return Status(StatusCode::kInternal, kStage, "LDLT factorization failed");
    return Status::ok();
  }
  if (!a.isCompressed()) return Status(StatusCode::kInternal, kStage, "matrix not compressed");
  cholmod_sparse view;
  std::memset(&view, 0, sizeof(view));
  view.nrow = view.ncol = static_cast<size_t>(m.n);
  view.nzmax = static_cast<size_t>(a.nonZeros());
  view.p = const_cast<int*>(a.outerIndexPtr());
  view.i = const_cast<int*>(a.innerIndexPtr());
  view.x = const_cast<double*>(a.valuePtr());
  view.stype = -1;  // use the lower triangle
  view.itype = CHOLMOD_INT;
  view.xtype = CHOLMOD_REAL;
  view.dtype = CHOLMOD_DOUBLE;
  view.sorted = 1;
  view.packed = 1;
  if (!m.analysed) {
    m.factor = cholmod_analyze(&view, &m.common);
    if (m.factor == nullptr) return Status(StatusCode::kInternal, kStage, "CHOLMOD analysis failed");
    m.analysed = true;
  }
  cholmod_factorize(&view, m.factor, &m.common);
  if (m.common.status != CHOLMOD_OK) {
    return Status(StatusCode::kInternal, kStage, "CHOLMOD factorization failed (status " +
                                                     std::to_string(m.common.status) + ")");
  }
  return Status::ok();
}

Eigen::VectorXd SpdSolver::solve(const Eigen::VectorXd& b) {
  Impl& m = *impl_;
  if (!m.use_cholmod) return m.ldlt.solve(b);
  cholmod_dense rhs;
  std::memset(&rhs, 0, sizeof(rhs));
  rhs.nrow = rhs.nzmax = rhs.d = static_cast<size_t>(m.n);
  rhs.ncol = 1;
  rhs.x = const_cast<double*>(b.data());
  rhs.xtype = CHOLMOD_REAL;
  rhs.dtype = CHOLMOD_DOUBLE;
  cholmod_dense* x = cholmod_solve(CHOLMOD_A, m.factor, &rhs, &m.common);
  Eigen::VectorXd out(m.n);
  if (x == nullptr) {
    out.setConstant(std::numeric_limits<double>::quiet_NaN());
    return out;
  }
  std::memcpy(out.data(), x->x, sizeof(double) * m.n);
  cholmod_free_dense(&x, &m.common);
  return out;
}

MixedIntegerSolver::MixedIntegerSolver(int variables)
    : n_(variables),
      is_integer_(variables, 0),
      eliminated_(variables, 0),
      expr_(variables),
      constant_(variables, 0.0),
      occurrences_(variables) {
  stats_.variables = variables;
}

void MixedIntegerSolver::add_constraint(const LinearConstraint& constraint) {
  // Express the constraint in the current free variables.
  std::map<int, double> acc;
  double cst = 0;
  for (const auto& [var, coef] : constraint.terms) {
    if (eliminated_[var]) {
      for (const auto& [j, c] : expr_[var]) acc[j] += coef * c;
      cst += coef * constant_[var];
    } else {
      acc[var] += coef;
    }
  }
  Expr row;
  for (const auto& [j, c] : acc) {
    if (std::abs(c) > kZero) row.emplace_back(j, c);
  }
  const double rhs = constraint.rhs - cst;
  if (row.empty()) {
    if (std::abs(rhs) > 1e-9) {
      ++stats_.inconsistent_constraints;
    } else {
      ++stats_.redundant_constraints;
    }
    return;
  }
  // Pivot: the real variable with the largest coefficient, else an integer with a unit one.
  int pivot = -1;
  double best = 0;
  for (const auto& [j, c] : row) {
    if (!is_integer_[j] && std::abs(c) > best + kZero) {
      pivot = j;
      best = std::abs(c);
    }
  }
  if (pivot < 0) {
    for (const auto& [j, c] : row) {
      if (std::abs(std::abs(c) - 1.0) < kZero) pivot = j;  // the last one: translations come last
    }
  }
  if (pivot < 0) {
    ++stats_.integrality_lost;
    for (const auto& [j, c] : row) {
      if (std::abs(c) > best) {
        pivot = j;
        best = std::abs(c);
      }
    }
  }
  double a_p = 0;
  for (const auto& [j, c] : row) {
    if (j == pivot) a_p = c;
  }
  Expr e;
  for (const auto& [j, c] : row) {
    if (j != pivot) e.emplace_back(j, -c / a_p);
  }
  eliminated_[pivot] = 1;
  constant_[pivot] = rhs / a_p;
  expr_[pivot] = std::move(e);
  for (const auto& [j, c] : expr_[pivot]) occurrences_[j].push_back(pivot);
  substitute(pivot);
}

void MixedIntegerSolver::substitute(int pivot) {
  std::vector<int> users;
  users.swap(occurrences_[pivot]);
  std::sort(users.begin(), users.end());
  users.erase(std::unique(users.begin(), users.end()), users.end());
  const Expr& ep = expr_[pivot];
  for (int q : users) {
    Expr& eq = expr_[q];
    auto it = std::find_if(eq.begin(), eq.end(), [&](const auto& t) { return t.first == pivot; });
    if (it == eq.end()) continue;
    const double factor = it->second;
    eq.erase(it);
    constant_[q] += factor * constant_[pivot];
    std::map<int, double> acc(eq.begin(), eq.end());
    for (const auto& [j, c] : ep) {
      if (acc.find(j) == acc.end()) occurrences_[j].push_back(q);
      acc[j] += factor * c;
    }
    eq.clear();
    for (const auto& [j, c] : acc) {
      if (std::abs(c) > kZero) eq.emplace_back(j, c);
    }
  }
}

void MixedIntegerSolver::build_reduction() {
  column_.assign(n_, -1);
  column_var_.clear();
  for (int i = 0; i < n_; ++i) {
    if (eliminated_[i]) continue;
    column_[i] = static_cast<int>(column_var_.size());
    column_var_.push_back(i);
  }
  const int m = static_cast<int>(column_var_.size());
  std::vector<Eigen::Triplet<double>> trip;
  c_ = Eigen::VectorXd::Zero(n_);
  for (int i = 0; i < n_; ++i) {
    if (!eliminated_[i]) {
      trip.emplace_back(i, column_[i], 1.0);
      continue;
    }
    c_[i] = constant_[i];
    for (const auto& [j, c] : expr_[i]) trip.emplace_back(i, column_[j], c);
  }
  p_.resize(n_, m);
  p_.setFromTriplets(trip.begin(), trip.end());
  fixed_.assign(m, 0);
  fixed_value_.assign(m, 0.0);
  stats_.free_variables = m;
  stats_.integer_variables = 0;
  for (int col = 0; col < m; ++col) stats_.integer_variables += is_integer_[column_var_[col]] ? 1 : 0;
  reduced_ = true;
}

StatusOr<Eigen::VectorXd> MixedIntegerSolver::solve(const Eigen::SparseMatrix<double>& a,
                                                    const Eigen::VectorXd& b, bool round_integers,
                                                    const RoundingOptions& options,
                                                    Progress* progress) {
  using SpMat = Eigen::SparseMatrix<double>;
  if (!reduced_) build_reduction();
  const int m = static_cast<int>(column_var_.size());
  const SpMat pt = p_.transpose();
  SpMat k = pt * a * p_;
  const Eigen::VectorXd r = pt * (b - a * c_);
  double mean_diag = m > 0 ? k.diagonal().cwiseAbs().sum() / m : 1.0;
  if (!(mean_diag > 0)) mean_diag = 1.0;
  SpMat identity(m, m);
  identity.setIdentity();
  k += (1e-9 * mean_diag) * identity;
  k.makeCompressed();

  SpdSolver ldlt;
  Eigen::VectorXd y;
  int remaining = 0;
  for (int col = 0; col < m; ++col) remaining += is_integer_[column_var_[col]] && !fixed_[col];
  const int total = std::max(1, remaining);
  for (;;) {
    SpMat km = k;
    Eigen::VectorXd yfix = Eigen::VectorXd::Zero(m);
    for (int col = 0; col < m; ++col) {
      if (fixed_[col]) yfix[col] = fixed_value_[col];
    }
    Eigen::VectorXd rm = r - k * yfix;
    for (int outer = 0; outer < km.outerSize(); ++outer) {
      for (SpMat::InnerIterator it(km, outer); it; ++it) {
        if (fixed_[it.row()] || fixed_[it.col()]) it.valueRef() = it.row() == it.col() ? 1.0 : 0.0;
      }
    }
    for (int col = 0; col < m; ++col) {
      if (fixed_[col]) rm[col] = fixed_value_[col];
    }
    QC_RETURN_IF_ERROR(ldlt.factorize(km));
    ++stats_.solves;
    y = ldlt.solve(rm);
    if (!y.allFinite()) return Status(StatusCode::kInternal, kStage, "the parameterization solve diverged");
    if (!round_integers || remaining == 0) break;
    QC_RETURN_IF_ERROR(check_progress(progress, kStage, 1.0 - static_cast<double>(remaining) / total));
    // Fix the batch of integers nearest to an integer value.
    std::vector<std::pair<double, int>> cand;
    for (int col = 0; col < m; ++col) {
      if (is_integer_[column_var_[col]] && !fixed_[col]) {
        cand.emplace_back(std::abs(y[col] - std::round(y[col])), col);
      }
    }
    std::sort(cand.begin(), cand.end());
    const int batch = std::max(1, static_cast<int>(std::ceil(options.batch_fraction * remaining)));
    for (int i = 0; i < static_cast<int>(cand.size()); ++i) {
      if (i >= batch && cand[i].first > options.snap_distance) break;
      const int col = cand[i].second;
      fixed_[col] = 1;
      fixed_value_[col] = std::round(y[col]);
      stats_.max_rounding_offset = std::max(stats_.max_rounding_offset, cand[i].first);
      ++stats_.rounded;
      --remaining;
    }
  }
  Eigen::VectorXd x = p_ * y + c_;
  return x;
}

}  // namespace quadcloud::param
