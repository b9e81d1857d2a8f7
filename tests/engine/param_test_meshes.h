// Triangle meshes and guide fields for the parameterization tests (param_test), generated in code:
// plane grid (open, 1 loop), open cylinder (2 loops), genus-2 mesh (two tori joined by a tube),
// plus a small OBJ writer to look at the results (set QC_PARAM_OBJ_DIR to a directory).
#pragma once

#include <cmath>
#include <cstdlib>
#include <fstream>
#include <map>
#include <numbers>
#include <string>
#include <utility>
#include <vector>

#include "quadcloud/engine/mesh.h"
#include "quadcloud/engine/point_cloud.h"

namespace quadcloud::testing {

constexpr double kParamPi = std::numbers::pi;

// Grid of nx x ny squares over [0, w] x [0, h] at z = 0, normal +z.
inline Mesh make_plane_grid(int nx, int ny, double w, double h) {
  Mesh m;
  for (int j = 0; j <= ny; ++j) {
    for (int i = 0; i <= nx; ++i) m.vertices.emplace_back(w * i / nx, h * j / ny, 0.0);
  }
  auto id = [&](int i, int j) { return static_cast<int32_t>(j * (nx + 1) + i); };
  for (int j = 0; j < ny; ++j) {
    for (int i = 0; i < nx; ++i) {
      m.add_face({id(i, j), id(i + 1, j), id(i + 1, j + 1)});
      m.add_face({id(i, j), id(i + 1, j + 1), id(i, j + 1)});
    }
  }
  return m;
}

// Open cylinder around z, nu segments around, nv along, z in [-height/2, height/2], outward.
inline Mesh make_open_cylinder(int nu, int nv, double radius, double height) {
  Mesh m;
  for (int j = 0; j <= nv; ++j) {
    for (int i = 0; i < nu; ++i) {
      const double phi = 2 * kParamPi * i / nu;
      m.vertices.emplace_back(radius * std::cos(phi), radius * std::sin(phi), -height / 2 + height * j / nv);
    }
  }
  auto id = [&](int i, int j) { return static_cast<int32_t>(j * nu + (i % nu)); };
  for (int j = 0; j < nv; ++j) {
    for (int i = 0; i < nu; ++i) {
      m.add_face({id(i, j), id(i + 1, j), id(i + 1, j + 1)});
      m.add_face({id(i, j), id(i + 1, j + 1), id(i, j + 1)});
    }
  }
  return m;
}

// Genus 2: two tori (major R, minor r, nu x nv grid) side by side along x, each with a 2 x 2 patch
// removed where they face each other, the two holes joined by a tube of 8 quads.
inline Mesh make_genus2_mesh(int nu, int nv, double R, double r, double gap) {
  const double offset = 2 * (R + r) + gap;
  Mesh m;
  auto pos = [&](int i, int j) {
    const double phi = 2 * kParamPi * i / nu, th = 2 * kParamPi * j / nv;
    return Vec3((R + r * std::cos(th)) * std::cos(phi), (R + r * std::cos(th)) * std::sin(phi), r * std::sin(th));
  };
  auto id = [&](int t, int i, int j) {
    return static_cast<int32_t>(t * nu * nv + ((i + nu) % nu) * nv + (j + nv) % nv);
  };
  for (int t = 0; t < 2; ++t) {
    for (int i = 0; i < nu; ++i) {
      for (int j = 0; j < nv; ++j) {
        const Vec3 p = pos(i, j);
        // Torus B: turned by pi about z and moved along x (orientation kept).
        m.vertices.push_back(t == 0 ? p : Vec3(offset - p.x(), -p.y(), p.z()));
      }
    }
  }
  auto in_patch = [&](int i, int j) {  // squares (i, j) with i, j in {-1, 0}
    const int ii = (i + nu) % nu, jj = (j + nv) % nv;
    return (ii == 0 || ii == nu - 1) && (jj == 0 || jj == nv - 1);
  };
  for (int t = 0; t < 2; ++t) {
    for (int i = 0; i < nu; ++i) {
      for (int j = 0; j < nv; ++j) {
        if (in_patch(i, j)) continue;
        m.add_face({id(t, i, j), id(t, i + 1, j), id(t, i + 1, j + 1)});
        m.add_face({id(t, i, j), id(t, i + 1, j + 1), id(t, i, j + 1)});
      }
    }
  }
  // The hole of A is the ring of (i, j) in {-1, 0, 1}^2 minus the centre; a(i, j) meets b(-i, j).
  std::map<std::pair<int, int>, int> count;  // boundary halfedges of A
  for (std::size_t f = 0; f < m.face_count(); ++f) {
    const auto vs = m.face(f);
    for (int k = 0; k < 3; ++k) count[{vs[k], vs[(k + 1) % 3]}] += 1;
  }
  std::vector<std::pair<int, int>> loop;
  for (const auto& [e, n] : count) {
    if (e.first < nu * nv && count.find({e.second, e.first}) == count.end()) loop.push_back(e);
  }
  auto partner = [&](int a) {
    const int i = a / nv, j = a % nv;
    return id(1, -i, j);
  };
  for (const auto& [p, q] : loop) {
    m.add_face({q, p, partner(p)});
    m.add_face({q, partner(p), partner(q)});
  }
  return m;
}

// Write a polygon mesh as OBJ into $QC_PARAM_OBJ_DIR/<name>.obj when that variable is set.
inline void maybe_write_obj(const Mesh& mesh, const std::string& name) {
  const char* dir = std::getenv("QC_PARAM_OBJ_DIR");
  if (dir == nullptr) return;
  std::ofstream out(std::string(dir) + "/" + name + ".obj");
  for (const Vec3& p : mesh.vertices) out << "v " << p.x() << ' ' << p.y() << ' ' << p.z() << '\n';
  for (std::size_t f = 0; f < mesh.face_count(); ++f) {
    out << 'f';
    for (int v : mesh.face(f)) out << ' ' << v + 1;
    out << '\n';
  }
}

}  // namespace quadcloud::testing
