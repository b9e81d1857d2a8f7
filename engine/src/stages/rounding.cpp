#include "stages/rounding.h"

#include <dlfcn.h>
#include <suitesparse/cholmod.h>

#include <Eigen/Dense>
#include <Eigen/SparseCholesky>
#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>
#include <map>
#include <mutex>
#include <string>
#include <vector>

#include "parallel.h"

namespace quadcloud::param {
namespace {

constexpr char kStage[] = "rounding";
constexpr double kZero = 1e-12;

// CHOLMOD's BLAS (OpenBLAS) and OpenMP threads: one each. The systems are at the output's
// resolution, where more threads did not lower the wall time and spun on the other core (measured,
// armadillo-100k: user + system CPU 3.9 s -> 2.8 s, wall unchanged), the core the server's other
// worker needs. Looked up at run time: the system BLAS may be another implementation.
void limit_library_threads() {
  static std::once_flag blas_once;
  std::call_once(blas_once, [] {
    if (auto* set = reinterpret_cast<void (*)(int)>(dlsym(RTLD_DEFAULT, "openblas_set_num_threads"))) set(1);
  });
  thread_local bool omp_done = false;  // an OpenMP setting of the calling thread
  if (omp_done) return;
  omp_done = true;
  if (auto* set = reinterpret_cast<void (*)(int)>(dlsym(RTLD_DEFAULT, "omp_set_num_threads"))) set(1);
}

}  // namespace

struct SpdSolver::Impl {
  bool use_cholmod = false;
  bool analysed = false;
  Eigen::SimplicialLDLT<Eigen::SparseMatrix<double>> ldlt;
  cholmod_common common;
  cholmod_factor* factor = nullptr;
  cholmod_factor* simplicial = nullptr;  // a column-form copy of `factor`, made by inverse_form()
  int n = 0;

  Impl() {
    limit_library_threads();
    cholmod_start(&common);
    common.print = 0;  // the engine never prints
    // Simplicial LL^T/LDL^T: on these surface-mesh systems (supernodes small) it took 25-30% less CPU
    // than the supernodal factorization (measured, armadillo-100k at 10k quads: 79.8k unknowns 0.26 ->
    // 0.19 s, 39.6k unknowns 0.12 -> 0.09 s per factorization). CHOLMOD's choice of AMD stays
    // (METIS halved the flops but took longer, its analysis alone 0.3 s).
    common.supernodal = CHOLMOD_SIMPLICIAL;
  }
  ~Impl() {
    if (factor != nullptr) cholmod_free_factor(&factor, &common);
    if (simplicial != nullptr) cholmod_free_factor(&simplicial, &common);
    cholmod_finish(&common);
  }
};

namespace {

// A factor P A P^T = L D L^T in compressed columns: column j holds rows > j, after its diagonal
// entry when `diagonal_first` (then L is not unit and D = I), else L is unit and D is `d`.
struct LowerFactor {
  const int* p = nullptr;
  const int* i = nullptr;
  const double* x = nullptr;
  bool diagonal_first = false;
  const double* d = nullptr;
  std::vector<int> new_of_old;  // P: row r of A is row new_of_old[r] of P A P^T
};

// Column c of W = D^-1/2 L^-1 P B, as (row, value); `work` (n zeros) and `mark` (n zeros) come back clean.
void forward_column(const LowerFactor& f, const Eigen::SparseMatrix<double>& b, int c, std::vector<double>& work,
                    std::vector<char>& mark, std::vector<int>& stack, std::vector<int>& next,
                    std::vector<int>& order, std::vector<std::pair<int, double>>& out) {
  order.clear();
  // Reach of the column's nonzeros in the graph of L (depth-first, post-order).
  for (Eigen::SparseMatrix<double>::InnerIterator it(b, c); it; ++it) {
    const int start = f.new_of_old[it.row()];
    work[start] += it.value();
    if (mark[start]) continue;
    mark[start] = 1;
    stack.push_back(start);
    next.push_back(f.p[start] + (f.diagonal_first ? 1 : 0));
    while (!stack.empty()) {
      const int j = stack.back();
      int& q = next.back();
      while (q < f.p[j + 1] && mark[f.i[q]]) ++q;
      if (q < f.p[j + 1]) {
        const int child = f.i[q++];
        mark[child] = 1;
        stack.push_back(child);
        next.push_back(f.p[child] + (f.diagonal_first ? 1 : 0));
      } else {
        order.push_back(j);
        stack.pop_back();
        next.pop_back();
      }
    }
  }
  // Reverse post-order is a topological order of the triangular solve.
  out.clear();
  for (auto it = order.rbegin(); it != order.rend(); ++it) {
    const int j = *it;
    int q = f.p[j];
    if (f.diagonal_first) work[j] /= f.x[q++];
    const double xj = work[j];
    for (; q < f.p[j + 1]; ++q) work[f.i[q]] -= f.x[q] * xj;
  }
  for (const int j : order) {
    const double scale = f.d != nullptr ? 1.0 / std::sqrt(f.d[j]) : 1.0;
    if (work[j] != 0) out.emplace_back(j, work[j] * scale);
    work[j] = 0;
    mark[j] = 0;
  }
}

}  // namespace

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
  const Eigen::MatrixXd x = solve_columns(Eigen::MatrixXd(b));
  return x.col(0);
}

