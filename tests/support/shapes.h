// Point clouds and meshes of shapes with known answers, generated in code, seeded.
//
// Samplers are uniform by area and fill `normals` with the exact outward unit normals; clear them
// (`cloud.normals.clear()`) to test estimation.
#pragma once

#include <Eigen/Geometry>
#include <cstdint>

#include "quadcloud/engine/mesh.h"
#include "quadcloud/engine/point_cloud.h"

namespace quadcloud::testing {

PointCloud sample_sphere(int n, double radius, uint64_t seed);
// Torus around the z axis: major radius R (centre to tube centre), minor radius r.
PointCloud sample_torus(int n, double R, double r, uint64_t seed);
// Open cylinder around the z axis, z in [-height/2, height/2] (two boundary loops).
PointCloud sample_cylinder(int n, double radius, double height, uint64_t seed);
// Plane patch z = 0, [-w/2, w/2] x [-h/2, h/2], normal +z (one boundary loop).
PointCloud sample_plane(int n, double width, double height, uint64_t seed);
// A thin closed disc (a flat slab with a rounded rim): the points within thickness/2 of the disc of
// the given radius in the plane z = 0, so two flat sides thickness apart and a half-torus rim. Genus 0.
PointCloud sample_thin_disc(int n, double radius, double thickness, uint64_t seed);
// A genus-2 closed surface: two tori of major radius 1, minor radius 0.35, centres at x = -1 and
// x = +1, blended smoothly where they meet. Roughly uniform (projected, then thinned).
PointCloud sample_double_torus(int n, uint64_t seed);

// Isotropic Gaussian noise, per-coordinate sigma = `fraction` of the bounding-box diagonal.
void add_noise(PointCloud& cloud, double fraction, uint64_t seed);
// Flip each normal with probability `probability`.
void flip_normals(PointCloud& cloud, double probability, uint64_t seed);
// p -> scale * R p + t for positions, R n for normals.
void transform(PointCloud& cloud, const Eigen::Matrix3d& rotation, const Vec3& translation, double scale);

// Triangle meshes with exact topology: a torus from an nu x nv grid (chi 0), an icosphere with
// `subdivisions` levels (chi 2), both closed and consistently oriented outward.
Mesh make_torus_mesh(int nu, int nv, double R, double r);
Mesh make_icosphere(int subdivisions, double radius);

}  // namespace quadcloud::testing
