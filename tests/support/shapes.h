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

// Failure-class shapes of issue 13 (thin features a uniform target edge cannot resolve), each with
// the topology of the sampled surface.
struct SurfaceTopology {
  int components = 1;
  int boundary_loops = 0;
  int euler = 2;  // chi = V - E + F of a mesh of it
};
// A solid plate width x width x thickness (centred, faces z = +-thickness/2) with holes x holes
// circular through-holes of radii alternating between radius_small and radius_large on a regular
// grid: sharp edges, genus holes^2.
PointCloud sample_holey_plate(int n, double width, double thickness, int holes, double radius_small,
                              double radius_large, uint64_t seed);
SurfaceTopology holey_plate_topology(int holes);
// A pretzel: a unit sphere with `handles` thin handles (half-tori of major radius 0.45 and minor
// radius handle_radius standing on the equator, in the planes through the z axis), union without a
// blend: genus `handles`.
PointCloud sample_pretzel(int n, int handles, double handle_radius, uint64_t seed);
SurfaceTopology pretzel_topology(int handles);
// Two parallel open squares side x side at z = 0 and z = gap, n / 2 points each (two components,
// two boundary loops, chi 2).
PointCloud sample_parallel_sheets(int n, double side, double gap, uint64_t seed);
SurfaceTopology parallel_sheets_topology();
// The same two squares joined along their sides at x = side / 2 by a half cylinder of diameter
// `gap` (one open sheet folded double), n points uniform by area: one component, one loop, chi 1.
PointCloud sample_folded_sheet(int n, double side, double gap, uint64_t seed);
SurfaceTopology folded_sheet_topology();
// An open saddle z = k (x^2 - y^2) over [-w/2, w/2]^2, uniform by area (one boundary loop, chi 1).
PointCloud sample_saddle(int n, double width, double k, uint64_t seed);
// An ellipsoid with semi-axes a, b, c, uniform by area, with isotropic Gaussian noise of `sigma`
// (absolute units) per coordinate. Closed, genus 0.
PointCloud sample_noisy_ellipsoid(int n, double a, double b, double c, double sigma, uint64_t seed);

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
