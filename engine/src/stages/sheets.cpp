#include "stages/sheets.h"

#include <Eigen/Eigenvalues>
#include <algorithm>
#include <cmath>
#include <limits>
#include <map>
#include <numeric>

#include "parallel.h"

namespace quadcloud {
namespace {

// A point's neighbourhood plane and, when the neighbourhood straddles two sheets, which side of the
// threshold between them (offsets along `normal` from `centre`) is the point's.
struct SidePlane {
  Vec3 centre = Vec3::Zero();
  Vec3 normal = Vec3::UnitZ();
  double threshold = 0;
  bool straddles = false;
  bool above = false;  // the point's own side
};

// Whether `p` is on the plane's point's side (always, when the neighbourhood is one sheet).
bool on_side(const SidePlane& plane, const Vec3& p) {
  return !plane.straddles || ((p - plane.centre).dot(plane.normal) > plane.threshold) == plane.above;
}

// One-dimensional two-means of z[0..k) from 0 (the mean): the threshold, the clusters' means and
// sizes, and their pooled in-cluster standard deviation; false when a cluster is empty.
struct TwoMeans {
  double threshold = 0, lo = 0, hi = 0, deviation = 0;
  int n_lo = 0, n_hi = 0;
};
bool two_means(const double* z, int k, TwoMeans& m) {
  m.threshold = 0;
  for (int iteration = 0; iteration < 16; ++iteration) {
    m.lo = m.hi = 0;
    m.n_lo = m.n_hi = 0;
    for (int j = 0; j < k; ++j) {
      if (z[j] > m.threshold) {
        m.hi += z[j];
        ++m.n_hi;
      } else {
        m.lo += z[j];
        ++m.n_lo;
      }
    }
    if (m.n_lo == 0 || m.n_hi == 0) return false;
    m.lo /= m.n_lo;
    m.hi /= m.n_hi;
    const double next = (m.lo + m.hi) / 2;
    if (next == m.threshold) break;
    m.threshold = next;
  }
  double ss = 0;
  for (int j = 0; j < k; ++j) {
    const double d = z[j] - (z[j] > m.threshold ? m.hi : m.lo);
    ss += d * d;
  }
  m.deviation = std::sqrt(ss / std::max(1, k - 2));
  return true;
}

// Rounds of split and refit: the normal of two parallel sheets is that of the scatter of each
// cluster about its own centroid (the whole neighbourhood's PCA normal tilts: two sheets 2 spacings
// apart put a third of its variance across them, and in places more than one in-plane axis has).
constexpr int kSheetRefits = 3;

// The two-means split of the offsets of pts[0..k) along `normal` from `c`, refit kSheetRefits times;
// its separation in in-cluster deviations.
double split_along(const Vec3* pts, int k, const Vec3& c, Vec3& normal, TwoMeans& m, double* z) {
  Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> eig;
  for (int round = 0;; ++round) {
    for (int j = 0; j < k; ++j) z[j] = (pts[j] - c).dot(normal);
    if (!two_means(z, k, m)) return 0;
    if (round == kSheetRefits) break;
    Vec3 centre[2] = {Vec3::Zero(), Vec3::Zero()};
    for (int j = 0; j < k; ++j) centre[z[j] > m.threshold] += pts[j];
    centre[0] /= m.n_lo;
    centre[1] /= m.n_hi;
    Eigen::Matrix3d within = Eigen::Matrix3d::Zero();
    for (int j = 0; j < k; ++j) {
      const Vec3 d = pts[j] - centre[z[j] > m.threshold];
      within += d * d.transpose();
    }
    eig.computeDirect(within);
    normal = eig.eigenvectors().col(0);
  }
  if (std::min(m.n_lo, m.n_hi) < kSheetMinClusterShare * k) return 0;
  return m.deviation > 0 ? (m.hi - m.lo) / m.deviation : std::numeric_limits<double>::infinity();
}

// A split this well separated (in-cluster deviations) is taken without trying the other axes: the
// split of the 60k clean sheets in 0.80-0.96 s instead of 1.71-1.76 (3 interleaved pairs, machine
// loaded), the same sheets.
constexpr double kSheetClearSeparation = 2 * kSheetSeparation;

// The plane of pts[0..k) (pts[0] the point itself) and the two-means split of its offsets that
// separates best, from each axis of the neighbourhood's PCA (the normal's first).
SidePlane side_plane(const Vec3* pts, int k) {
  SidePlane plane;
  if (k < 3) return plane;
  const PointsPca pca = points_pca(pts, k);
  const Vec3& c = pca.centre;
  const Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d>& eig = pca.axes;
  plane.centre = c;
  plane.normal = eig.eigenvectors().col(0);
  const double extent = std::sqrt(std::max(0.0, eig.eigenvalues()(2)));
  double z[kSheetNeighbours], best_z[kSheetNeighbours];
  double best = -1;
  TwoMeans best_m;
  for (int axis = 0; axis < 3; ++axis) {
    Vec3 normal = eig.eigenvectors().col(axis);
    TwoMeans m;
    const double separation = split_along(pts, k, c, normal, m, z);
    if (separation <= best) continue;
    best = separation;
    best_m = m;
    plane.normal = normal;
    std::copy(z, z + k, best_z);
    if (best >= kSheetClearSeparation) break;  // two layers for sure: no other axis needed
  }
  if (!(best >= kSheetSeparation) || !(best_m.hi - best_m.lo > 1e-9 * extent)) return plane;
  plane.threshold = best_m.threshold;
  plane.straddles = true;
  plane.above = best_z[0] > best_m.threshold;
  return plane;
}

int32_t find_root(std::vector<int32_t>& parent, int32_t a) {
  while (parent[a] != a) {
    parent[a] = parent[parent[a]];
    a = parent[a];
  }
  return a;
}

}  // namespace

StatusOr<SheetSplit> split_sheets(const KnnIndex& index, Progress* progress) {
  const std::size_t n = index.size();
  const std::vector<Vec3>& points = index.points();
  SheetSplit split;
  std::vector<int32_t> all(n);
  std::iota(all.begin(), all.end(), 0);
  if (n < static_cast<std::size_t>(2 * kSheetNeighbours)) {
    split.sheets.push_back(std::move(all));
    return split;
  }
  const int k = kSheetNeighbours;
  std::vector<SidePlane> planes(n);
  std::vector<int32_t> neighbours(n * k, -1);
  parallel_for(static_cast<int64_t>(n), [&](int64_t i) {
    double d2[kSheetNeighbours];
    Vec3 pts[kSheetNeighbours];
    int32_t* idx = &neighbours[static_cast<std::size_t>(i) * k];
    const int found = index.knn(points[i], k, idx, d2, pts);
    // The point itself first (a duplicate may sort before it).
    for (int m = 0; m < found; ++m) {
      if (idx[m] == i) {
        std::swap(idx[m], idx[0]);
        std::swap(pts[m], pts[0]);
        break;
      }
    }
    planes[i] = side_plane(pts, found);
  });
  QC_RETURN_IF_ERROR(check_progress(progress, "sheets", 0.5));

  // A split along a normal that most straddling neighbours do not share is a chance gap in the
  // sampling, not the sheets (a point of the 60k sheets of seed 2, its normal 40 degrees off, joined
  // them): the point is taken not to straddle.
  std::vector<char> agrees(n, 1);
  parallel_for(static_cast<int64_t>(n), [&](int64_t i) {
    if (!planes[i].straddles) return;
    int straddling = 0, parallel = 0;
    for (int m = 1; m < k; ++m) {
      const int32_t j = neighbours[static_cast<std::size_t>(i) * k + m];
      if (j < 0 || !planes[j].straddles) continue;
      ++straddling;
      parallel += std::abs(planes[i].normal.dot(planes[j].normal)) >= kSheetNormalAgreement;
    }
    agrees[i] = 2 * parallel >= straddling;
  });
  for (std::size_t i = 0; i < n; ++i) planes[i].straddles = planes[i].straddles && agrees[i];
  // A point whose own neighbourhood reads as one sheet among neighbours whose neighbourhoods mostly
  // straddle two is unsure (on the test's 60k-point sheets 2 spacings apart, 3% of the points; two
  // such points across the gap joined the sheets): it joins no piece here, and goes to the sheet of
  // its nearest neighbour below, like the points of the smaller pieces.
  std::vector<char> unsure(n, 0);
  parallel_for(static_cast<int64_t>(n), [&](int64_t i) {
    if (planes[i].straddles) return;
    int straddling = 0, found = 0;
    for (int m = 0; m < k; ++m) {
      const int32_t j = neighbours[static_cast<std::size_t>(i) * k + m];
      if (j < 0) continue;
      ++found;
      straddling += planes[j].straddles;
    }
    unsure[i] = 2 * straddling >= found;
  });
  // Points that keep each other (each on the other's side) are one sheet.
  std::vector<int32_t> parent(n);
  std::iota(parent.begin(), parent.end(), 0);
  for (std::size_t i = 0; i < n; ++i) {
    split.straddling_points += planes[i].straddles;
    if (unsure[i]) continue;
    for (int m = 0; m < k; ++m) {
      const int32_t j = neighbours[i * k + m];
      if (j < 0 || static_cast<std::size_t>(j) == i || unsure[j]) continue;
      if (!on_side(planes[i], points[j]) || !on_side(planes[j], points[i])) continue;
      const int32_t a = find_root(parent, static_cast<int32_t>(i)), b = find_root(parent, j);
      if (a != b) parent[std::max(a, b)] = std::min(a, b);
    }
  }
  std::vector<int32_t> root(n), size(n, 0);
  for (std::size_t i = 0; i < n; ++i) ++size[root[i] = find_root(parent, static_cast<int32_t>(i))];
  // The sheets: the pieces of at least kSheetMinShare of the points, largest first (ties: first point).
  std::vector<int32_t> big;
  for (std::size_t i = 0; i < n; ++i) {
    if (root[i] == static_cast<int32_t>(i) && size[i] >= kSheetMinShare * static_cast<double>(n)) {
      big.push_back(static_cast<int32_t>(i));
    }
  }
  if (big.size() < 2) {
    split.sheets.push_back(std::move(all));
    return split;
  }
  std::stable_sort(big.begin(), big.end(), [&](int32_t a, int32_t b) { return size[a] > size[b]; });
  std::vector<int32_t> label(n, -1);
  for (std::size_t s = 0; s < big.size(); ++s) {
    for (std::size_t i = 0; i < n; ++i) {
      if (root[i] == big[s]) label[i] = static_cast<int32_t>(s);
    }
  }
  // The unsure points and those of the smaller pieces: the sheet of their nearest neighbour that has
  // one, each on the other's side; pass by pass (each pass reads the labels of the one before, so
  // the order of points does not count). Those left, the sheet of their nearest neighbour with one.
  for (const bool mutual : {true, false}) {
    for (bool changed = true; changed;) {
      changed = false;
      std::vector<int32_t> next = label;
      for (std::size_t i = 0; i < n; ++i) {
        if (label[i] >= 0) continue;
        for (int m = 0; m < k; ++m) {
          const int32_t j = neighbours[i * k + m];
          if (j < 0 || label[j] < 0 || !on_side(planes[i], points[j])) continue;
          if (mutual && !on_side(planes[j], points[i])) continue;
          next[i] = label[j];
          ++split.reassigned_points;
          changed = true;
          break;
        }
      }
      label = std::move(next);
    }
  }
  split.sheets.assign(big.size(), {});
  for (std::size_t i = 0; i < n; ++i) {
    if (label[i] >= 0) {
      split.sheets[label[i]].push_back(static_cast<int32_t>(i));
    } else {
      ++split.dropped_points;
    }
  }
  QC_RETURN_IF_ERROR(check_progress(progress, "sheets", 1.0));
  return split;
}

bool sheets_are_scans(const SheetSplit& split, const std::vector<uint32_t>& scan_of) {
  if (split.sheets.size() < 2) return false;
  std::vector<uint32_t> majority;
  for (const std::vector<int32_t>& sheet : split.sheets) {
    std::map<uint32_t, std::size_t> count;
    for (int32_t i : sheet) {
      if (static_cast<std::size_t>(i) >= scan_of.size()) return false;
      ++count[scan_of[i]];
    }
    const auto best = std::max_element(count.begin(), count.end(),
                                       [](const auto& a, const auto& b) { return a.second < b.second; });
    if (best == count.end() || static_cast<double>(best->second) < kSheetScanShare * static_cast<double>(sheet.size())) {
      return false;
    }
    if (std::find(majority.begin(), majority.end(), best->first) != majority.end()) return false;
    majority.push_back(best->first);
  }
  return true;
}

}  // namespace quadcloud
