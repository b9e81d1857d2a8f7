#include "stages/normals.h"

#include <Eigen/Eigenvalues>
#include <algorithm>
#include <cmath>
#include <numeric>
#include <queue>
#include <tuple>

#include "morton.h"
#include "parallel.h"

namespace quadcloud {
namespace {

constexpr double kPi = 3.14159265358979323846;

Vec3 pca_normal(const std::vector<Vec3>& points, const int32_t* row, int k, std::size_t i) {
  Vec3 mean = points[i];
  int count = 1;
  for (int c = 0; c < k && row[c] >= 0; ++c, ++count) mean += points[row[c]];
  mean /= count;
  Eigen::Matrix3d cov = (points[i] - mean) * (points[i] - mean).transpose();
  for (int c = 0; c < k && row[c] >= 0; ++c) {
    const Vec3 d = points[row[c]] - mean;
    cov += d * d.transpose();
  }
  Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> eig;
  eig.computeDirect(cov);
  Vec3 n = eig.eigenvectors().col(0);
  const double len = n.norm();
  return (len > 0 && std::isfinite(len)) ? Vec3(n / len) : Vec3(0, 0, 1);
}

// Refines a PCA normal by a weighted quadratic height fit (an order-2 jet) in its frame:
// z = f + d x + e y + a x^2 + b x y + c y^2, normal ~ (-d, -e, 1). Keeps the PCA normal's sign.
Vec3 jet_normal(const std::vector<Vec3>& points, const int32_t* row, int k, std::size_t i, const Vec3& n0,
                Vec3* on_surface) {
  *on_surface = points[i];
  const Vec3 u = n0.unitOrthogonal();
  const Vec3 v = n0.cross(u);
  Eigen::Matrix<double, 6, 6> ata = Eigen::Matrix<double, 6, 6>::Zero();
  Eigen::Matrix<double, 6, 1> atb = Eigen::Matrix<double, 6, 1>::Zero();
  double h2 = 0;
  int count = 0;
  for (int c = 0; c < k && row[c] >= 0; ++c) h2 = std::max(h2, (points[row[c]] - points[i]).squaredNorm()), ++count;
  if (count < 8 || h2 <= 0) return n0;
  auto add = [&](const Vec3& d, double w) {
    const double x = d.dot(u), y = d.dot(v), z = d.dot(n0);
    Eigen::Matrix<double, 6, 1> r;
    r << 1, x, y, x * x, x * y, y * y;
    ata += w * r * r.transpose();
    atb += w * r * z;
  };
  add(Vec3::Zero(), 1.0);
  for (int c = 0; c < k && row[c] >= 0; ++c) {
    const Vec3 d = points[row[c]] - points[i];
    add(d, std::exp(-d.squaredNorm() / h2));
  }
  // Scale-free damping of the quadratic terms keeps near-degenerate neighbourhoods stable.
  for (int t = 3; t < 6; ++t) ata(t, t) += 1e-9 * h2 * h2;
  const Eigen::Matrix<double, 6, 1> x = ata.ldlt().solve(atb);
  if (!x.allFinite()) return n0;
  const Vec3 n = (n0 - x[1] * u - x[2] * v).normalized();
  if (!n.allFinite()) return n0;
  *on_surface = points[i] + x[0] * n0;
  return n;
}

// Two planes through a crease (issue 13: acute sharp edges). Near an edge where two faces meet at a
// sharp angle a point's neighbourhood holds points of both faces: one plane fits neither, and the
// PCA normal there lies across the wedge (for a dihedral under 90 degrees, perpendicular to its
// bisector), so a point of either face takes a normal off its own face's and, oriented by Hoppe's
// rule (which makes neighbouring normals agree), the normals of an acute wedge's two faces come out
// pointing the same way (their outward normals are more than 90 degrees apart). split_crease() fits
// two planes to such a neighbourhood (two-means of the offsets along the PCA normal, then rounds
// of assigning each point to its nearer plane and refitting), and tells a crease from one curved
// sheet by the residuals: the two planes' RMS residual under kCreaseResidualShare of the one
// plane's, the one plane's over kCreaseMinResidual of the neighbourhood's RMS radius, the planes
// at least kCreaseMinAngleDeg apart.
constexpr double kCreaseResidualShare = 0.035;
constexpr double kCreaseMinResidual = 0.1;
constexpr double kCreaseMinAngleDeg = 15;
constexpr int kCreaseRounds = 8;
constexpr int kCreaseMinPlanePoints = 5;  // a plane of fewer fits any points
// Neighbours (with the point) in the fit: at 17 a third of the points within 2 spacings of a 45
// degree edge read as no crease (one face held fewer than kCreaseMinPlanePoints), at 32 under 6%.

struct Crease {
  bool found = false;  // two planes
  bool acute = false;  // ... whose half-planes open at under kAcuteCreaseDeg
  Vec3 centre[2] = {Vec3::Zero(), Vec3::Zero()};
  Vec3 normal[2] = {Vec3::UnitZ(), Vec3::UnitZ()};
  Vec3 away[2] = {Vec3::Zero(), Vec3::Zero()};  // in each plane, from the crease line into its points
  // The frame of a point on plane `own`: its normal, and the other plane's normal signed to be
  // consistent with it (one surface through the crease: n_own . away_other and n_other . away_own
  // have the same sign, both negative on a convex edge, both positive on a concave one).
  Vec3 line_point = Vec3::Zero(), line_direction = Vec3::UnitZ();
  double rms_radius = 0;
  CreaseFrame frame(int own, const Vec3& p) const {
    CreaseFrame f;
    const Vec3 r = p - line_point;
    const double dist = (r - r.dot(line_direction) * line_direction).norm();
    f.offset = rms_radius > 0 ? std::min(1.0, dist / rms_radius) : 1.0;
    f.own = normal[own];
    const Vec3& other = normal[1 - own];
    const bool same = (f.own.dot(away[1 - own]) < 0) == (other.dot(away[own]) < 0);
    f.other = same ? other : Vec3(-other);
    return f;
  }
  // 0 or 1: the plane nearer `p`.
  int side(const Vec3& p) const {
    return std::abs((p - centre[1]).dot(normal[1])) < std::abs((p - centre[0]).dot(normal[0])) ? 1 : 0;
  }
};

// The plane (centre, unit normal) of pts[j] for label[j] == which; its sum of squared residuals.
double fit_plane(const Vec3* pts, const int* label, int k, int which, Vec3& centre, Vec3& normal) {
  centre = Vec3::Zero();
  int count = 0;
  for (int j = 0; j < k; ++j) {
    if (label[j] == which) centre += pts[j], ++count;
  }
  if (count < kCreaseMinPlanePoints) return -1;
  centre /= count;
  Eigen::Matrix3d cov = Eigen::Matrix3d::Zero();
  for (int j = 0; j < k; ++j) {
    if (label[j] == which) cov += (pts[j] - centre) * (pts[j] - centre).transpose();
  }
  Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> eig;
  eig.computeDirect(cov);
  normal = eig.eigenvectors().col(0).normalized();
  return std::max(0.0, eig.eigenvalues()(0));
}

Crease split_crease(const Vec3* pts, int k) {
  Crease crease;
  if (k < 2 * kCreaseMinPlanePoints || k > kCreaseNeighbours) return crease;
  int label[kCreaseNeighbours];
  for (int j = 0; j < k; ++j) label[j] = 0;
  Vec3 c, n;
  const double one = fit_plane(pts, label, k, 0, c, n);
  double r2 = 0;
  for (int j = 0; j < k; ++j) r2 += (pts[j] - c).squaredNorm();
  if (!(one > kCreaseMinResidual * kCreaseMinResidual * r2)) return crease;
  // Two-means of the offsets along the one plane's normal.
  double threshold = 0;
  for (int round = 0; round < 16; ++round) {
    double lo = 0, hi = 0;
    int n_lo = 0, n_hi = 0;
    for (int j = 0; j < k; ++j) {
      const double z = (pts[j] - c).dot(n);
      if (z > threshold) hi += z, ++n_hi;
      else lo += z, ++n_lo;
    }
    if (n_lo == 0 || n_hi == 0) return crease;
    const double next = (lo / n_lo + hi / n_hi) / 2;
    if (next == threshold) break;
    threshold = next;
  }
  for (int j = 0; j < k; ++j) label[j] = (pts[j] - c).dot(n) > threshold ? 1 : 0;
  double two = 0;
  for (int round = 0; round < kCreaseRounds; ++round) {
    const double a = fit_plane(pts, label, k, 0, crease.centre[0], crease.normal[0]);
    const double b = fit_plane(pts, label, k, 1, crease.centre[1], crease.normal[1]);
    if (a < 0 || b < 0) return crease;
    two = a + b;
    bool changed = false;
    for (int j = 0; j < k; ++j) {
      const int side = crease.side(pts[j]);
      changed = changed || side != label[j];
      label[j] = side;
    }
    if (!changed) break;
  }
  const double angle_cos = std::abs(crease.normal[0].dot(crease.normal[1]));
  crease.found = two < kCreaseResidualShare * kCreaseResidualShare * one &&
                 angle_cos < std::cos(kCreaseMinAngleDeg * kPi / 180);
  if (!crease.found) return crease;
  // The opening: the angle between the half-planes, from the crease line (the planes' intersection)
  // to each plane's points (their centroids, across the line).
  const Vec3 e = crease.normal[0].cross(crease.normal[1]).normalized();
  Eigen::Matrix3d m;
  m.row(0) = crease.normal[0].transpose();
  m.row(1) = crease.normal[1].transpose();
  m.row(2) = e.transpose();
  const Vec3 q = m.colPivHouseholderQr().solve(
      Vec3(crease.normal[0].dot(crease.centre[0]), crease.normal[1].dot(crease.centre[1]), e.dot(crease.centre[0])));
  Vec3 d[2];
  for (int side = 0; side < 2; ++side) {
    d[side] = Vec3::Zero();
    for (int j = 0; j < k; ++j) {
      if (label[j] != side) continue;
      const Vec3 r = pts[j] - q;
      d[side] += r - r.dot(e) * e;
    }
  }
  const double len = d[0].norm() * d[1].norm();
  if (len > 0) crease.away[0] = d[0].normalized(), crease.away[1] = d[1].normalized();
  crease.line_point = q;
  crease.line_direction = e;
  crease.rms_radius = std::sqrt(r2 / k);
  crease.acute = q.allFinite() && len > 0 && d[0].dot(d[1]) > std::cos(kAcuteCreaseDeg * kPi / 180) * len;
  return crease;
}

}  // namespace

Vec3 rounded_normal(const CreaseFrame& frame, const Vec3& oriented) {
  const Vec3 own = frame.own.dot(oriented) < 0 ? Vec3(-frame.own) : frame.own;
  const Vec3 other = frame.own.dot(own) < 0 ? Vec3(-frame.other) : frame.other;
  const double w = 0.5 * (1 - frame.offset);
  const Vec3 n = (1 - w) * own + w * other;
  const double len = n.norm();
  return len > 0 ? Vec3(n / len) : own;
}

double crease_agreement(const Vec3& na, const CreaseFrame* fa, const Vec3& nb, const CreaseFrame* fb) {
  const auto signed_like = [](const Vec3& v, const Vec3& n) { return v.dot(n) < 0 ? Vec3(-v) : v; };
  if (fa != nullptr) {
    // a's two faces signed like na; b's own face normal (or nb) against the nearer of them.
    const Vec3 own = signed_like(fa->own, na);
    const Vec3 other = fa->own.dot(own) < 0 ? Vec3(-fa->other) : fa->other;
    const Vec3 ref = fb != nullptr ? signed_like(fb->own, nb) : nb;
    return std::abs(ref.dot(own)) >= std::abs(ref.dot(other)) ? ref.dot(own) : ref.dot(other);
  }
  if (fb != nullptr) return crease_agreement(nb, fb, na, nullptr);
  return na.dot(nb);
}

namespace {

// With crease frames, an edge that turns the normal by more than about 11 degrees (|agreement| under
// this) and has an end without a frame is taken last, as an edge to a thin part. Where the frames
// along an acute edge leave gaps (the working points there lie inside the wedge, or their two planes
// fit too loosely) the points in them have fits across the wedge, turning a face's normal into the
// other's the short way, 20-25 degrees a step: Hoppe's rule followed them and turned the cone's whole
// base inward at 1000 quads on 6 of seeds 3-39 of its tests' sampling, which tore the surrogate where
// the crease's refit normals met the base's (5 of them refused). Now each face is reached over its
// own smooth points and the edge crossed where both ends have frames: 0 of 37 refused.
constexpr double kCreaseUnframedMinAgreement = 0.98;

// Propagates orientation over a maximum-|n_i . n_j| spanning tree of one component from `seed`.
// At a point with a crease frame (acute_crease_frames) the sign is decided on its faces' normals
// (crease_agreement), with that agreement's cost; see kCreaseUnframedMinAgreement.
void propagate(const KnnGraph& graph, int32_t seed, std::vector<Vec3>& normals, std::vector<uint8_t>& done,
               std::vector<int32_t>& members, const std::vector<uint8_t>* last,
               const std::vector<CreaseFrame>* crease) {
  const auto frame = [&](int32_t v) -> const CreaseFrame* {
    return crease != nullptr && (*crease)[v].own.squaredNorm() > 0 ? &(*crease)[v] : nullptr;
  };
  // How `to` agrees with `from` (> 0: as it is; < 0: flipped).
  const auto agreement = [&](int32_t from, int32_t to) {
    return crease_agreement(normals[from], frame(from), normals[to], frame(to));
  };
  using Item = std::pair<double, std::pair<int32_t, int32_t>>;  // (cost, (from, to))
  std::priority_queue<Item, std::vector<Item>, std::greater<Item>> heap;
  auto push_edges = [&](int32_t v) {
    for (int32_t e = graph.offsets[v]; e < graph.offsets[v + 1]; ++e) {
      const int32_t w = graph.neighbors[e];
      if (done[w]) continue;
      const double a = std::abs(agreement(v, w));
      double penalty = last && ((*last)[v] || (*last)[w]) ? 1.0 : 0.0;
      if (crease != nullptr && a < kCreaseUnframedMinAgreement && (frame(v) == nullptr || frame(w) == nullptr)) {
        penalty += 1.0;
      }
      heap.push({1.0 - a + penalty, {v, w}});
    }
  };
  done[seed] = 1;
  members.push_back(seed);
  push_edges(seed);
  while (!heap.empty()) {
    const auto [cost, edge] = heap.top();
    heap.pop();
    const auto [from, to] = edge;
    if (done[to]) continue;
    if (agreement(from, to) < 0) normals[to] = -normals[to];
    done[to] = 1;
    members.push_back(to);
    push_edges(to);
  }
}

// Orientation seams (OrientationReport::seam_*). A flipped edge joins two points whose oriented
// normals point opposite ways (the graph's |n_i . n_j| test makes them nearly antiparallel) and
// whose offset stays on the mean of their tangent planes (|d . (n_i - n_j)| / 2|d| at most
// kSeamPlaneSin): there the propagation met itself again after going around a band with a half
// twist. Where it met across a thin part or a narrow fold, the other side stands off the plane
// (|d . n| of a wall's thickness): camelhead's curled ear and armadillo's ears have such flips,
// 26-113 edges in clusters of up to 11 point spacings, some of them in-plane too. What only a
// non-orientable band has: its seam crosses the band, from its boundary to its boundary (a fin's
// tip looks like a boundary too), with one side of the band on one side of it and the other on the
// other (at a fold or a thin part the other side lies behind the point, around it).
constexpr double kSeamPlaneSin = 0.1;
// A point is on the boundary when its nearest neighbours, seen in its tangent plane, leave a gap of
// more than this around it (a boundary point's leave about 180 degrees, an interior point's of 20
// neighbours rarely over 60; with the pruned graph's neighbours instead, thin parts, whose edges to
// the other side are pruned, read as boundary).
constexpr double kSeamBoundaryGapDeg = 135.0;
// A seam point is an end when it or one of this many of its nearest neighbours is on the boundary
// (the jets tilt at a boundary: the flips there leave the plane, and a strip's seam stopped short of
// its boundary, by 1-2 spacings at 20k points).
constexpr int kSeamEndNeighbours = 6;
// A seam's two boundary ends are at least this many point spacings apart: two of the shortest edges
// (kMinEdgeInSpacings, quadrangulate.cpp), the narrowest band a mesh can cross. A closed cone on its
// base had a seam of 2 flipped pairs 3.0 spacings long at its 45 degree rim; the narrowest strips
// measured cross 25-31.
constexpr double kSeamMinEndsSpacings = 6.0;
// And at least this share of its points has the two sides apart around it (sides_around): the
// Moebius strip of bench/sweep_unseen.py 61-79% (at 100-3000 quads), with noise of 0.3 spacings 49%
// at 3000; the in-plane flips of camelhead 0-82% (its 44-82%: pieces without boundary ends),
// of armadillo-100k 0% at 1000, 5000 and 10000 quads (where a fold's other side lies behind the
// point, not beside it), the one that ran from tip to tip of a fold 4.9 spacings long included.
constexpr double kSeamMinCleanShare = 0.4;

bool on_boundary(const std::vector<Vec3>& points, const Neighborhoods& nb, const Vec3& normal, int32_t v) {
  const Vec3 e1 = normal.unitOrthogonal(), e2 = normal.cross(e1);
  std::vector<double> angles;
  const int32_t* row = nb.row(v);
  for (int c = 0; c < nb.k && row[c] >= 0; ++c) {
    if (row[c] == v) continue;
    const Vec3 d = points[row[c]] - points[v];
    angles.push_back(std::atan2(d.dot(e2), d.dot(e1)));
  }
  if (angles.size() < 2) return true;
  std::sort(angles.begin(), angles.end());
  double gap = angles.front() + 2 * kPi - angles.back();
  for (std::size_t a = 1; a < angles.size(); ++a) gap = std::max(gap, angles[a] - angles[a - 1]);
  return gap > kSeamBoundaryGapDeg * kPi / 180;
}

// Around `v` in its tangent plane, how many times its nearest neighbours go from normals that agree
// with its own to ones that point the other way (2 where a seam passes by: one side, then the other;
// more where the other side lies behind, interleaved with its own side's points).
int sides_around(const std::vector<Vec3>& points, const Neighborhoods& nb, const std::vector<Vec3>& normals, int32_t v) {
  const Vec3 e1 = normals[v].unitOrthogonal(), e2 = normals[v].cross(e1);
  std::vector<std::pair<double, bool>> around;
  const int32_t* row = nb.row(v);
  for (int c = 0; c < nb.k && row[c] >= 0; ++c) {
    if (row[c] == v) continue;
    const Vec3 d = points[row[c]] - points[v];
    around.push_back({std::atan2(d.dot(e2), d.dot(e1)), normals[row[c]].dot(normals[v]) >= 0});
  }
  std::sort(around.begin(), around.end());
  int changes = 0;
  for (std::size_t a = 0; a < around.size(); ++a) changes += around[a].second != around[(a + 1) % around.size()].second;
  return changes;
}

}  // namespace

void find_orientation_seam(const std::vector<Vec3>& points, const KnnGraph& graph, const Neighborhoods& nb,
                           const std::vector<double>& spacing, const std::vector<Vec3>& normals,
                           const std::vector<uint8_t>& crease, OrientationReport& rep) {
  // A seam end: a point on the cloud's boundary, not near an acute crease, whose faces' points leave
  // the same gap in their tangent planes (a closed cone on its base had seams "from boundary to
  // boundary" along its 45 degree rim: 2 flipped pairs between crease points, 9 just inside them).
  std::vector<uint8_t> near_crease;
  if (!crease.empty()) {
    near_crease.assign(points.size(), 0);
    for (int32_t v = 0; v < static_cast<int32_t>(points.size()); ++v) {
      if (!crease[v]) continue;
      near_crease[v] = 1;
      const int32_t* row = nb.row(v);
      for (int c = 0; c < nb.k && row[c] >= 0; ++c) near_crease[row[c]] = 1;
    }
  }
  auto boundary = [&](int32_t v) {
    return (near_crease.empty() || !near_crease[v]) && on_boundary(points, nb, normals[v], v);
  };
  auto flipped = [&](int32_t v, int32_t w) {
    if (normals[v].dot(normals[w]) >= 0) return false;
    const Vec3 d = points[w] - points[v];
    return std::abs(d.dot(normals[v] - normals[w])) <= 2 * kSeamPlaneSin * d.norm();
  };
  std::vector<int32_t> seam;  // end points of flipped edges
  for (int32_t v = 0; v < static_cast<int32_t>(points.size()); ++v) {
    for (int32_t e = graph.offsets[v]; e < graph.offsets[v + 1]; ++e) {
      if (flipped(v, graph.neighbors[e])) {
        seam.push_back(v);
        break;
      }
    }
  }
  if (seam.empty()) return;
  std::vector<uint8_t> on_seam(points.size(), 0);
  for (int32_t v : seam) on_seam[v] = 1;
  // Seams: the seam points joined when one is among the nearest neighbours of the other's (over
  // graph edges alone a sparse cloud's seam came apart: 5000 points on the strip, in 3 pieces of 32,
  // 19 and 9 points; over nearest neighbours a narrow strip's at 20k points, in 2 of 56 and 18).
  std::vector<uint8_t> seen(points.size(), 0);
  std::vector<int32_t> piece;
  for (int32_t s : seam) {
    if (seen[s]) continue;
    piece.assign(1, s);
    seen[s] = 1;
    for (std::size_t q = 0; q < piece.size(); ++q) {
      const int32_t* row = nb.row(piece[q]);
      for (int c = 0; c < nb.k && row[c] >= 0; ++c) {
        const int32_t* row2 = nb.row(row[c]);  // and the neighbours' neighbours
        for (int c2 = -1; c2 < nb.k; ++c2) {
          const int32_t w = c2 < 0 ? row[c] : row2[c2];
          if (w < 0) break;
          if (on_seam[w] && !seen[w]) seen[w] = 1, piece.push_back(w);
        }
      }
    }
    std::vector<int32_t> ends;
    std::vector<double> spacings;
    Vec3 lo = points[s], hi = points[s], centre = Vec3::Zero();
    int64_t edges = 0;
    int clean = 0;  // points with the two sides apart around them
    for (int32_t v : piece) {
      clean += sides_around(points, nb, normals, v) <= 2;
      const int32_t* row = nb.row(v);
      bool end = boundary(v);
      for (int c = 0; c < std::min(nb.k, kSeamEndNeighbours) && row[c] >= 0 && !end; ++c) end = boundary(row[c]);
      if (end) ends.push_back(v);
      spacings.push_back(spacing[v]);
      lo = lo.cwiseMin(points[v]);
      hi = hi.cwiseMax(points[v]);
      centre += points[v];
      for (int32_t e = graph.offsets[v]; e < graph.offsets[v + 1]; ++e) {
        const int32_t w = graph.neighbors[e];
        if (w > v && flipped(v, w)) ++edges;
      }
    }
    std::nth_element(spacings.begin(), spacings.begin() + spacings.size() / 2, spacings.end());
    const double median_spacing = spacings[spacings.size() / 2];
    double ends_apart = 0;
    for (std::size_t a = 0; a < ends.size(); ++a) {
      for (std::size_t b = a + 1; b < ends.size(); ++b) {
        ends_apart = std::max(ends_apart, (points[ends[a]] - points[ends[b]]).norm());
      }
    }
    if (ends_apart < kSeamMinEndsSpacings * median_spacing || clean < kSeamMinCleanShare * static_cast<double>(piece.size()) ||
        edges <= rep.seam_edges) {
      continue;
    }
    rep.seam_edges = edges;
    rep.seam_points = static_cast<int64_t>(piece.size());
    rep.seam_length = (hi - lo).norm();
    rep.seam_length_spacings = median_spacing > 0 ? rep.seam_length / median_spacing : 0.0;
    rep.seam_centre = centre / static_cast<double>(piece.size());
  }
}

StatusOr<std::vector<Vec3>> estimate_normals(const std::vector<Vec3>& points, const Neighborhoods& nb,
                                             const NormalOptions& options, Progress* progress,
                                             std::vector<Vec3>* projected) {
  const std::size_t n = points.size();
  if (nb.indices.size() != n * static_cast<std::size_t>(nb.k)) {
    return Status(StatusCode::kInvalidArgument, "normals", "neighbourhoods do not match the points");
  }
  QC_RETURN_IF_ERROR(check_progress(progress, "normals", 0.0));
  const int k = std::clamp(options.k, 2, std::max(nb.k, 2));
  std::vector<Vec3> normals(n);
  if (projected) projected->assign(points.begin(), points.end());
  parallel_for(static_cast<int64_t>(n), [&](int64_t i) {
    const Vec3 pca = pca_normal(points, nb.row(i), std::min(k, nb.k), i);
    Vec3 on_surface;
    normals[i] = options.jet ? jet_normal(points, nb.row(i), std::min(k, nb.k), i, pca, &on_surface) : pca;
    if (projected && options.jet) (*projected)[i] = on_surface;
  });
  return normals;
}

std::vector<CreaseFrame> acute_crease_frames(const KnnIndex& index, const std::vector<int32_t>* nearest) {
  const std::vector<Vec3>& points = index.points();
  const std::size_t n = points.size();
  if (nearest != nullptr && nearest->size() != n * kCreaseNeighbours) nearest = nullptr;
  // The point's nearest (count), into idx (and pts); the queries walk the tree's spatial order.
  const std::vector<uint32_t>& order = index.spatial_order();
  const auto nearest_of = [&](int64_t i, int32_t* idx, Vec3* pts) {
    if (nearest == nullptr) {
      double d2[kCreaseNeighbours];
      return index.knn(points[i], kCreaseNeighbours, idx, d2, pts);
    }
    const int32_t* row = nearest->data() + i * kCreaseNeighbours;
    int count = 0;
    for (; count < kCreaseNeighbours && row[count] >= 0; ++count) {
      idx[count] = row[count];
      if (pts != nullptr) pts[count] = points[row[count]];
    }
    return count;
  };
  std::vector<CreaseFrame> out(n);
  parallel_for(static_cast<int64_t>(n), [&](int64_t q) {
    const int64_t i = order.empty() ? q : order[q];
    int32_t idx[kCreaseNeighbours];
    Vec3 pts[kCreaseNeighbours];
    const int count = nearest_of(i, idx, pts);
    const Crease crease = split_crease(pts, count);
    if (crease.acute) out[i] = crease.frame(crease.side(points[i]), points[i]);
  }, 256);
  // An edge is a band of crease points: one with fewer than kCreaseMinNeighbours others among its
  // nearest is a chance fit (a few on camelhead's curled ears).
  std::vector<uint8_t> keep(n, 0);
  parallel_for(static_cast<int64_t>(n), [&](int64_t q) {
    const int64_t i = order.empty() ? q : order[q];
    if (out[i].own.squaredNorm() == 0) return;
    int32_t idx[kCreaseNeighbours];
    const int count = nearest_of(i, idx, nullptr);
    int others = 0;
    for (int c = 0; c < count; ++c) others += idx[c] != i && out[idx[c]].own.squaredNorm() > 0;
    keep[i] = others >= kCreaseMinNeighbours;
  }, 256);
  for (std::size_t i = 0; i < n; ++i) {
    if (!keep[i]) out[i] = CreaseFrame();
  }
  return out;
}

Status orient_normals(const std::vector<Vec3>& points, const KnnGraph& graph, const std::vector<double>& spacing,
                      const std::vector<Vec3>& input_normals, const NormalOptions& options,
                      std::vector<Vec3>& normals, OrientationReport* report, Progress* progress,
                      const std::vector<uint8_t>* last, const std::vector<CreaseFrame>* crease_normals) {
  const std::size_t n = points.size();
  if (last && last->size() != n) last = nullptr;
  if (crease_normals && crease_normals->size() != n) crease_normals = nullptr;
  if (normals.size() != n || graph.num_points() != n || spacing.size() != n) {
    return Status(StatusCode::kInvalidArgument, "normals", "points, normals, spacing and graph differ in size");
  }
  OrientationReport local;
  OrientationReport& rep = report ? *report : local;
  rep = OrientationReport();
  const bool has_input = options.use_input_normals && input_normals.size() == n && n > 0;

  // Trust the input's directions only if most of them agree with the fit.
  if (has_input) {
    const double cos_agree = std::cos(options.input_agreement_deg * kPi / 180.0);
    int64_t agree = 0;
    for (std::size_t i = 0; i < n; ++i) {
      const double len = input_normals[i].norm();
      if (len > 0 && std::abs(input_normals[i].dot(normals[i])) >= cos_agree * len) ++agree;
    }
    if (agree >= options.input_trust_fraction * n) {
      rep.input_directions_used = true;
      for (std::size_t i = 0; i < n; ++i) {
        const double len = input_normals[i].norm();
        if (len > 0 && std::abs(input_normals[i].dot(normals[i])) >= cos_agree * len) normals[i] = input_normals[i] / len;
      }
    }
  }
  Vec3 centroid = Vec3::Zero();
  for (const Vec3& p : points) centroid += p;
  if (n > 0) centroid /= static_cast<double>(n);

  std::vector<uint8_t> done(n, 0);
  std::vector<int32_t> members;
  for (std::size_t s = 0; s < n; ++s) {
    if (done[s]) continue;
    if (!graph.active(s)) {
      done[s] = 1;
      if (normals[s].dot(points[s] - centroid) < 0) normals[s] = -normals[s];
      continue;
    }
    QC_RETURN_IF_ERROR(check_progress(progress, "normals", 0.5 + 0.5 * static_cast<double>(s) / n));
    // Seed at the component's point farthest from its centroid: its normal points away from it.
    members.clear();
    // First pass: collect the component (BFS) to find its centroid and farthest point.
    std::vector<int32_t> comp{static_cast<int32_t>(s)};
    done[s] = 2;
    for (std::size_t q = 0; q < comp.size(); ++q) {
      const int32_t v = comp[q];
      for (int32_t e = graph.offsets[v]; e < graph.offsets[v + 1]; ++e) {
        const int32_t w = graph.neighbors[e];
        if (done[w] == 0) {
          done[w] = 2;
          comp.push_back(w);
        }
      }
    }
    Vec3 c = Vec3::Zero();
    for (int32_t v : comp) c += points[v];
    c /= static_cast<double>(comp.size());
    int32_t seed = comp[0];
    double best = -1;
    bool best_thin = true;  // a seed off the thin parts when there is one
    for (int32_t v : comp) {
      const double d = (points[v] - c).squaredNorm();
      const bool v_thin = last && (*last)[v];
      if ((best_thin && !v_thin) || (v_thin == best_thin && d > best)) best = d, seed = v, best_thin = v_thin;
    }
    for (int32_t v : comp) done[v] = 0;
    if (normals[seed].dot(points[seed] - c) < 0) normals[seed] = -normals[seed];
    propagate(graph, seed, normals, done, members, last, crease_normals);

    // One global sign: signed volume (divergence theorem) on closed surfaces, else the input's vote.
    double volume = 0, volume_abs = 0;
    int64_t input_agree = 0, input_count = 0;
    for (int32_t v : members) {
      const double a = spacing[v] * spacing[v];
      const double f = (points[v] - c).dot(normals[v]) * a;
      volume += f;
      volume_abs += std::abs(f);
      if (has_input && input_normals[v].squaredNorm() > 0) {
        ++input_count;
        if (input_normals[v].dot(normals[v]) > 0) ++input_agree;
      }
    }
    const double agree_fraction = input_count > 0 ? static_cast<double>(input_agree) / input_count : 0.5;
    const bool input_consistent = input_count > 0 && (agree_fraction >= options.input_orientation_consistency ||
                                                      agree_fraction <= 1 - options.input_orientation_consistency);
    bool flip = false;
    if (volume_abs > 0 && std::abs(volume) > options.closed_volume_ratio * volume_abs) {
      ++rep.components_closed;
      flip = volume < 0;
    } else {
      ++rep.components_other;
      if (input_consistent) {
        rep.input_orientation_used = true;
        flip = agree_fraction < 0.5;
      }
    }
    if (flip) {
      for (int32_t v : members) normals[v] = -normals[v];
      input_agree = input_count - input_agree;
    }
    rep.points_inconsistent += input_count - input_agree;
  }
  return Status::ok();
}

std::vector<uint8_t> find_thin_points(const KnnIndex& dense, const std::vector<Vec3>& points,
                                      const std::vector<Vec3>& normals, const ThinPartOptions& options) {
  const std::size_t nw = points.size();
  std::vector<uint8_t> thin(nw, 0);
  if (!(options.radius > 0) || normals.size() != nw || dense.size() < 8) return thin;
  const std::vector<Vec3>& P = dense.points();
  // Probe the dense cloud along the normal line half the radius out on either side: the nearest
  // point to a probe is on another side when that side is closer to the probe than the point's own
  // side (as far as the probe is), so for any side closer than the radius. That side must face along
  // the normal line (a slab, not the other face of a crease).
  constexpr int kFacingK = 10;
  // The points in their Morton order: one after the other, the probes visit neighbouring cells of
  // the dense tree.
  const std::vector<int32_t> order = spatial_order(points);
  parallel_for(static_cast<int64_t>(nw), [&](int64_t k) {
    const int32_t w = order[k];
    const Vec3& nn = normals[w];
    for (double sign : {1.0, -1.0}) {
      const Vec3 probe = points[w] + sign * (0.5 * options.radius) * nn;
      int32_t q = -1;
      double d2 = 0;
      if (dense.knn(probe, 1, &q, &d2) < 1) continue;
      const Vec3 d = P[q] - points[w];
      const double along = d.dot(nn);
      if (std::abs(along) <= options.min_offset || std::abs(along) > options.radius) continue;
      if ((d - along * nn).squaredNorm() > 0.25 * along * along) continue;
      int32_t idx[kFacingK];
      double dd[kFacingK];
      const int found = dense.knn(P[q], kFacingK, idx, dd);
      Vec3 mean = Vec3::Zero();
      for (int c = 0; c < found; ++c) mean += P[idx[c]];
      mean /= std::max(found, 1);
      Eigen::Matrix3d cov = Eigen::Matrix3d::Zero();
      for (int c = 0; c < found; ++c) cov += (P[idx[c]] - mean) * (P[idx[c]] - mean).transpose();
      Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> eig;
      eig.computeDirect(cov);
      if (std::abs(eig.eigenvectors().col(0).dot(nn)) < options.min_facing_cos) continue;
      thin[w] = 1;
      break;
    }
  }, 256);
  return thin;
}

Status refit_thin_parts(const KnnIndex& cloud_index, const KnnIndex& working_index, const std::vector<uint8_t>& thin,
                        const std::vector<int32_t>& nearest_working, const ThinPartOptions& options,
                        std::vector<Vec3>& normals, ThinPartReport* report, const std::vector<uint8_t>* near_crease) {
  const std::size_t n = cloud_index.size(), nw = working_index.size();
  if (near_crease != nullptr && near_crease->size() != n) near_crease = nullptr;
  if (thin.size() != nw || nearest_working.size() != n || normals.size() != n) {
    return Status(StatusCode::kInvalidArgument, "normals", "thin parts: mismatched sizes");
  }
  if (!(options.margin >= 0) || options.k < 3) {
    return Status(StatusCode::kInvalidArgument, "normals", "thin parts: invalid options");
  }
  ThinPartReport rep;
  const std::vector<Vec3>& P = cloud_index.points();
  const std::vector<Vec3>& W = working_index.points();
  const double max_plane_sin = std::sin(options.max_plane_angle_deg * kPi / 180);
  std::vector<uint8_t> region(nw, 0);
  std::vector<int32_t> found;
  for (std::size_t w = 0; w < nw; ++w) {
    if (!thin[w]) continue;
    ++rep.working_thin;
    working_index.radius(W[w], options.margin, found);
    for (int32_t v : found) region[v] = 1;
    region[w] = 1;
  }
  if (rep.working_thin == 0) {
    if (report) *report = rep;
    return Status::ok();
  }

  // 2. The full-cloud points of the region, their neighbours and refit normals.
  std::vector<int32_t> members;
  std::vector<int32_t> local(n, -1);
  for (std::size_t i = 0; i < n; ++i) {
    if (region[nearest_working[i]]) {
      local[i] = static_cast<int32_t>(members.size());
      members.push_back(static_cast<int32_t>(i));
    }
  }
  const std::size_t m = members.size();
  const int k = options.k;
  const int graph_k = std::min(k, 8);  // graph edges per point: the nearest kept neighbours
  std::vector<int32_t> nbr(m * graph_k, -1);
  std::vector<Vec3> fitted(m);
  std::vector<Crease> creases(m);
  std::vector<uint8_t> on_crease(m, 0), own_side(m, 0);
  parallel_for(static_cast<int64_t>(m), [&](int64_t a) {
    const int32_t i = members[a];
    int32_t idx[65];
    double d2[65];
    const int kk = std::min(k, 64);
    const int found_k = cloud_index.knn(P[i], kk + 1, idx, d2);
    const Vec3& nt = normals[i];
    Vec3 mean = Vec3::Zero();
    int used = 0;
    int32_t kept[65];
    // Near an acute crease: the fit of all of them (its plane lies across the wedge, which gives the
    // surrogate its faces around the edge), signed by the faces' normals (crease_agreement).
    int32_t crease_idx[kCreaseNeighbours];
    double crease_d2[kCreaseNeighbours];
    Vec3 pts[kCreaseNeighbours];
    const Crease crease = near_crease != nullptr && (*near_crease)[i]
                              ? split_crease(pts, cloud_index.knn(P[i], kCreaseNeighbours, crease_idx, crease_d2, pts))
                              : Crease();
    const int own = crease.side(P[i]);
    for (int c = 0; c < found_k; ++c) {
      const Vec3 d = P[idx[c]] - P[i];
      if (!crease.acute && std::abs(d.dot(nt)) > max_plane_sin * d.norm()) {
        continue;  // the other side, or off the plane
      }
      kept[used++] = idx[c];
      mean += P[idx[c]];
    }
    if (crease.acute) creases[a] = crease, on_crease[a] = 1, own_side[a] = static_cast<uint8_t>(own);
    Vec3 nn = nt;
    if (used >= 6) {
      mean /= used;
      Eigen::Matrix3d cov = Eigen::Matrix3d::Zero();
      for (int c = 0; c < used; ++c) cov += (P[kept[c]] - mean) * (P[kept[c]] - mean).transpose();
      Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> eig;
      eig.computeDirect(cov);
      const Vec3 e = eig.eigenvectors().col(0);
      if (e.allFinite() && e.norm() > 0) nn = e.normalized();
      if (nn.dot(nt) < 0) nn = -nn;
    }
    fitted[a] = nn;
    int slot = 0;
    for (int c = 0; c < used; ++c) {
      if (kept[c] != i && local[kept[c]] >= 0 && slot < graph_k) nbr[a * graph_k + slot++] = local[kept[c]];
    }
  }, 256);

  // 3. Graph edges that stay near both tangent planes; orientation by a minimum spanning tree on
  // 1 - |n_a . n_b| (Hoppe 1992) per connected piece: Kruskal, a union-find that keeps each point's
  // sign relative to its root.
  struct Edge {
    float weight;
    int32_t a, b;
  };
  std::vector<CreaseFrame> frames(m);
  for (std::size_t a = 0; a < m; ++a) {
    if (on_crease[a]) frames[a] = creases[a].frame(own_side[a], P[members[a]]);
  }
  const auto refit_agreement = [&](int32_t a, int32_t b) {
    return crease_agreement(fitted[a], on_crease[a] ? &frames[a] : nullptr, fitted[b], on_crease[b] ? &frames[b] : nullptr);
  };
  std::vector<Edge> edges(m * graph_k, Edge{2.0f, -1, -1});
  parallel_for(static_cast<int64_t>(m), [&](int64_t a) {
    for (int c = 0; c < graph_k; ++c) {
      const int32_t b = nbr[a * graph_k + c];
      if (b < 0) break;
      const Vec3 d = P[members[b]] - P[members[a]];
      const double len = d.norm();
      if (std::abs(d.dot(fitted[a])) > max_plane_sin * len || std::abs(d.dot(fitted[b])) > max_plane_sin * len) continue;
      edges[a * graph_k + c] = {static_cast<float>(1 - std::abs(refit_agreement(a, b))), static_cast<int32_t>(a), b};
    }
  }, 256);
  std::erase_if(edges, [](const Edge& e) { return e.a < 0; });
  std::sort(edges.begin(), edges.end(), [](const Edge& x, const Edge& y) {
    return std::tie(x.weight, x.a, x.b) < std::tie(y.weight, y.a, y.b);
  });
  std::vector<int32_t> parent(m);
  std::iota(parent.begin(), parent.end(), 0);
  std::vector<uint8_t> flipped(m, 0);  // relative to the parent
  auto find = [&](int32_t x) {
    // Root of x, with x's sign relative to it; compresses the path.
    int32_t root = x;
    uint8_t sign = 0;
    while (parent[root] != root) sign ^= flipped[root], root = parent[root];
    uint8_t rest = sign;
    while (parent[x] != root && parent[x] != x) {
      const int32_t next = parent[x];
      const uint8_t own = flipped[x];
      parent[x] = root;
      flipped[x] = rest;
      rest ^= own;
      x = next;
    }
    return std::pair<int32_t, uint8_t>{root, sign};
  };
  for (const Edge& e : edges) {
    const auto [ra, sa] = find(e.a);
    const auto [rb, sb] = find(e.b);
    if (ra == rb) continue;
    const uint8_t opposite = refit_agreement(e.a, e.b) < 0 ? 1 : 0;
    parent[rb] = ra;
    flipped[rb] = sa ^ sb ^ opposite;
  }
  std::vector<std::vector<int32_t>> pieces_of;
  std::vector<int32_t> piece_id(m, -1);
  for (std::size_t a = 0; a < m; ++a) {
    const auto [root, sign] = find(static_cast<int32_t>(a));
    if (sign) fitted[a] = -fitted[a];
    if (piece_id[root] < 0) {
      piece_id[root] = static_cast<int32_t>(pieces_of.size());
      pieces_of.emplace_back();
    }
    pieces_of[piece_id[root]].push_back(static_cast<int32_t>(a));
  }
  rep.pieces = static_cast<int>(pieces_of.size());
  for (const std::vector<int32_t>& piece_members : pieces_of) {
    // One sign for the piece: the transferred normals away from the thin part vote; a piece with
    // too few of them that closes on itself faces outward; else all its transferred normals vote.
    double vote = 0, vote_all = 0;
    int64_t voters = 0;
    Vec3 centre = Vec3::Zero();
    for (int32_t a : piece_members) centre += P[members[a]];
    centre /= static_cast<double>(piece_members.size());
    double volume = 0, volume_abs = 0;
    for (int32_t a : piece_members) {
      const int32_t i = members[a];
      const double agree = fitted[a].dot(normals[i]) >= 0 ? 1.0 : -1.0;
      vote_all += agree;
      if (!thin[nearest_working[i]]) {
        vote += agree;
        ++voters;
      }
      const double f = (P[i] - centre).dot(fitted[a]);
      volume += f;
      volume_abs += std::abs(f);
    }
    bool flip = false;
    if (voters >= std::max<int64_t>(8, static_cast<int64_t>(piece_members.size()) / 20)) {
      flip = vote < 0;
    } else if (volume_abs > 0 && std::abs(volume) > 0.25 * volume_abs) {
      flip = volume < 0;
    } else {
      flip = vote_all < 0;
    }
    if (flip) {
      for (int32_t a : piece_members) fitted[a] = -fitted[a];
    }
  }
  for (std::size_t a = 0; a < m; ++a) {
    const int32_t i = members[a];
    if (on_crease[a]) fitted[a] = rounded_normal(frames[a], fitted[a]);
    if (fitted[a].dot(normals[i]) < 0) ++rep.points_flipped;
    normals[i] = fitted[a];
  }
  rep.points_refit = static_cast<int64_t>(m);
  if (report) *report = rep;
  return Status::ok();
}

}  // namespace quadcloud
