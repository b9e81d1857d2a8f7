#include "stages/knn_graph.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <random>

#include "stages/normals.h"
#include "support/shapes.h"

namespace quadcloud {
namespace {

std::vector<Vec3> random_points(int n, uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<double> u(-1, 1);
  std::vector<Vec3> pts(n);
  for (Vec3& p : pts) p = Vec3(u(rng), u(rng), u(rng));
  return pts;
}

TEST(KnnGraph, IndexMatchesBruteForce) {
  const std::vector<Vec3> pts = random_points(500, 1);
  StatusOr<KnnIndex> index = KnnIndex::build(pts);
  ASSERT_TRUE(index.is_ok());
  std::vector<int32_t> idx, near;
  std::vector<double> d2;
  for (int q = 0; q < 50; ++q) {
    const Vec3 query = pts[q * 7] + Vec3(0.01, -0.02, 0.005);
    index->knn(query, 8, idx, d2);
    std::vector<std::pair<double, int32_t>> all;
    for (int i = 0; i < 500; ++i) all.emplace_back((pts[i] - query).squaredNorm(), i);
    std::sort(all.begin(), all.end());
    ASSERT_EQ(idx.size(), 8u);
    for (int c = 0; c < 8; ++c) {
      EXPECT_EQ(idx[c], all[c].second) << "query " << q << " rank " << c;
      EXPECT_NEAR(d2[c], all[c].first, 1e-12);
    }
    index->radius(query, 0.3, near);
    const auto inside = std::count_if(all.begin(), all.end(), [](const auto& a) { return a.first <= 0.09; });
    EXPECT_EQ(static_cast<long>(near.size()), inside);
  }
}

// Past 4096 points the tree is built over a copy in Morton order; the answers are still about the
// points as given: the brute force's indices, ties (points on a grid, repeated points) by index.
TEST(KnnGraph, SpatiallyOrderedIndexAnswersInTheCallersIndices) {
  std::vector<Vec3> pts = random_points(6000, 5);
  for (int i = 0; i < 3000; ++i) pts.emplace_back(0.25 * (i % 10), 0.25 * (i / 10 % 10), 0.25 * (i / 100));  // a grid: ties
  for (int i = 0; i < 50; ++i) pts.push_back(pts[i * 3]);  // exact repeats
  std::shuffle(pts.begin(), pts.end(), std::mt19937_64(9));
  StatusOr<KnnIndex> index = KnnIndex::build(pts);
  ASSERT_TRUE(index.is_ok());
  ASSERT_EQ(index->points(), pts);
  std::vector<int32_t> idx, near;
  std::vector<double> d2;
  for (int q = 0; q < 150; ++q) {
    const Vec3 query = q % 2 == 0 ? pts[q * 53] : pts[q * 53] + Vec3(0.004, -0.003, 0.002);
    std::vector<std::pair<double, int32_t>> all;
    for (int i = 0; i < static_cast<int>(pts.size()); ++i) all.emplace_back((pts[i] - query).squaredNorm(), i);
    std::sort(all.begin(), all.end());
    index->knn(query, 7, idx, d2);
    ASSERT_EQ(idx.size(), 7u);
    // Ranks whose distance is shared by the 8th may hold any of the tied points; the others exactly
    // the brute force's.
    for (int c = 0; c < 7; ++c) {
      EXPECT_DOUBLE_EQ(d2[c], all[c].first) << "query " << q << " rank " << c;
      if (all[c].first < all[7].first) {
        EXPECT_EQ(idx[c], all[c].second) << "query " << q << " rank " << c;
      }
    }
    index->radius(query, 0.26, near);
    std::vector<int32_t> inside;
    for (const auto& [dist2, i] : all) {
      if (dist2 <= 0.26 * 0.26 * (1 + 1e-12)) inside.push_back(i);
    }
    EXPECT_EQ(near, inside) << "query " << q;
  }
}

TEST(KnnGraph, NearestOfEachIsTheNearestOfEveryPoint) {
  // A shuffled cloud (spatially ordered inside the index) against a coarser one with ties.
  std::vector<Vec3> from = random_points(9000, 11);
  for (int i = 0; i < 30; ++i) from.push_back(from[i * 7]);
  std::shuffle(from.begin(), from.end(), std::mt19937_64(3));
  std::vector<Vec3> to = random_points(700, 12);
  for (int i = 0; i < 100; ++i) to.emplace_back(0.5 * (i % 5) - 1, 0.5 * (i / 5 % 5) - 1, 0.5 * (i / 25) - 1);
  StatusOr<KnnIndex> a = KnnIndex::build(from);
  StatusOr<KnnIndex> b = KnnIndex::build(to);
  ASSERT_TRUE(a.is_ok() && b.is_ok());
  ASSERT_FALSE(a->spatial_order().empty());
  const std::vector<int32_t> nearest = nearest_of_each(*a, *b);
  ASSERT_EQ(nearest.size(), from.size());
  for (std::size_t i = 0; i < from.size(); ++i) {
    int32_t best = 0;
    for (int32_t j = 1; j < static_cast<int32_t>(to.size()); ++j) {
      if ((to[j] - from[i]).squaredNorm() < (to[best] - from[i]).squaredNorm()) best = j;
    }
    ASSERT_EQ(nearest[i], best) << "point " << i;
  }
}

TEST(KnnGraph, BoundedKnnIsTheKnnPrefixWithinTheRadius) {
  const std::vector<Vec3> pts = random_points(2000, 3);
  StatusOr<KnnIndex> index = KnnIndex::build(pts);
  ASSERT_TRUE(index.is_ok());
  int32_t idx[64], all_idx[64];
  double d2[64], all_d2[64];
  int full = 0, partial = 0;
  for (int q = 0; q < 200; ++q) {
    const Vec3 query = pts[q * 9] + Vec3(0.003, 0.001, -0.002);
    for (double r : {0.0, 0.05, 0.15, 0.3, 0.6}) {
      const int found = index->knn_within(query, 64, r, idx, d2);
      const int all = index->knn(query, 64, all_idx, all_d2);
      ASSERT_EQ(all, 64);
      int inside = 0;
      while (inside < all && all_d2[inside] <= r * r) ++inside;
      ASSERT_EQ(found, inside) << "query " << q << " radius " << r;
      for (int c = 0; c < found; ++c) {
        EXPECT_EQ(idx[c], all_idx[c]) << "query " << q << " radius " << r << " rank " << c;
        EXPECT_EQ(d2[c], all_d2[c]);
      }
      (found == 64 ? full : partial) += 1;
    }
  }
  // Both regimes were exercised: the bound cut the search short, and k cut it first.
  EXPECT_GT(full, 0);
  EXPECT_GT(partial, 0);
  EXPECT_EQ(index->knn_within(pts[0], 8, -1.0, idx, d2), 0);
}

// On a lattice many points tie at the k-th distance: a search bounded by any distance at or past
// the k-th (surface_projection bounds its next round's search by the farthest of the last round's
// neighbours) finds the same k points, the ties resolved as the unbounded search resolves them.
TEST(KnnGraph, BoundedKnnKeepsTheTiesOfTheUnboundedSearch) {
  std::vector<Vec3> pts;
  for (int x = 0; x < 24; ++x) {
    for (int y = 0; y < 24; ++y) {
      for (int z = 0; z < 12; ++z) pts.emplace_back(x, y, z);
    }
  }
  StatusOr<KnnIndex> index = KnnIndex::build(pts);  // 6912 points: over the Morton-sorted copy
  ASSERT_TRUE(index.is_ok());
  int32_t idx[64], all_idx[64];
  double d2[64], all_d2[64];
  Vec3 at[64];
  int tied = 0;
  for (int q = 0; q < 300; ++q) {
    const Vec3 query(3 + (q * 7) % 18 + 0.5 * (q % 2), 3 + (q * 11) % 18, 3 + (q * 5) % 6 + 0.5 * (q % 3 == 0));
    for (int k : {7, 20, 64}) {
      ASSERT_EQ(index->knn(query, k, all_idx, all_d2), k);
      if (all_d2[k - 1] == all_d2[k - 2]) ++tied;
      for (double r : {std::sqrt(all_d2[k - 1]), std::sqrt(all_d2[k - 1]) + 0.5, std::sqrt(all_d2[k - 1]) + 3}) {
        ASSERT_EQ(index->knn_within(query, k, r, idx, d2, at), k) << "query " << q << " k " << k << " radius " << r;
        for (int c = 0; c < k; ++c) {
          ASSERT_EQ(idx[c], all_idx[c]) << "query " << q << " k " << k << " radius " << r << " rank " << c;
          ASSERT_EQ(d2[c], all_d2[c]);
          ASSERT_EQ(at[c], pts[idx[c]]);  // the positions follow their indices through the ties' order
        }
      }
    }
  }
  EXPECT_GT(tied, 300);  // ties at the k-th distance were the rule, not the exception
}

TEST(KnnGraph, IndexSurvivesDuplicatePoints) {
  std::vector<Vec3> pts(20000, Vec3(0.5, 0.5, 0.5));
  const std::vector<Vec3> extra = random_points(100, 2);
  pts.insert(pts.end(), extra.begin(), extra.end());
  StatusOr<KnnIndex> index = KnnIndex::build(pts);
  ASSERT_TRUE(index.is_ok());
  std::vector<int32_t> idx;
  std::vector<double> d2;
  index->knn(Vec3(0.5, 0.5, 0.5), 16, idx, d2);
  ASSERT_EQ(idx.size(), 16u);
  EXPECT_EQ(d2.back(), 0.0);
  // Ties come back ordered by index.
  EXPECT_TRUE(std::is_sorted(idx.begin(), idx.end()));
  StatusOr<Neighborhoods> nb = compute_neighborhoods(*index, 8);
  ASSERT_TRUE(nb.is_ok());
  EXPECT_EQ(nb->indices.size(), pts.size() * 8);
  EXPECT_FALSE(KnnIndex::build({Vec3(0, 0, std::nan(""))}).is_ok());
}

struct Built {
  std::vector<Vec3> points, normals;
  std::vector<double> spacing;
  KnnGraph graph;
};

Built build(const PointCloud& cloud, int extra_isolated = 0) {
  Built b;
  b.points = cloud.positions;
  for (int i = 0; i < extra_isolated; ++i) b.points.push_back(Vec3(10 + 3 * i, 10, 10));
  StatusOr<KnnIndex> index = KnnIndex::build(b.points);
  StatusOr<Neighborhoods> nb = compute_neighborhoods(*index, 20);
  b.spacing = local_spacing(*nb);
  b.normals = *estimate_normals(b.points, *nb, NormalOptions());
  b.graph = *build_knn_graph(b.points, *nb, b.normals, b.spacing, KnnGraphOptions());
  return b;
}

TEST(KnnGraph, SymmetricSortedAndConnectedOnSphere) {
  const Built b = build(testing::sample_sphere(3000, 1.0, 3), 5);
  const KnnGraph& g = b.graph;
  ASSERT_EQ(g.num_points(), 3005u);
  EXPECT_EQ(g.num_components, 1);
  EXPECT_EQ(g.dropped_points, 5);
  EXPECT_GE(g.dropped_components, 1);
  for (std::size_t i = 0; i < g.num_points(); ++i) {
    ASSERT_TRUE(std::is_sorted(g.neighbors.begin() + g.offsets[i], g.neighbors.begin() + g.offsets[i + 1]));
    for (int32_t e = g.offsets[i]; e < g.offsets[i + 1]; ++e) {
      const int32_t j = g.neighbors[e];
      ASSERT_NE(j, static_cast<int32_t>(i));
      ASSERT_GE(g.find_edge(j, static_cast<int32_t>(i)), 0) << "edge " << i << "-" << j << " not symmetric";
    }
  }
  EXPECT_GT(g.num_edges(), 3000 * 4);
}

TEST(KnnGraph, NoShortcutsAcrossAThinGap) {
  // A thin wall: two parallel sheets 1.5 spacings apart, normals given (outward: opposite). The raw
  // kNN links the sheets; the tangent rule alone must remove nearly all of those links, and with
  // oriented normals none may remain.
  PointCloud a = testing::sample_plane(4000, 1.0, 1.0, 4);
  const PointCloud top = testing::sample_plane(4000, 1.0, 1.0, 5);
  const double spacing = std::sqrt(1.0 / 4000);
  for (const Vec3& p : top.positions) a.positions.push_back(p + Vec3(0, 0, 1.5 * spacing));
  for (Vec3& nn : a.normals) nn = -nn;
  a.normals.insert(a.normals.end(), top.normals.begin(), top.normals.end());
  StatusOr<KnnIndex> index = KnnIndex::build(a.positions);
  StatusOr<Neighborhoods> nb = compute_neighborhoods(*index, 20);
  const std::vector<double> sp = local_spacing(*nb);
  auto crossings = [](const std::vector<int32_t>& offsets, const std::vector<int32_t>& nbrs) {
    int64_t across = 0;
    for (std::size_t i = 0; i < 4000; ++i) {
      for (int32_t e = offsets[i]; e < offsets[i + 1]; ++e) across += nbrs[e] >= 4000;
    }
    return across;
  };
  int64_t raw = 0;
  for (std::size_t i = 0; i < 4000; ++i) {
    for (int c = 0; c < 10; ++c) raw += nb->row(i)[c] >= 4000;
  }
  KnnGraphOptions options;
  const KnnGraph unoriented = *build_knn_graph(a.positions, *nb, a.normals, sp, options);
  options.normals_oriented = true;
  const KnnGraph oriented = *build_knn_graph(a.positions, *nb, a.normals, sp, options);
  EXPECT_GT(raw, 4000);
  EXPECT_LT(crossings(unoriented.offsets, unoriented.neighbors), raw / 100) << "raw links " << raw;
  EXPECT_GT(unoriented.pruned_tangent, 0);
  EXPECT_EQ(crossings(oriented.offsets, oriented.neighbors), 0);
  EXPECT_EQ(oriented.num_components, 2);
}

}  // namespace
}  // namespace quadcloud
