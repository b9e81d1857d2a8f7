#include "spd_solver.h"

#include <suitesparse/SuiteSparse_config.h>
#include <suitesparse/cholmod.h>

#include <Eigen/Dense>
#include <Eigen/SparseCholesky>
#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>
#include <new>
#include <string>
#include <vector>

#include "huge_pages.h"
#include "parallel.h"

namespace quadcloud {
namespace {
constexpr char kStage[] = "spd_solver";

// CHOLMOD's memory (all of it comes through SuiteSparse_config, and only SpdSolver uses CHOLMOD):
// blocks of kHugeBlock and more on transparent huge pages (huge_pages.h), the rest from the heap.
// The factor is the large one (6.3M entries, 75 MB, at the 1M tube's 155.9k unknowns): its first
// touch faulted once per 4 KiB (the numeric storage's setup alone 0.19-0.34 s in a microbenchmark,
// loaded; 0.13-0.24 s on huge pages; the 1M tube run's faults 144k -> 125k). Smaller blocks stay
// on the heap: rounded up to whole huge pages, the blocks of 2-16 MiB raised armadillo-1m's peak by
// 10 MiB. Each block starts with a header (its size, whether mapped); they stay 16-byte aligned.
constexpr std::size_t kHeader = 64;
constexpr std::size_t kHugeBlock = std::size_t{16} << 20;
using Bytes = HugePageAllocator<unsigned char>;
static_assert(kHugeBlock >= Bytes::kHugePage);  // so that Bytes maps every block it is given

struct BlockHeader {
  std::size_t size;
  bool mapped;
};
BlockHeader header_of(void* p) {
  BlockHeader h;
  std::memcpy(&h, static_cast<unsigned char*>(p) - kHeader, sizeof h);
  return h;
}

void* huge_malloc(std::size_t n) {
  if (n > std::numeric_limits<std::size_t>::max() - kHeader) return nullptr;
  const BlockHeader h{n, n + kHeader >= kHugeBlock};
  unsigned char* base = nullptr;
  if (h.mapped) {
    try {
      base = Bytes().allocate(n + kHeader);
    } catch (const std::bad_alloc&) {
      return nullptr;  // CHOLMOD expects null, not an exception through its C frames
    }
  } else {
    base = static_cast<unsigned char*>(::operator new(n + kHeader, std::nothrow));
    if (base == nullptr) return nullptr;
  }
  std::memcpy(base, &h, sizeof h);
  return base + kHeader;
}
void huge_free(void* p) {
  if (p == nullptr) return;
  const BlockHeader h = header_of(p);
  unsigned char* base = static_cast<unsigned char*>(p) - kHeader;
  if (h.mapped) {
    Bytes().deallocate(base, h.size + kHeader);
  } else {
    ::operator delete(base);
  }
}
void* huge_calloc(std::size_t count, std::size_t size) {
  if (size != 0 && count > std::numeric_limits<std::size_t>::max() / size) return nullptr;
  const std::size_t n = count * size;
  void* p = huge_malloc(n);
  // A fresh mapping is zero already (clearing it would only touch every page).
  if (p != nullptr && !header_of(p).mapped) std::memset(p, 0, n);
  return p;
}
void* huge_realloc(void* p, std::size_t n) {
  if (p == nullptr) return huge_malloc(n);
  void* q = huge_malloc(n);
  if (q == nullptr) return nullptr;  // p stays valid, as realloc leaves it
  std::memcpy(q, p, std::min(n, header_of(p).size));
  huge_free(p);
  return q;
}

// Installed once, before the first CHOLMOD call of the process.
void use_huge_pages_for_cholmod() {
  static const bool installed = [] {
    SuiteSparse_config.malloc_func = huge_malloc;
    SuiteSparse_config.calloc_func = huge_calloc;
    SuiteSparse_config.realloc_func = huge_realloc;
    SuiteSparse_config.free_func = huge_free;
    return true;
  }();
  (void)installed;
}
}  // namespace

struct SpdSolver::Impl {
  bool use_cholmod = false;
  bool analysed = false;
  Eigen::SimplicialLDLT<Eigen::SparseMatrix<double>> ldlt;
  cholmod_common common;
  cholmod_common second;  // the second part's workspace (split_row > 0)
  cholmod_factor* factor = nullptr;
  int n = 0;
  int split_row = 0;  // > 0: rows [0, split_row) and [split_row, n) of the factor are independent
  int parts = 0;