Eigen::MatrixXd SpdSolver::solve_columns(const Eigen::MatrixXd& b) {
  Impl& m = *impl_;
  if (!m.use_cholmod) return m.ldlt.solve(b);
  Eigen::MatrixXd out(m.n, b.cols());
  if (b.cols() == 0) return out;
  cholmod_dense rhs;
  std::memset(&rhs, 0, sizeof(rhs));
  rhs.nrow = rhs.d = static_cast<size_t>(m.n);
  rhs.ncol = static_cast<size_t>(b.cols());
  rhs.nzmax = rhs.nrow * rhs.ncol;
  rhs.x = const_cast<double*>(b.data());
  rhs.xtype = CHOLMOD_REAL;
  rhs.dtype = CHOLMOD_DOUBLE;
  cholmod_dense* x = cholmod_solve(CHOLMOD_A, m.factor, &rhs, &m.common);
  if (x == nullptr) {
    out.setConstant(std::numeric_limits<double>::quiet_NaN());
    return out;
  }
  std::memcpy(out.data(), x->x, sizeof(double) * out.size());
  cholmod_free_dense(&x, &m.common);
  return out;
}

Eigen::MatrixXd SpdSolver::inverse_form(const Eigen::SparseMatrix<double>& b) {
  Impl& m = *impl_;
  const int k = static_cast<int>(b.cols());
  LowerFactor f;
  f.new_of_old.resize(m.n);
  Eigen::SparseMatrix<double> eigen_l;
  Eigen::VectorXd eigen_d;
  if (m.use_cholmod) {
    if (m.simplicial != nullptr) cholmod_free_factor(&m.simplicial, &m.common);
    m.simplicial = cholmod_copy_factor(m.factor, &m.common);
    if (m.simplicial == nullptr ||
        !cholmod_change_factor(CHOLMOD_REAL, /*to_ll=*/1, /*to_super=*/0, /*to_packed=*/1, /*to_monotonic=*/1,
                               m.simplicial, &m.common)) {
      return Eigen::MatrixXd::Constant(k, k, std::numeric_limits<double>::quiet_NaN());
    }
    f.p = static_cast<const int*>(m.simplicial->p);
    f.i = static_cast<const int*>(m.simplicial->i);
    f.x = static_cast<const double*>(m.simplicial->x);
    f.diagonal_first = true;
    const int* perm = static_cast<const int*>(m.simplicial->Perm);
    for (int j = 0; j < m.n; ++j) f.new_of_old[perm[j]] = j;
  } else {
    eigen_l = m.ldlt.matrixL().nestedExpression();  // strictly lower, unit diagonal implied
    eigen_l.makeCompressed();
    f.p = eigen_l.outerIndexPtr();
    f.i = eigen_l.innerIndexPtr();
    f.x = eigen_l.valuePtr();
    eigen_d = m.ldlt.vectorD();  // returned by value
    f.d = eigen_d.data();
    const auto& indices = m.ldlt.permutationP().indices();
    for (int j = 0; j < m.n; ++j) f.new_of_old[j] = indices.size() == m.n ? indices[j] : j;
  }
  std::vector<std::vector<std::pair<int, double>>> columns(k);
  parallel_for_chunks(
      k,
      [&](int64_t begin, int64_t end) {
        std::vector<double> work(m.n, 0.0);
        std::vector<char> mark(m.n, 0);
        std::vector<int> stack, next, order;
        for (int64_t c = begin; c < end; ++c) {
          forward_column(f, b, static_cast<int>(c), work, mark, stack, next, order, columns[c]);
        }
      },
      8);
  // W^T W by rows of W: the rows most columns reach (the top separators of the ordering) as one
  // dense product, the others pair by pair.
  std::vector<int> count(m.n, 0);
  for (const auto& column : columns) {
    for (const auto& entry : column) ++count[entry.first];
  }
  std::vector<int> dense_row(m.n, -1);
  int dense_rows = 0;
  for (int r = 0; r < m.n; ++r) {
    if (count[r] * 8 >= k) dense_row[r] = dense_rows++;
  }
  std::vector<int> offset(m.n + 1, 0);
  for (int r = 0; r < m.n; ++r) offset[r + 1] = offset[r] + (dense_row[r] < 0 ? count[r] : 0);
  std::vector<std::pair<int, double>> by_row(offset[m.n]);
  std::vector<int> fill(offset.begin(), offset.end() - 1);
  Eigen::MatrixXd dense = Eigen::MatrixXd::Zero(dense_rows, k);
  for (int c = 0; c < k; ++c) {
    for (const auto& [row, value] : columns[c]) {
      if (dense_row[row] >= 0) {
        dense(dense_row[row], c) = value;
      } else {
        by_row[fill[row]++] = {c, value};
      }
    }
  }
  Eigen::MatrixXd form = Eigen::MatrixXd::Zero(k, k);
  if (dense_rows > 0) form.selfadjointView<Eigen::Lower>().rankUpdate(dense.transpose());
  for (int r = 0; r < m.n; ++r) {
    for (int a = offset[r]; a < offset[r + 1]; ++a) {
      for (int b2 = offset[r]; b2 < offset[r + 1]; ++b2) {
        const int ca = by_row[a].first, cb = by_row[b2].first;
        if (ca >= cb) form(ca, cb) += by_row[a].second * by_row[b2].second;
      }
    }
  }
  form.triangularView<Eigen::StrictlyUpper>() = form.transpose();
  return form;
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
                                                    Progress* progress, const RhsScale& rhs_scale) {
  using SpMat = Eigen::SparseMatrix<double>;
  if (!reduced_) build_reduction();
  const int m = static_cast<int>(column_var_.size());
  const SpMat pt = p_.transpose();
  SpMat k = pt * a * p_;
  const Eigen::VectorXd r_b = pt * b, r_c = -(pt * (a * c_));  // r = r_b + r_c, linear in b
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
    solver_icol_ = icol;
    solver_outer_ = pattern;
    solver_inner_ = rows;
  }
  SpdSolver& solver = *solver_;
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
