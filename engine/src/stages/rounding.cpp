#include "stages/rounding.h"

#include <dlfcn.h>
#include <suitesparse/cholmod.h>

#include <Eigen/Dense>
#include <Eigen/SparseCholesky>
#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>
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
    cholmod_finish(&common);
  }
};

namespace {

// A factor P A P^T = L D L^T in compressed columns: column j holds its entries at p[j] ..
// p[j] + count(j) - 1, the diagonal first when `diagonal_first`, then rows > j. L is unit (the
// diagonal entry, if stored, is D's) unless `ll`, where the diagonal entry is L's and D = I. D is
// the stored diagonal or `d`.
struct LowerFactor {
  const int* p = nullptr;
  const int* nz = nullptr;  // entries per column, or null: p[j + 1] - p[j]
  const int* i = nullptr;
  const double* x = nullptr;
  bool diagonal_first = false;
  bool ll = false;
  const double* d = nullptr;
  std::vector<int> new_of_old;  // P: row r of A is row new_of_old[r] of P A P^T
  std::vector<int> parent;      // elimination tree: the smallest row > j of column j, -1 at a root

  int begin(int j) const { return p[j] + (diagonal_first ? 1 : 0); }
  int end(int j) const { return nz != nullptr ? p[j] + nz[j] : p[j + 1]; }
  double diagonal(int j) const { return d != nullptr ? d[j] : x[p[j]]; }
  void build_tree(int n) {
    parent.assign(n, -1);
    for (int j = 0; j < n; ++j) {
      int low = n;
      for (int q = begin(j); q < end(j); ++q) low = std::min(low, i[q]);
      if (low < n) parent[j] = low;
    }
  }
};

// Column c of W = D^-1/2 L^-1 P B, as (row, value) over its whole reach: the rows it reaches are
// the elimination-tree ancestors of B's nonzeros; `stack` collects them in a topological order (each path pushed in
// front of the earlier ones, below the node it stopped at). `work` and `mark` (n zeros) come back
// clean; `path` and `stack` hold n ints.
void forward_column(const LowerFactor& f, const Eigen::SparseMatrix<double>& b, int c, std::vector<double>& work,
                    std::vector<char>& mark, std::vector<int>& path, std::vector<int>& stack,
                    std::vector<std::pair<int, double>>& out) {
  const int n = static_cast<int>(stack.size());
  int top = n;
  for (Eigen::SparseMatrix<double>::InnerIterator it(b, c); it; ++it) {
    const int start = f.new_of_old[it.row()];
    work[start] += it.value();
    int len = 0;
    for (int j = start; j >= 0 && !mark[j]; j = f.parent[j]) {
      mark[j] = 1;
      path[len++] = j;
    }
    while (len > 0) stack[--top] = path[--len];
  }
  for (int t = top; t < n; ++t) {
    const int j = stack[t];
    if (f.ll) work[j] /= f.x[f.p[j]];
    const double xj = work[j];
    if (xj == 0) continue;
    for (int q = f.begin(j), e = f.end(j); q < e; ++q) work[f.i[q]] -= f.x[q] * xj;
  }
  out.clear();
  for (int t = top; t < n; ++t) {
    const int j = stack[t];
    out.emplace_back(j, f.ll ? work[j] : work[j] / std::sqrt(f.diagonal(j)));  // zeros too: whole reach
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
    // The simplicial factor as it is (LDL^T, or LL^T), read in place: no copy, no conversion.
    const cholmod_factor* l = m.factor;
    if (l == nullptr || l->is_super || l->xtype != CHOLMOD_REAL) {
      return Eigen::MatrixXd::Constant(k, k, std::numeric_limits<double>::quiet_NaN());
    }
    f.p = static_cast<const int*>(l->p);
    f.nz = static_cast<const int*>(l->nz);
    f.i = static_cast<const int*>(l->i);
    f.x = static_cast<const double*>(l->x);
    f.diagonal_first = true;
    f.ll = l->is_ll != 0;
    const int* perm = static_cast<const int*>(l->Perm);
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
  f.build_tree(m.n);
  std::vector<std::vector<std::pair<int, double>>> columns(k);
  parallel_for_chunks(
      k,
      [&](int64_t begin, int64_t end) {
        std::vector<double> work(m.n, 0.0);
        std::vector<char> mark(m.n, 0);
        std::vector<int> path(m.n), stack(m.n);
        for (int64_t c = begin; c < end; ++c) {
          forward_column(f, b, static_cast<int>(c), work, mark, path, stack, columns[c]);
        }
      },
      8);
  // W^T W by rows of W. A row's columns (those whose reach contains it) include those of its
  // descendants, so along a chain of the tree rows of equal count have the same columns: each such
  // group is one dense block G (rows x its columns), and W^T W the sum of the small G^T G.
  std::vector<int> offset(m.n + 1, 0);
  for (const auto& column : columns) {
    for (const auto& entry : column) ++offset[entry.first + 1];
  }
  for (int r = 0; r < m.n; ++r) offset[r + 1] += offset[r];
  std::vector<std::pair<int, double>> by_row(offset[m.n]);  // per row, by column
  {
    std::vector<int> fill(offset.begin(), offset.end() - 1);
    for (int c = 0; c < k; ++c) {
      for (const auto& [row, value] : columns[c]) by_row[fill[row]++] = {c, value};
    }
  }
  struct Group {
    int first, rows, count;
  };
  std::vector<Group> groups;
  double total_work = 0;
  for (int r = 0; r < m.n;) {
    const int count = offset[r + 1] - offset[r];
    int last = r;
    while (last + 1 < m.n && f.parent[last] == last + 1 && offset[last + 2] - offset[last + 1] == count) ++last;
    if (count > 0) {
      groups.push_back({r, last - r + 1, count});
      total_work += static_cast<double>(last - r + 1) * count * count;
    }
    r = last + 1;
  }
  // Two parts of about equal work, each summed into its own matrix (fixed split: deterministic).
  std::size_t split = 0;
  for (double work = 0; split < groups.size() && 2 * work < total_work; ++split) {
    work += static_cast<double>(groups[split].rows) * groups[split].count * groups[split].count;
  }
  Eigen::MatrixXd form = Eigen::MatrixXd::Zero(k, k), form2 = Eigen::MatrixXd::Zero(k, k);
  auto accumulate = [&](std::size_t g0, std::size_t g1, Eigen::MatrixXd& out) {
    Eigen::MatrixXd block, local;
    for (std::size_t gi = g0; gi < g1; ++gi) {
      const Group& g = groups[gi];
      const std::pair<int, double>* cols = &by_row[offset[g.first]];
      if (g.rows < 8) {  // a few rows: straight into `out`, down its columns
        for (int t = 0; t < g.rows; ++t) {
          const std::pair<int, double>* row = &by_row[offset[g.first + t]];
          for (int b2 = 0; b2 < g.count; ++b2) {
            double* column = &out(0, row[b2].first);
            const double vb = row[b2].second;
            for (int a = b2; a < g.count; ++a) column[row[a].first] += row[a].second * vb;
          }
        }
        continue;
      }
      block.resize(g.rows, g.count);
      for (int t = 0; t < g.rows; ++t) {
        const std::pair<int, double>* row = &by_row[offset[g.first + t]];
        for (int a = 0; a < g.count; ++a) block(t, a) = row[a].second;
      }
      local.setZero(g.count, g.count);
      local.selfadjointView<Eigen::Lower>().rankUpdate(block.transpose());
      for (int b2 = 0; b2 < g.count; ++b2) {
        for (int a = b2; a < g.count; ++a) out(cols[a].first, cols[b2].first) += local(a, b2);
      }
    }
  };
  parallel_for_chunks(
      2,
      [&](int64_t begin, int64_t end) {
        for (int64_t part = begin; part < end; ++part) {
          if (part == 0) {
            accumulate(0, split, form);
          } else {
            accumulate(split, groups.size(), form2);
          }
        }
      },
      total_work >= 4e6 ? 1 : 2);
  form += form2;
  form.triangularView<Eigen::StrictlyUpper>() = form.transpose();
  return form;
}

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
