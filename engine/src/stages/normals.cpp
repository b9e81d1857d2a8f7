#include "stages/normals.h"

#include <Eigen/Eigenvalues>
#include <algorithm>
#include <cmath>
#include <queue>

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

// Propagates orientation over a maximum-|n_i . n_j| spanning tree of one component from `seed`.
void propagate(const KnnGraph& graph, int32_t seed, std::vector<Vec3>& normals, std::vector<uint8_t>& done,
               std::vector<int32_t>& members) {
  using Item = std::pair<double, std::pair<int32_t, int32_t>>;  // (cost, (from, to))
  std::priority_queue<Item, std::vector<Item>, std::greater<Item>> heap;
  auto push_edges = [&](int32_t v) {
    for (int32_t e = graph.offsets[v]; e < graph.offsets[v + 1]; ++e) {
      const int32_t w = graph.neighbors[e];
      if (!done[w]) heap.push({1.0 - std::abs(normals[v].dot(normals[w])), {v, w}});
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
    if (normals[from].dot(normals[to]) < 0) normals[to] = -normals[to];
    done[to] = 1;
    members.push_back(to);
    push_edges(to);
  }
}

}  // namespace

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

Status orient_normals(const std::vector<Vec3>& points, const KnnGraph& graph, const std::vector<double>& spacing,
                      const std::vector<Vec3>& input_normals, const NormalOptions& options,
                      std::vector<Vec3>& normals, OrientationReport* report, Progress* progress) {
  const std::size_t n = points.size();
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
    for (int32_t v : comp) {
      const double d = (points[v] - c).squaredNorm();
      if (d > best) best = d, seed = v;
    }
    for (int32_t v : comp) done[v] = 0;
    if (normals[seed].dot(points[seed] - c) < 0) normals[seed] = -normals[seed];
    propagate(graph, seed, normals, done, members);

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

}  // namespace quadcloud