  Impl() {
    use_huge_pages_for_cholmod();
    for (cholmod_common* c : {&common, &second}) {
      cholmod_start(c);
      c->print = 0;  // the engine never prints
      // Simplicial LL^T/LDL^T: on these surface-mesh systems (supernodes small) it took 25-30% less
      // CPU than the supernodal factorization (measured, armadillo-100k at 10k quads: 79.8k unknowns
      // 0.26 -> 0.19 s, 39.6k unknowns 0.12 -> 0.09 s per factorization). CHOLMOD's choice of AMD
      // stays (METIS halved the flops but took longer, its analysis alone 0.3 s).
      c->supernodal = CHOLMOD_SIMPLICIAL;
    }
  }
  ~Impl() {
    if (factor != nullptr) cholmod_free_factor(&factor, &common);
    cholmod_finish(&second);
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

// Where the factor of the permuted matrix `upper` (triu(P A P^T), compressed columns) splits in
// two independent parts of about equal work: the row k at which no entry couples a row < k to a
// column >= k (then neither can the fill, and rows >= k of L only read columns >= k), the one
// nearest half the work (sum of squared column counts); 0 when there is none with at least a
// quarter of the work on each side. A system of several connected components (a parameterization
// whose u and v do not mix, as on a tube) has such rows: CHOLMOD's postordered elimination tree
// keeps each component's rows together.
int balanced_split(const cholmod_sparse& upper, const int* column_counts) {
  const int n = static_cast<int>(upper.ncol);
  const int* p = static_cast<const int*>(upper.p);
  const int* i = static_cast<const int*>(upper.i);
  std::vector<int> first_row_after(n + 1, n);  // the smallest row index in columns >= j
  for (int j = n - 1; j >= 0; --j) {
    int first = j;
    for (int q = p[j]; q < p[j + 1]; ++q) first = std::min(first, i[q]);
    first_row_after[j] = std::min(first_row_after[j + 1], first);
  }
  double total = 0;
  for (int j = 0; j < n; ++j) total += static_cast<double>(column_counts[j]) * column_counts[j];
  int best = 0;
  double best_gap = total, before = 0;
  for (int k = 1; k < n; ++k) {
    before += static_cast<double>(column_counts[k - 1]) * column_counts[k - 1];
    if (first_row_after[k] < k) continue;
    const double gap = std::abs(2 * before - total);
    if (gap < best_gap) {
      best_gap = gap;
      best = k;
    }
  }
  return best > 0 && best_gap <= 0.5 * total ? best : 0;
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
    m.parts = 1;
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
  auto failed = [](int status) {
    return Status(StatusCode::kInternal, kStage, "CHOLMOD factorization failed (status " + std::to_string(status) + ")");
  };
  // triu(P A P^T), what cholmod_factorize() hands its row-by-row factorization (cholmod_rowfac).
  auto permuted = [&]() { return cholmod_ptranspose(&view, 2, static_cast<int*>(m.factor->Perm), nullptr, 0, &m.common); };
  if (!m.analysed) {
    m.factor = cholmod_analyze(&view, &m.common);
    if (m.factor == nullptr) return Status(StatusCode::kInternal, kStage, "CHOLMOD analysis failed");
    m.analysed = true;
    if (worker_count() >= 2 && !m.factor->is_super) {
      cholmod_sparse* upper = permuted();
      if (upper == nullptr) return failed(m.common.status);
      m.split_row = balanced_split(*upper, static_cast<const int*>(m.factor->ColCount));
      cholmod_free_sparse(&upper, &m.common);
    }
  }
  if (m.split_row == 0) {
    m.parts = 1;
    cholmod_factorize(&view, m.factor, &m.common);
    if (m.common.status != CHOLMOD_OK) return failed(m.common.status);
    return Status::ok();
  }
  // The two parts at once, each with its workspace: cholmod_factorize()'s steps for a simplicial
  // LDL^T (its settings: final_asis, final_pack), with cholmod_rowfac() over each part's rows. Row k
  // of L reads only the columns of L in its part, so every entry is computed as in one pass: the
  // same factor, bit for bit. (A matrix found not positive definite in the first part sets
  // L->minor, which the second reads: only a failed factorization, an error either way.)
  cholmod_sparse* upper = permuted();
  if (upper == nullptr) return failed(m.common.status);
  cholmod_factor* l = m.factor;
  double beta[2] = {0, 0};
  m.common.status = CHOLMOD_OK;
  l->is_ll = m.common.final_ll ? 1 : 0;
  if (l->xtype == CHOLMOD_PATTERN) {
    // Numeric storage of exactly the analysed column counts (no column grows, so the parts never
    // reallocate L), as cholmod_factorize() allocates it; an empty range only converts.
    const std::size_t grow2 = m.common.grow2;
    if (m.common.final_pack) m.common.grow2 = 0;
    cholmod_rowfac(upper, nullptr, beta, 0, 0, l, &m.common);
    m.common.grow2 = grow2;
  } else {
    // A refactorization: what cholmod_rowfac() resets itself when it factors all rows at once.
    l->minor = static_cast<size_t>(m.n);
    int* column_nz = static_cast<int*>(l->nz);
    std::fill(column_nz, column_nz + m.n, 1);
  }
  if (m.common.status == CHOLMOD_OK) {
    parallel_for_chunks(
        2,
        [&](int64_t begin, int64_t end) {
          for (int64_t part = begin; part < end; ++part) {
            if (part == 0) {
              cholmod_rowfac(upper, nullptr, beta, 0, static_cast<size_t>(m.split_row), l, &m.common);
            } else {
              cholmod_rowfac(upper, nullptr, beta, static_cast<size_t>(m.split_row), static_cast<size_t>(m.n), l,
                             &m.second);
            }
          }
        },
        1);
  }
  cholmod_free_sparse(&upper, &m.common);
  m.parts = 2;
  if (m.common.status != CHOLMOD_OK) return failed(m.common.status);
  if (m.second.status != CHOLMOD_OK) return failed(m.second.status);
  return Status::ok();
}

int SpdSolver::factor_parts() const { return impl_->parts; }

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

}  // namespace quadcloud
