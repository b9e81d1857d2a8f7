// Sparse systems with known structure for the solver tests (spd_solver_test, rounding_test).
#pragma once

#include <Eigen/Sparse>

#include <vector>

namespace quadcloud::test {

// The Laplacian of a side x side grid plus a small diagonal shift: sparse, SPD, with fill.
inline Eigen::SparseMatrix<double> grid_laplacian(int side, double shift) {
  const int n = side * side;
  std::vector<Eigen::Triplet<double>> t;
  for (int y = 0; y < side; ++y) {
    for (int x = 0; x < side; ++x) {
      const int i = y * side + x;
      double degree = shift;
      auto link = [&](int j) {
        t.emplace_back(i, j, -1.0);
        degree += 1;
      };
      if (x > 0) link(i - 1);
      if (x + 1 < side) link(i + 1);
      if (y > 0) link(i - side);
      if (y + 1 < side) link(i + side);
      t.emplace_back(i, i, degree);
    }
  }
  Eigen::SparseMatrix<double> a(n, n);
  a.setFromTriplets(t.begin(), t.end());
  a.makeCompressed();
  return a;
}

}  // namespace quadcloud::test
