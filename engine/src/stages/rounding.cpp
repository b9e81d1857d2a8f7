#include "stages/rounding.h"

#include <suitesparse/cholmod.h>

#include <Eigen/Dense>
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

// Greedy rounding on the dense integer system min 1/2 y^T S y - g^T y, in batches, re-solving in
// between; `yi` holds the fixed values on entry and all values on return.
Status MixedIntegerSolver::round_greedy(const Eigen::MatrixXd& schur, const Eigen::VectorXd& g,
                                        const std::vector<int>& icol, int remaining,
                                        const RoundingOptions& options, Progress* progress,
                                        Eigen::VectorXd& yi) {
  const int ni = static_cast<int>(icol.size());
  const int total = std::max(1, remaining);
  while (remaining > 0) {
    QC_RETURN_IF_ERROR(check_progress(progress, kStage, 0.5 + 0.5 * (1.0 - static_cast<double>(remaining) / total)));
    std::vector<int> free_idx, fixed_idx;
    for (int j = 0; j < ni; ++j) (fixed_[icol[j]] ? fixed_idx : free_idx).push_back(j);
    const int nf = static_cast<int>(free_idx.size());
    Eigen::MatrixXd sff(nf, nf);
    Eigen::VectorXd rhs(nf);
    for (int p = 0; p < nf; ++p) {
      rhs[p] = g[free_idx[p]];
      for (int q : fixed_idx) rhs[p] -= schur(free_idx[p], q) * yi[q];
      for (int q = 0; q < nf; ++q) sff(p, q) = schur(free_idx[p], free_idx[q]);
    }
    const Eigen::VectorXd yf = sff.ldlt().solve(rhs);
    ++stats_.batches;
    if (!yf.allFinite()) return Status(StatusCode::kInternal, kStage, "the rounding solve diverged");
    std::vector<std::pair<double, int>> cand;
    for (int p = 0; p < nf; ++p) cand.emplace_back(std::abs(yf[p] - std::round(yf[p])), p);
    std::sort(cand.begin(), cand.end());
    const int batch = std::max(1, static_cast<int>(std::ceil(options.batch_fraction * remaining)));
    for (int i = 0; i < nf; ++i) {
      if (i >= batch && cand[i].first > options.snap_distance) break;
      const int j = free_idx[cand[i].second];
      yi[j] = std::round(yf[cand[i].second]);
      fixed_[icol[j]] = 1;
      fixed_value_[icol[j]] = yi[j];
      stats_.max_rounding_offset = std::max(stats_.max_rounding_offset, cand[i].first);
      ++stats_.rounded;
      --remaining;
    }
  }
  return Status::ok();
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

  // Split the columns: I = integers being rounded or already fixed, R = the rest (real).
  std::vector<int> rpos(m, -1), ipos(m, -1), icol;
  int nr = 0;
  for (int col = 0; col < m; ++col) {
    const bool integer = is_integer_[column_var_[col]] && (round_integers || fixed_[col]);
    if (integer) {
      ipos[col] = static_cast<int>(icol.size());
      icol.push_back(col);
    } else {
      rpos[col] = nr++;
    }
  }
  const int ni = static_cast<int>(icol.size());
  std::vector<Eigen::Triplet<double>> trr, tri;
  Eigen::MatrixXd kii = Eigen::MatrixXd::Zero(ni, ni);
  for (int outer = 0; outer < k.outerSize(); ++outer) {
    for (SpMat::InnerIterator it(k, outer); it; ++it) {
      const int row = static_cast<int>(it.row()), col = static_cast<int>(it.col());
      if (rpos[row] >= 0 && rpos[col] >= 0) {
        trr.emplace_back(rpos[row], rpos[col], it.value());
      } else if (rpos[row] >= 0) {
        tri.emplace_back(rpos[row], ipos[col], it.value());
      } else if (rpos[col] < 0) {
        kii(ipos[row], ipos[col]) = it.value();
      }
    }
  }
  SpMat krr(nr, nr), kri(nr, ni);
  krr.setFromTriplets(trr.begin(), trr.end());
  kri.setFromTriplets(tri.begin(), tri.end());
  krr.makeCompressed();
  Eigen::VectorXd rr(nr), ri(ni);
  for (int col = 0; col < m; ++col) (rpos[col] >= 0 ? rr[rpos[col]] : ri[ipos[col]]) = r[col];

  // Schur complement on the integers: S = K_II - K_IR K_RR^-1 K_RI, g = r_I - K_IR K_RR^-1 r_R,
  // one factorization of K_RR and one solve per integer.
  SpdSolver solver;
  if (nr > 0) {
    QC_RETURN_IF_ERROR(solver.factorize(krr));
    ++stats_.solves;
  }
  int remaining = 0;
  for (int j = 0; j < ni; ++j) remaining += fixed_[icol[j]] ? 0 : 1;
  Eigen::MatrixXd schur = kii;
  Eigen::VectorXd g = ri;
  if (nr > 0 && remaining > 0) {
    const SpMat kir = kri.transpose();
    const Eigen::VectorXd z = solver.solve(rr);
    g -= kir * z;
    for (int j = 0; j < ni; ++j) {
      if ((j & 63) == 0) QC_RETURN_IF_ERROR(check_progress(progress, kStage, 0.5 * j / ni));
      const Eigen::VectorXd xj = solver.solve(Eigen::VectorXd(kri.col(j)));
      schur.col(j) -= kir * xj;
    }
  }
  if (!schur.allFinite() || !g.allFinite()) {
    return Status(StatusCode::kInternal, kStage, "the parameterization solve diverged");
  }
  Eigen::VectorXd yi = Eigen::VectorXd::Zero(ni);
  for (int j = 0; j < ni; ++j) {
    if (fixed_[icol[j]]) yi[j] = fixed_value_[icol[j]];
  }
  QC_RETURN_IF_ERROR(round_greedy(schur, g, icol, remaining, options, progress, yi));
  // The real unknowns with the integers fixed.
  Eigen::VectorXd y(m);
  if (nr > 0) {
    const Eigen::VectorXd yr = solver.solve(rr - kri * yi);
    if (!yr.allFinite()) return Status(StatusCode::kInternal, kStage, "the parameterization solve diverged");
    for (int col = 0; col < m; ++col) {
      if (rpos[col] >= 0) y[col] = yr[rpos[col]];
    }
  }
  for (int j = 0; j < ni; ++j) y[icol[j]] = yi[j];
  Eigen::VectorXd x = p_ * y + c_;
  return x;
}

}  // namespace quadcloud::param
