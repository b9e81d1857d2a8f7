#include "stages/rounding.h"

#include <Eigen/Dense>
#include <Eigen/SparseCholesky>
#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>
#include <string>
#include <vector>

#include "parallel.h"

namespace quadcloud::param {
namespace {

constexpr char kStage[] = "rounding";
constexpr double kZero = 1e-12;

}  // namespace


namespace {

// l * r with the columns of r in two halves, one per worker: each column of a sparse product is
// computed on its own, so the result is the same bit for bit.
Eigen::SparseMatrix<double> product_by_columns(const Eigen::SparseMatrix<double>& l,
                                               const Eigen::SparseMatrix<double>& r) {
  using SpMat = Eigen::SparseMatrix<double>;
  const Eigen::Index cols = r.cols(), half = cols / 2;
  if (cols < 2048 || worker_count() < 2) return SpMat(l * r);
  SpMat parts[2];
  parallel_for_chunks(
      2,
      [&](int64_t begin, int64_t end) {
        for (int64_t part = begin; part < end; ++part) {
          parts[part] = part == 0 ? SpMat(l * r.leftCols(half)) : SpMat(l * r.rightCols(cols - half));
        }
      },
      1);
  SpMat out(l.rows(), cols);
  const Eigen::Index nnz0 = parts[0].nonZeros(), nnz1 = parts[1].nonZeros();
  out.resizeNonZeros(nnz0 + nnz1);
  std::copy(parts[0].innerIndexPtr(), parts[0].innerIndexPtr() + nnz0, out.innerIndexPtr());
  std::copy(parts[1].innerIndexPtr(), parts[1].innerIndexPtr() + nnz1, out.innerIndexPtr() + nnz0);
  std::copy(parts[0].valuePtr(), parts[0].valuePtr() + nnz0, out.valuePtr());
  std::copy(parts[1].valuePtr(), parts[1].valuePtr() + nnz1, out.valuePtr() + nnz0);
  int* outer = out.outerIndexPtr();
  for (Eigen::Index c = 0; c <= half; ++c) outer[c] = parts[0].outerIndexPtr()[c];
  for (Eigen::Index c = 1; c <= cols - half; ++c) {
    outer[half + c] = static_cast<int>(nnz0) + parts[1].outerIndexPtr()[c];
  }
  return out;
}

// (K + E D E^T) y = rhs, K factored in `solver`, E the unit columns `cols`, D dense (Woodbury):
// y = K^-1 (rhs - E c) with (I + D G) c = D (K^-1 rhs)_cols, G = E^T K^-1 E by sparse forward
// solves. Two solves and |cols| short forward solves instead of a factorization. False (y
// unusable) unless the residual on `k_new` = K + E D E^T is at round-off level.
bool solve_low_rank(SpdSolver& solver, const Eigen::SparseMatrix<double>& k_new, const std::vector<int>& cols,
                    const Eigen::MatrixXd& d, const Eigen::VectorXd& rhs, Eigen::VectorXd& y) {
  const int n = static_cast<int>(rhs.size()), nc = static_cast<int>(cols.size());
  Eigen::VectorXd corrected = rhs;
  if (nc > 0) {
    std::vector<Eigen::Triplet<double>> unit;
    for (int a = 0; a < nc; ++a) unit.emplace_back(cols[a], a, 1.0);
    Eigen::SparseMatrix<double> e(n, nc);
    e.setFromTriplets(unit.begin(), unit.end());
    const Eigen::MatrixXd g = solver.inverse_form(e);
    const Eigen::VectorXd z = solver.solve(rhs);
    Eigen::VectorXd zc(nc);
    for (int a = 0; a < nc; ++a) zc[a] = z[cols[a]];
    const Eigen::MatrixXd m = Eigen::MatrixXd::Identity(nc, nc) + d * g;
    const Eigen::VectorXd c = m.partialPivLu().solve(d * zc);
    if (!c.allFinite()) return false;
    for (int a = 0; a < nc; ++a) corrected[cols[a]] -= c[a];
  }
  y = solver.solve(corrected);
  if (!y.allFinite()) return false;
  const double residual = (k_new * y - rhs).norm();
  return residual <= 1e-10 * rhs.norm();
}

}  // namespace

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
  // Express the constraint in the current free variables (terms summed per variable in order).
  std::vector<std::pair<int, double>> terms;
  double cst = 0;
  for (const auto& [var, coef] : constraint.terms) {
    if (eliminated_[var]) {
      for (const auto& [j, c] : expr_[var]) terms.emplace_back(j, coef * c);
      cst += coef * constant_[var];
    } else {
      terms.emplace_back(var, coef);
    }
  }
  std::stable_sort(terms.begin(), terms.end(), [](const auto& x, const auto& y) { return x.first < y.first; });
  Expr row;
  for (std::size_t t = 0; t < terms.size();) {
    const int j = terms[t].first;
    double c = 0;
    for (; t < terms.size() && terms[t].first == j; ++t) c += terms[t].second;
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
  Expr merged;
  for (int q : users) {
    Expr& eq = expr_[q];
    auto it = std::lower_bound(eq.begin(), eq.end(), pivot, [](const auto& t, int v) { return t.first < v; });
    if (it == eq.end() || it->first != pivot) continue;
    const double factor = it->second;
    eq.erase(it);
    constant_[q] += factor * constant_[pivot];
    // eq + factor * ep, both sorted by variable.
    merged.clear();
    auto a = eq.begin();
    for (const auto& [j, c] : ep) {
      for (; a != eq.end() && a->first < j; ++a) merged.push_back(*a);
      if (a != eq.end() && a->first == j) {
        merged.emplace_back(j, a->second + factor * c);
        ++a;
      } else {
        occurrences_[j].push_back(q);
        merged.emplace_back(j, 0.0 + factor * c);
      }
    }
    merged.insert(merged.end(), a, eq.end());
    eq.clear();
    for (const auto& [j, c] : merged) {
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
  pt_ = p_.transpose();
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
                                                    Progress* progress, const RhsScale& rhs_scale) {
  using SpMat = Eigen::SparseMatrix<double>;
  if (!reduced_) build_reduction();
  const int m = static_cast<int>(column_var_.size());
  SpMat k = product_by_columns(pt_, product_by_columns(a, p_));
  const Eigen::VectorXd r_b = pt_ * b;
  Eigen::VectorXd r_c = Eigen::VectorXd::Zero(m);  // r = r_b + r_c, linear in b
  if (!c_.isZero(0)) r_c = -(pt_ * (a * c_));
  const Eigen::VectorXd r = r_b + r_c;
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
  // K's columns in order, each split by row: rpos and ipos grow with the index, so every block is
  // filled column by column with sorted rows (no triplet sort).
  Eigen::MatrixXd kii = Eigen::MatrixXd::Zero(ni, ni);
  SpMat krr(nr, nr), kri(nr, ni);
  krr.reserve(k.nonZeros());
  kri.reserve(std::min<Eigen::Index>(k.nonZeros(), static_cast<Eigen::Index>(ni) * 64));
  for (int col = 0; col < m; ++col) {
    if (rpos[col] >= 0) {
      krr.startVec(rpos[col]);
      for (SpMat::InnerIterator it(k, col); it; ++it) {
        const int row = static_cast<int>(it.row());
        if (rpos[row] >= 0) krr.insertBack(rpos[row], rpos[col]) = it.value();
      }
    } else {
      kri.startVec(ipos[col]);
      for (SpMat::InnerIterator it(k, col); it; ++it) {
        const int row = static_cast<int>(it.row());
        if (rpos[row] >= 0) {
          kri.insertBack(rpos[row], ipos[col]) = it.value();
        } else {
          kii(ipos[row], ipos[col]) = it.value();
        }
      }
    }
  }
  krr.finalize();
  kri.finalize();
  krr.makeCompressed();
  kri.makeCompressed();
  Eigen::VectorXd rr(nr), ri(ni);
  for (int col = 0; col < m; ++col) (rpos[col] >= 0 ? rr[rpos[col]] : ri[ipos[col]]) = r[col];

  // Schur complement on the integers: S = K_II - K_IR K_RR^-1 K_RI, g = r_I - K_IR K_RR^-1 r_R,
  // from one factorization of K_RR. Calls with the same split and pattern (the foldover repair
  // rounds) keep the factorization's analysis (the fill-reducing ordering).
  const std::vector<int> pattern(krr.outerIndexPtr(), krr.outerIndexPtr() + nr + 1);
  const std::vector<int> rows(krr.innerIndexPtr(), krr.innerIndexPtr() + krr.nonZeros());
  if (solver_ == nullptr || solver_icol_ != icol || solver_outer_ != pattern || solver_inner_ != rows) {
    solver_ = std::make_unique<SpdSolver>();
    factored_values_.clear();
    solver_icol_ = icol;
    solver_outer_ = pattern;
    solver_inner_ = rows;
  }
  SpdSolver& solver = *solver_;
  int remaining = 0;
  for (int j = 0; j < ni; ++j) remaining += fixed_[icol[j]] ? 0 : 1;
  // A repair round (integers all fixed, the same split and pattern) that changed K_RR in a few
  // columns only solves with the last factorization and a low-rank correction (see
  // solve_low_rank), on K_RR with the regularization of that factorization.
  const double regularization = 1e-9 * mean_diag;
  constexpr double kChanged = 1e-13;  // relative change of an entry beyond round-off
  std::vector<int> changed;
  Eigen::MatrixXd change;
  SpMat krr_low_rank;
  bool low_rank = false;
  if (nr > 0 && !round_integers && remaining == 0 &&
      static_cast<Eigen::Index>(factored_values_.size()) == krr.nonZeros()) {
    krr_low_rank = krr;
    for (int j = 0; j < nr; ++j) krr_low_rank.coeffRef(j, j) += factored_regularization_ - regularization;
    const double* now = krr_low_rank.valuePtr();
    const int* outer = krr_low_rank.outerIndexPtr();
    std::vector<int> position(nr, -1);
    for (int j = 0; j < nr && static_cast<int>(changed.size()) <= kLowRankColumns; ++j) {
      for (int q = outer[j]; q < outer[j + 1]; ++q) {
        if (std::abs(now[q] - factored_values_[q]) > kChanged * std::abs(factored_values_[q])) {
          position[j] = static_cast<int>(changed.size());
          changed.push_back(j);
          break;
        }
      }
    }
    if (static_cast<int>(changed.size()) <= kLowRankColumns) {
      low_rank = true;
      const int nc = static_cast<int>(changed.size());
      change = Eigen::MatrixXd::Zero(nc, nc);
      const int* inner = krr_low_rank.innerIndexPtr();
      for (int a_ = 0; a_ < nc && low_rank; ++a_) {
        const int j = changed[a_];
        for (int q = outer[j]; q < outer[j + 1]; ++q) {
          const double d = now[q] - factored_values_[q];
          if (!(std::abs(d) > kChanged * std::abs(factored_values_[q]))) continue;  // round-off
          if (position[inner[q]] < 0) {
            low_rank = false;  // not symmetric in its changes: refactorize
            break;
          }
          change(position[inner[q]], a_) = d;
        }
      }
    }
  }
  auto factorize_krr = [&]() -> Status {
    QC_RETURN_IF_ERROR(solver.factorize(krr));
    ++stats_.solves;
    factored_values_.assign(krr.valuePtr(), krr.valuePtr() + krr.nonZeros());
    factored_regularization_ = regularization;
    return Status::ok();
  };
  if (nr > 0 && !low_rank) QC_RETURN_IF_ERROR(factorize_krr());
  Eigen::MatrixXd schur = kii;
  Eigen::VectorXd g = ri;
  if (nr > 0 && remaining > 0) {
    const SpMat kir = kri.transpose();
    const Eigen::VectorXd z = solver.solve(rr);
    g -= kir * z;
    QC_RETURN_IF_ERROR(check_progress(progress, kStage, 0.1));
    schur -= solver.inverse_form(kri);
  }
  if (!schur.allFinite() || !g.allFinite()) {
    return Status(StatusCode::kInternal, kStage, "the parameterization solve diverged");
  }
  Eigen::VectorXd yi = Eigen::VectorXd::Zero(ni);
  for (int j = 0; j < ni; ++j) {
    if (fixed_[icol[j]]) yi[j] = fixed_value_[icol[j]];
  }
  if (rhs_scale) {
    // The relaxed minimizer: the free integers from the dense Schur system, then the reals.
    std::vector<int> free_pos;
    for (int j = 0; j < ni; ++j) {
      if (!fixed_[icol[j]]) free_pos.push_back(j);
    }
    const int nf = static_cast<int>(free_pos.size());
    Eigen::VectorXd relaxed_i = yi;
    if (nf > 0) {
      Eigen::MatrixXd s_ff(nf, nf);
      Eigen::VectorXd rhs_f(nf);
      for (int a_ = 0; a_ < nf; ++a_) {
        rhs_f[a_] = g[free_pos[a_]];
        for (int j = 0; j < ni; ++j) {
          if (fixed_[icol[j]]) rhs_f[a_] -= schur(free_pos[a_], j) * yi[j];
        }
        for (int b_ = 0; b_ < nf; ++b_) s_ff(a_, b_) = schur(free_pos[a_], free_pos[b_]);
      }
      const Eigen::VectorXd y_f = s_ff.ldlt().solve(rhs_f);
      for (int a_ = 0; a_ < nf; ++a_) relaxed_i[free_pos[a_]] = y_f[a_];
    }
    Eigen::VectorXd y(m);
    if (nr > 0) {
      const Eigen::VectorXd yr = solver.solve(rr - kri * relaxed_i);
      for (int col = 0; col < m; ++col) {
        if (rpos[col] >= 0) y[col] = yr[rpos[col]];
      }
    }
    for (int j = 0; j < ni; ++j) y[icol[j]] = relaxed_i[j];
    const double scale = rhs_scale(p_ * y + c_);
    if (!std::isfinite(scale)) return Status(StatusCode::kInternal, kStage, "the right-hand side scale is not finite");
    // The same system with b scaled: r, then g, again (one more solve, no factorization).
    const Eigen::VectorXd r2 = scale * r_b + r_c;
    for (int col = 0; col < m; ++col) (rpos[col] >= 0 ? rr[rpos[col]] : ri[ipos[col]]) = r2[col];
    g = ri;
    if (nr > 0 && ni > 0) g -= kri.transpose() * solver.solve(rr);
  }
  QC_RETURN_IF_ERROR(round_greedy(schur, g, icol, remaining, options, progress, yi));
  // The real unknowns with the integers fixed.
  Eigen::VectorXd y(m);
  if (nr > 0) {
    const Eigen::VectorXd rhs = rr - kri * yi;
    Eigen::VectorXd yr;
    if (low_rank && solve_low_rank(solver, krr_low_rank, changed, change, rhs, yr)) {
      ++stats_.low_rank_solves;
    } else {
      if (low_rank) QC_RETURN_IF_ERROR(factorize_krr());
      yr = solver.solve(rhs);
    }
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
