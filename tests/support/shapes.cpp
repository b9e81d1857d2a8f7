#include "support/shapes.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <map>
#include <random>
#include <utility>
#include <vector>

namespace quadcloud::testing {
namespace {

constexpr double kPi = 3.14159265358979323846;

Vec3 random_unit(std::mt19937_64& rng) {
  std::normal_distribution<double> g(0.0, 1.0);
  for (;;) {
    Vec3 v(g(rng), g(rng), g(rng));
    double n = v.norm();
    if (n > 1e-12) return v / n;
  }
}

// Signed distance to a torus around the z axis through `centre`.
double torus_sdf(const Vec3& p, const Vec3& centre, double R, double r) {
  Vec3 q = p - centre;
  double ring = std::hypot(q.x(), q.y()) - R;
  return std::hypot(ring, q.z()) - r;
}

// Polynomial smooth minimum (Quilez), blend width k.
double smooth_min(double a, double b, double k) {
  double h = std::clamp(0.5 + 0.5 * (b - a) / k, 0.0, 1.0);
  return b * (1 - h) + a * h - k * h * (1 - h);
}

constexpr double kDtR = 1.0, kDtr = 0.35, kDtBlend = 0.1;
const Vec3 kDtLeft(-1.0, 0.0, 0.0), kDtRight(1.0, 0.0, 0.0);

double double_torus_f(const Vec3& p) {
  return smooth_min(torus_sdf(p, kDtLeft, kDtR, kDtr), torus_sdf(p, kDtRight, kDtR, kDtr), kDtBlend);
}

Vec3 double_torus_grad(const Vec3& p) {
  const double e = 1e-6;
  Vec3 g;
  for (int i = 0; i < 3; ++i) {
    Vec3 a = p, b = p;
    a[i] += e;
    b[i] -= e;
    g[i] = (double_torus_f(a) - double_torus_f(b)) / (2 * e);
  }
  return g;
}

// A uniform point of the torus (R, r) around z through `centre`, with its outward normal.
std::pair<Vec3, Vec3> torus_point(std::mt19937_64& rng, const Vec3& centre, double R, double r) {
  std::uniform_real_distribution<double> u01(0.0, 1.0);
  for (;;) {
    double phi = 2 * kPi * u01(rng);
    double theta = 2 * kPi * u01(rng);
    // Area element is proportional to R + r cos(theta): accept with that probability.
    if (u01(rng) * (R + r) > R + r * std::cos(theta)) continue;
    Vec3 n(std::cos(theta) * std::cos(phi), std::cos(theta) * std::sin(phi), std::sin(theta));
    Vec3 ring(R * std::cos(phi), R * std::sin(phi), 0.0);
    return {centre + ring + r * n, n};
  }
}

}  // namespace

PointCloud sample_sphere(int n, double radius, uint64_t seed) {
  std::mt19937_64 rng(seed);
  PointCloud c;
  c.positions.reserve(n);
  c.normals.reserve(n);
  for (int i = 0; i < n; ++i) {
    Vec3 d = random_unit(rng);
    c.positions.push_back(radius * d);
    c.normals.push_back(d);
  }
  return c;
}

PointCloud sample_torus(int n, double R, double r, uint64_t seed) {
  std::mt19937_64 rng(seed);
  PointCloud c;
  for (int i = 0; i < n; ++i) {
    auto [p, nrm] = torus_point(rng, Vec3::Zero(), R, r);
    c.positions.push_back(p);
    c.normals.push_back(nrm);
  }
  return c;
}

PointCloud sample_cylinder(int n, double radius, double height, uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<double> u01(0.0, 1.0);
  PointCloud c;
  for (int i = 0; i < n; ++i) {
    double phi = 2 * kPi * u01(rng);
    double z = (u01(rng) - 0.5) * height;
    Vec3 nrm(std::cos(phi), std::sin(phi), 0.0);
    c.positions.push_back(Vec3(radius * nrm.x(), radius * nrm.y(), z));
    c.normals.push_back(nrm);
  }
  return c;
}

PointCloud sample_plane(int n, double width, double height, uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<double> u01(0.0, 1.0);
  PointCloud c;
  for (int i = 0; i < n; ++i) {
    c.positions.push_back(Vec3((u01(rng) - 0.5) * width, (u01(rng) - 0.5) * height, 0.0));
    c.normals.push_back(Vec3::UnitZ());
  }
  return c;
}

PointCloud sample_thin_disc(int n, double radius, double thickness, uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<double> u01(0.0, 1.0);
  const double r = thickness / 2, inner = radius - r;  // rim tube radius, radius of the flat sides
  const double flat_area = 2 * kPi * inner * inner;
  const double rim_area = 2 * kPi * r * (kPi * inner + 2 * r);  // outer half of the torus
  PointCloud c;
  c.positions.reserve(n);
  c.normals.reserve(n);
  while (static_cast<int>(c.positions.size()) < n) {
    const double theta = 2 * kPi * u01(rng);
    if (u01(rng) * (flat_area + rim_area) < flat_area) {
      const double rho = inner * std::sqrt(u01(rng));
      const double side = u01(rng) < 0.5 ? 1.0 : -1.0;
      c.positions.push_back(Vec3(rho * std::cos(theta), rho * std::sin(theta), side * r));
      c.normals.push_back(Vec3(0, 0, side));
    } else {
      // phi in [-pi/2, pi/2] with density ~ (inner + r cos phi): rejection.
      double phi = 0;
      do {
        phi = (u01(rng) - 0.5) * kPi;
      } while (u01(rng) * (inner + r) > inner + r * std::cos(phi));
      const Vec3 nrm(std::cos(phi) * std::cos(theta), std::cos(phi) * std::sin(theta), std::sin(phi));
      c.positions.push_back(Vec3(inner * std::cos(theta), inner * std::sin(theta), 0) + r * nrm);
      c.normals.push_back(nrm);
    }
  }
  return c;
}

PointCloud sample_double_torus(int n, uint64_t seed) {
  std::mt19937_64 rng(seed);
  PointCloud c;
  c.positions.reserve(n);
  c.normals.reserve(n);
  // Sample each torus uniformly, keep what lies outside the other one, project onto the blend.
  for (int i = 0; static_cast<int>(c.size()) < n; ++i) {
    const bool left = (i % 2) == 0;
    auto [p, nrm] = torus_point(rng, left ? kDtLeft : kDtRight, kDtR, kDtr);
    if (torus_sdf(p, left ? kDtRight : kDtLeft, kDtR, kDtr) < 0) continue;
    for (int it = 0; it < 8; ++it) {
      Vec3 g = double_torus_grad(p);
      p -= double_torus_f(p) * g / g.squaredNorm();
    }
    c.positions.push_back(p);
    c.normals.push_back(double_torus_grad(p).normalized());
  }
  return c;
}

void add_noise(PointCloud& cloud, double fraction, uint64_t seed) {
  std::mt19937_64 rng(seed);
  const double sigma = fraction * bounding_box(cloud.positions).diagonal();
  std::normal_distribution<double> g(0.0, sigma);
  for (Vec3& p : cloud.positions) p += Vec3(g(rng), g(rng), g(rng));
}

void flip_normals(PointCloud& cloud, double probability, uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::bernoulli_distribution flip(probability);
  for (Vec3& n : cloud.normals) {
    if (flip(rng)) n = -n;
  }
}

void transform(PointCloud& cloud, const Eigen::Matrix3d& rotation, const Vec3& translation, double scale) {
  for (Vec3& p : cloud.positions) p = scale * (rotation * p) + translation;
  for (Vec3& n : cloud.normals) n = rotation * n;
}

Mesh make_torus_mesh(int nu, int nv, double R, double r) {
  Mesh m;
  for (int i = 0; i < nu; ++i) {
    double phi = 2 * kPi * i / nu;
    for (int j = 0; j < nv; ++j) {
      double theta = 2 * kPi * j / nv;
      m.vertices.push_back(Vec3((R + r * std::cos(theta)) * std::cos(phi),
                                (R + r * std::cos(theta)) * std::sin(phi), r * std::sin(theta)));
    }
  }
  auto id = [&](int i, int j) { return static_cast<int32_t>(((i + nu) % nu) * nv + (j + nv) % nv); };
  for (int i = 0; i < nu; ++i) {
    for (int j = 0; j < nv; ++j) {
      // d(phi) x d(theta) points outward, so (i,j) -> (i+1,j) -> (i+1,j+1) is counter-clockwise.
      m.add_face({id(i, j), id(i + 1, j), id(i + 1, j + 1)});
      m.add_face({id(i, j), id(i + 1, j + 1), id(i, j + 1)});
    }
  }
  return m;
}

Mesh make_icosphere(int subdivisions, double radius) {
  const double t = (1.0 + std::sqrt(5.0)) / 2.0;
  std::vector<Vec3> v = {{-1, t, 0}, {1, t, 0}, {-1, -t, 0}, {1, -t, 0}, {0, -1, t}, {0, 1, t},
                         {0, -1, -t}, {0, 1, -t}, {t, 0, -1}, {t, 0, 1}, {-t, 0, -1}, {-t, 0, 1}};
  std::vector<std::array<int32_t, 3>> f = {{0, 11, 5}, {0, 5, 1},  {0, 1, 7},   {0, 7, 10}, {0, 10, 11},
                                           {1, 5, 9},  {5, 11, 4}, {11, 10, 2}, {10, 7, 6}, {7, 1, 8},
                                           {3, 9, 4},  {3, 4, 2},  {3, 2, 6},   {3, 6, 8},  {3, 8, 9},
                                           {4, 9, 5},  {2, 4, 11}, {6, 2, 10},  {8, 6, 7},  {9, 8, 1}};
  for (Vec3& p : v) p.normalize();
  for (int s = 0; s < subdivisions; ++s) {
    std::map<std::pair<int32_t, int32_t>, int32_t> mid;
    auto midpoint = [&](int32_t a, int32_t b) {
      auto key = std::minmax(a, b);
      auto it = mid.find(key);
      if (it != mid.end()) return it->second;
      v.push_back((v[a] + v[b]).normalized());
      int32_t id = static_cast<int32_t>(v.size() - 1);
      mid.emplace(key, id);
      return id;
    };
    std::vector<std::array<int32_t, 3>> next;
    for (const auto& tri : f) {
      int32_t a = midpoint(tri[0], tri[1]), b = midpoint(tri[1], tri[2]), c = midpoint(tri[2], tri[0]);
      next.push_back({tri[0], a, c});
      next.push_back({tri[1], b, a});
      next.push_back({tri[2], c, b});
      next.push_back({a, b, c});
    }
    f = std::move(next);
  }
  Mesh m;
  for (const Vec3& p : v) m.vertices.push_back(radius * p);
  for (const auto& tri : f) m.add_face({tri[0], tri[1], tri[2]});
  return m;
}


// ---- Failure-class shapes (issue 13) ----

namespace {

double hole_radius(int i, int j, double small, double large) { return ((i + j) % 2 == 0) ? small : large; }

Vec3 hole_centre(int i, int j, int holes, double width) {
  const double pitch = width / holes;
  return Vec3(-width / 2 + pitch * (i + 0.5), -width / 2 + pitch * (j + 0.5), 0);
}

}  // namespace

PointCloud sample_holey_plate(int n, double width, double thickness, int holes, double radius_small,
                              double radius_large, uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<double> u01(0.0, 1.0);
  double hole_area = 0, wall_area = 0;
  for (int i = 0; i < holes; ++i) {
    for (int j = 0; j < holes; ++j) {
      const double r = hole_radius(i, j, radius_small, radius_large);
      hole_area += kPi * r * r;
      wall_area += 2 * kPi * r * thickness;
    }
  }
  const double faces_area = 2 * (width * width - hole_area);
  const double rim_area = 4 * width * thickness;
  const double total = faces_area + rim_area + wall_area;
  PointCloud c;
  c.positions.reserve(n);
  c.normals.reserve(n);
  while (static_cast<int>(c.size()) < n) {
    const double pick = u01(rng) * total;
    if (pick < faces_area) {
      const Vec3 p((u01(rng) - 0.5) * width, (u01(rng) - 0.5) * width, 0);
      bool inside = false;
      for (int i = 0; i < holes && !inside; ++i) {
        for (int j = 0; j < holes && !inside; ++j) {
          const Vec3 d = p - hole_centre(i, j, holes, width);
          inside = d.norm() < hole_radius(i, j, radius_small, radius_large);
        }
      }
      if (inside) continue;
      const double side = u01(rng) < 0.5 ? 1.0 : -1.0;
      c.positions.push_back(p + Vec3(0, 0, side * thickness / 2));
      c.normals.push_back(Vec3(0, 0, side));
    } else if (pick < faces_area + rim_area) {
      const int side = static_cast<int>(u01(rng) * 4) % 4;
      const double t = (u01(rng) - 0.5) * width, z = (u01(rng) - 0.5) * thickness;
      const double x[4] = {width / 2, -width / 2, t, t}, y[4] = {t, t, width / 2, -width / 2};
      const Vec3 nrm[4] = {Vec3::UnitX(), -Vec3::UnitX(), Vec3::UnitY(), -Vec3::UnitY()};
      c.positions.push_back(Vec3(x[side], y[side], z));
      c.normals.push_back(nrm[side]);
    } else {
      // A hole wall, chosen by its area.
      double w = (pick - faces_area - rim_area) / (2 * kPi * thickness);  // in units of radius
      int hi = 0, hj = 0;
      for (int k = 0; k < holes * holes; ++k) {
        hi = k / holes;
        hj = k % holes;
        const double r = hole_radius(hi, hj, radius_small, radius_large);
        if (w < r || k == holes * holes - 1) break;
        w -= r;
      }
      const double r = hole_radius(hi, hj, radius_small, radius_large);
      const double phi = 2 * kPi * u01(rng);
      const Vec3 dir(std::cos(phi), std::sin(phi), 0);
      c.positions.push_back(hole_centre(hi, hj, holes, width) + r * dir +
                            Vec3(0, 0, (u01(rng) - 0.5) * thickness));
      c.normals.push_back(-dir);  // the wall faces the hole's axis
    }
  }
  return c;
}

SurfaceTopology holey_plate_topology(int holes) { return {1, 0, 2 - 2 * holes * holes}; }

namespace {

constexpr double kPretzelHandleMajor = 0.45;

// Handle k of `handles`: a torus centred on the equator of the unit sphere at angle 2 pi k / handles,
// its axis tangent to the equator (so its ring lies in the plane through the z axis and the centre).
struct Handle {
  Vec3 centre, axis, radial;
};

Handle pretzel_handle(int k, int handles) {
  const double a = 2 * kPi * k / handles;
  Handle h;
  h.radial = Vec3(std::cos(a), std::sin(a), 0);
  h.centre = h.radial;
  h.axis = Vec3(-std::sin(a), std::cos(a), 0);
  return h;
}

double handle_sdf(const Vec3& p, const Handle& h, double r) {
  const Vec3 q = p - h.centre;
  const double along = q.dot(h.axis);
  const double ring = (q - along * h.axis).norm() - kPretzelHandleMajor;
  return std::hypot(ring, along) - r;
}

}  // namespace

PointCloud sample_pretzel(int n, int handles, double handle_radius, uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<double> u01(0.0, 1.0);
  const double sphere_area = 4 * kPi;
  const double handle_area = 4 * kPi * kPi * kPretzelHandleMajor * handle_radius;
  const double total = sphere_area + handles * handle_area;
  std::vector<Handle> hs;
  for (int k = 0; k < handles; ++k) hs.push_back(pretzel_handle(k, handles));
  PointCloud c;
  c.positions.reserve(n);
  c.normals.reserve(n);
  while (static_cast<int>(c.size()) < n) {
    const double pick = u01(rng) * total;
    if (pick < sphere_area) {
      const Vec3 d = random_unit(rng);
      bool inside = false;
      for (const Handle& h : hs) inside = inside || handle_sdf(d, h, handle_radius) < 0;
      if (inside) continue;
      c.positions.push_back(d);
      c.normals.push_back(d);
    } else {
      const int k = std::min(handles - 1, static_cast<int>((pick - sphere_area) / handle_area));
      const Handle& h = hs[k];
      const Vec3 e3 = h.axis.cross(h.radial);
      auto [p, nrm] = torus_point(rng, Vec3::Zero(), kPretzelHandleMajor, handle_radius);
      // The torus around z mapped to the handle's frame: x -> radial, y -> e3, z -> axis.
      const Vec3 q = h.centre + p.x() * h.radial + p.y() * e3 + p.z() * h.axis;
      const Vec3 m = nrm.x() * h.radial + nrm.y() * e3 + nrm.z() * h.axis;
      if (q.norm() < 1.0) continue;  // inside the body
      bool inside = false;
      for (int o = 0; o < handles; ++o) inside = inside || (o != k && handle_sdf(q, hs[o], handle_radius) < 0);
      if (inside) continue;
      c.positions.push_back(q);
      c.normals.push_back(m);
    }
  }
  return c;
}

SurfaceTopology pretzel_topology(int handles) { return {1, 0, 2 - 2 * handles}; }

PointCloud sample_parallel_sheets(int n, double side, double gap, uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<double> u01(0.0, 1.0);
  PointCloud c;
  for (int i = 0; i < n; ++i) {
    const double z = (i % 2 == 0) ? 0.0 : gap;
    c.positions.push_back(Vec3((u01(rng) - 0.5) * side, (u01(rng) - 0.5) * side, z));
    c.normals.push_back(Vec3::UnitZ());
  }
  return c;
}

SurfaceTopology parallel_sheets_topology() { return {2, 2, 2}; }

PointCloud sample_folded_sheet(int n, double side, double gap, uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<double> u01(0.0, 1.0);
  const double pi = 3.14159265358979323846, radius = gap / 2;
  const double fold_share = pi * radius / (2 * side + pi * radius);
  PointCloud c;
  for (int i = 0; i < n; ++i) {
    const double y = (u01(rng) - 0.5) * side;
    if (u01(rng) < fold_share) {
      const double a = (u01(rng) - 0.5) * pi;  // -pi/2 (lower sheet) .. pi/2 (upper)
      c.positions.push_back(Vec3(side / 2 + radius * std::cos(a), y, radius + radius * std::sin(a)));
      c.normals.push_back(Vec3(std::cos(a), 0, std::sin(a)));
    } else {
      const bool upper = u01(rng) < 0.5;
      c.positions.push_back(Vec3((u01(rng) - 0.5) * side, y, upper ? gap : 0.0));
      c.normals.push_back(upper ? Vec3::UnitZ() : Vec3(-Vec3::UnitZ()));
    }
  }
  return c;
}

SurfaceTopology folded_sheet_topology() { return {1, 1, 1}; }

PointCloud sample_noisy_ellipsoid(int n, double a, double b, double c_axis, double sigma, uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<double> u01(0.0, 1.0);
  std::normal_distribution<double> g(0.0, sigma);
  // Area element of the map u -> (a u_x, b u_y, c u_z) of the unit sphere: abc |(u_x/a, u_y/b, u_z/c)|.
  const double max_element = 1.0 / std::min({a, b, c_axis});
  PointCloud c;
  c.positions.reserve(n);
  c.normals.reserve(n);
  while (static_cast<int>(c.size()) < n) {
    const Vec3 u = random_unit(rng);
    const Vec3 grad(u.x() / a, u.y() / b, u.z() / c_axis);
    if (u01(rng) * max_element > grad.norm()) continue;
    c.positions.push_back(Vec3(a * u.x() + g(rng), b * u.y() + g(rng), c_axis * u.z() + g(rng)));
    c.normals.push_back(grad.normalized());
  }
  return c;
}

PointCloud sample_saddle(int n, double width, double k, uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<double> u01(0.0, 1.0);
  const double half = width / 2;
  const double max_element = std::sqrt(1 + 8 * k * k * half * half);
  PointCloud c;
  c.positions.reserve(n);
  c.normals.reserve(n);
  while (static_cast<int>(c.size()) < n) {
    const double x = (u01(rng) - 0.5) * width, y = (u01(rng) - 0.5) * width;
    const Vec3 up(-2 * k * x, 2 * k * y, 1.0);  // (-dz/dx, -dz/dy, 1)
    if (u01(rng) * max_element > up.norm()) continue;
    c.positions.push_back(Vec3(x, y, k * (x * x - y * y)));
    c.normals.push_back(up.normalized());
  }
  return c;
}

}  // namespace quadcloud::testing
