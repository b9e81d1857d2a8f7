#include "stages/register_scans.h"

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>
#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <map>

#include "knn_index.h"
#include "parallel.h"
#include "stages/estimate.h"

namespace quadcloud {
namespace {

// world = R local + t; local is the position the scan came with.
struct Pose {
  Eigen::Matrix3d r = Eigen::Matrix3d::Identity();
  Vec3 t = Vec3::Zero();
  Vec3 apply(const Vec3& local) const { return r * local + t; }
  Vec3 to_local(const Vec3& world) const { return r.transpose() * (world - t); }
};

struct Scan {
  uint32_t number = 0;
  std::vector<int32_t> members;       // indices into the points
  std::vector<Vec3> samples;          // local
  std::vector<Vec3> sample_normals;   // local, zero where no plane was fitted
  bool movable = false;
  Vec3 view = Vec3::Zero();           // local: the side its normals face (orient_towards_view), or zero
  BoundingBox box;                    // local
  Pose pose;
};

// The normal of the plane through the nearest points of `q` in one scan (zero when too few).
Vec3 plane_normal(const KnnIndex& index, const Vec3& q) {
  int32_t idx[kRegisterPlaneNeighbours];
  double d2[kRegisterPlaneNeighbours];
  Vec3 pts[kRegisterPlaneNeighbours];
  const int found = index.knn(q, kRegisterPlaneNeighbours, idx, d2, pts);
  if (found < 3) return Vec3::Zero();
  return points_pca(pts, found).axes.eigenvectors().col(0);
}

// A depth scan sees the faces turned towards it, from outside the object: its normals, turned to
// the side of their principal axis that points from the cloud's centroid to the scan's, face the
// viewer, and the two faces of a thin part seen from either side face apart (a pair across the part
// is refused). A scan whose normals do not lie to one side of an axis (kRegisterOrientedShare; a scan
// from all round) or whose centroid lies too near the cloud's along it (kRegisterViewOffset of its
// radius: two views of a terrain from above) is left unoriented (pairs then agree up to sign).
// `samples` and `centre` local to the scan.
Vec3 orient_towards_view(const std::vector<Vec3>& samples, std::vector<Vec3>& normals, const Vec3& centre) {
  Eigen::Matrix3d scatter = Eigen::Matrix3d::Zero();
  for (const Vec3& n : normals) scatter += n * n.transpose();
  Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> eig;
  eig.computeDirect(scatter);
  Vec3 view = eig.eigenvectors().col(2);
  std::size_t clear = 0, fitted = 0;
  for (const Vec3& n : normals) {
    if (n.isZero()) continue;
    ++fitted;
    clear += std::abs(n.dot(view)) > kRegisterViewCosine;
  }
  if (fitted == 0 || static_cast<double>(clear) < kRegisterOrientedShare * static_cast<double>(fitted)) return Vec3::Zero();
  Vec3 own = Vec3::Zero();
  for (const Vec3& p : samples) own += p;
  own /= static_cast<double>(samples.size());
  double radius = 0;
  for (const Vec3& p : samples) radius += (p - own).squaredNorm();
  radius = std::sqrt(radius / static_cast<double>(samples.size()));
  const double offset = (own - centre).dot(view);
  if (!(std::abs(offset) > kRegisterViewOffset * radius)) return Vec3::Zero();
  if (offset < 0) view = -view;
  for (Vec3& n : normals) {
    if (n.dot(view) < 0) n = -n;
  }
  return view;
}

struct Pair {
  Vec3 p = Vec3::Zero(), n = Vec3::Zero();  // the sample (world) and the target's plane normal
  double r = 0;                             // (p - q) . n
  bool ok = false;
};

struct Registrar {
  std::vector<Scan>& scans;
  const std::vector<KnnIndex>& indices;
  double max_distance = 0, max_in_plane = 0;

  // Each sample of scan s (at its pose) with the nearest point of the other scans (at theirs).
  void pairs_of(std::size_t s, std::vector<Pair>& pairs) const {
    const Scan& scan = scans[s];
    pairs.assign(scan.samples.size(), Pair{});
    parallel_for(static_cast<int64_t>(scan.samples.size()), [&](int64_t i) {
      const Vec3 np = scan.pose.r * scan.sample_normals[i];
      if (np.isZero()) return;
      const Vec3 p = scan.pose.apply(scan.samples[i]);
      double best = max_distance * max_distance;
      std::size_t best_scan = scans.size();
      Vec3 best_q = Vec3::Zero();
      for (std::size_t t = 0; t < scans.size(); ++t) {
        if (t == s) continue;
        int32_t idx;
        double d2;
        Vec3 q;
        const Vec3 local = scans[t].pose.to_local(p);
        const BoundingBox& box = scans[t].box;
        if (((box.min - local).cwiseMax(local - box.max)).maxCoeff() > max_distance) continue;  // far from scan t
        if (indices[t].knn_within(local, 1, std::sqrt(best), &idx, &d2, &q) == 1 && d2 < best) {
          best = d2;
          best_scan = t;
          best_q = q;
        }
      }
      if (best_scan == scans.size()) return;
      const Pose& target = scans[best_scan].pose;
      const Vec3 n = target.r * plane_normal(indices[best_scan], best_q);
      const Vec3 view = target.r * scans[best_scan].view;
      if (!view.isZero() && !scans[s].view.isZero()) {
        // Both scans oriented: the target's normal turned to its scan's view, and the two must face
        // alike (not the two faces of a thin part).
        if ((n.dot(view) < 0 ? -n : n).dot(np) < kRegisterNormalAgreement) return;
      } else if (std::abs(n.dot(np)) < kRegisterNormalAgreement) {
        return;
      }
      const Vec3 d = p - target.apply(best_q);
      const double r = d.dot(n);
      if (d.squaredNorm() - r * r > max_in_plane * max_in_plane) return;
      pairs[i] = Pair{p, n, r, true};
    }, 64);
  }

  // The median |r| of each scan's pairs and of all of them, at the poses as they are.
  void measure(std::vector<double>& per_scan, std::vector<std::size_t>& counts, double& all, std::size_t& total) const {
    per_scan.assign(scans.size(), 0);
    counts.assign(scans.size(), 0);
    std::vector<double> every;
    std::vector<Pair> pairs;
    for (std::size_t s = 0; s < scans.size(); ++s) {
      pairs_of(s, pairs);
      std::vector<double> mine;
      for (const Pair& pair : pairs) {
        if (pair.ok) mine.push_back(std::abs(pair.r));
      }
      counts[s] = mine.size();
      every.insert(every.end(), mine.begin(), mine.end());
      per_scan[s] = median(std::move(mine));
    }
    total = every.size();
    all = median(std::move(every));
  }

  // One point-to-plane step of scan s against the others (robust Tukey weights, its rotation about
  // its centroid); how far it moved its samples at most.
  double step(std::size_t s, double spacing, std::vector<double>& residuals) {
    Scan& scan = scans[s];
    std::vector<Pair> pairs;
    pairs_of(s, pairs);
    std::vector<double> abs_r;
    Vec3 c = Vec3::Zero();
    for (const Pair& pair : pairs) {
      if (!pair.ok) continue;
      abs_r.push_back(std::abs(pair.r));
      c += pair.p;
    }
    residuals.insert(residuals.end(), abs_r.begin(), abs_r.end());
    if (abs_r.size() < 20) return 0;
    c /= static_cast<double>(abs_r.size());
    double lever = 0;
    for (const Pair& pair : pairs) {
      if (pair.ok) lever += (pair.p - c).squaredNorm();
    }
    lever = std::sqrt(lever / static_cast<double>(abs_r.size()));
    if (!(lever > 0)) return 0;
    const double sigma = std::max(1.4826 * median(abs_r), 0.05 * spacing);
    const double cutoff = 4.685 * sigma;
    Eigen::Matrix<double, 6, 6> a = Eigen::Matrix<double, 6, 6>::Zero();
    Eigen::Matrix<double, 6, 1> b = Eigen::Matrix<double, 6, 1>::Zero();
    for (const Pair& pair : pairs) {
      if (!pair.ok || std::abs(pair.r) >= cutoff) continue;
      const double u = pair.r / cutoff;
      const double w = (1 - u * u) * (1 - u * u);
      Eigen::Matrix<double, 6, 1> j;
      j.head<3>() = (pair.p - c).cross(pair.n) / lever;
      j.tail<3>() = pair.n;
      a += w * j * j.transpose();
      b += w * pair.r * j;
    }
    // A ridge towards the pose the scan came with keeps what the pairs hardly fix (a flat scan's slide
    // in its plane, a sphere's turn about its centre) where it was: the correction so far, in the
    // step's terms (its rotation scaled by the lever, the centroid's displacement), is pulled back.
    // With a ridge on the step alone a sphere's 4 scans 2 cells off turned 13.6 degrees over 12
    // sweeps (1e-3) or 2.0 degrees at 0.3 cells (1e-6).
    const double ridge = kRegisterRidge * a.trace() / 6 + 1e-30;
    const Eigen::AngleAxisd turned(scan.pose.r);
    Eigen::Matrix<double, 6, 1> so_far;
    so_far.head<3>() = turned.angle() * turned.axis() * lever;
    so_far.tail<3>() = c - scan.pose.to_local(c);
    const Eigen::Matrix<double, 6, 1> x =
        -(a + ridge * Eigen::Matrix<double, 6, 6>::Identity()).ldlt().solve(b + ridge * so_far);
    if (!x.allFinite()) return 0;
    const Vec3 omega = x.head<3>() / lever;
    const Vec3 tau = x.tail<3>();
    const double angle = omega.norm();
    const Eigen::Matrix3d rot =
        angle > 0 ? Eigen::AngleAxisd(angle, omega / angle).toRotationMatrix() : Eigen::Matrix3d::Identity();
    scan.pose.r = rot * scan.pose.r;
    scan.pose.t = rot * (scan.pose.t - c) + c + tau;
    return tau.norm() + 2 * angle * lever;
  }
};

}  // namespace

StatusOr<ScanRegistration> register_scans(std::vector<Vec3>& points, std::vector<Vec3>& normals,
                                          const std::vector<uint32_t>& scan_index, Progress* progress,
                                          bool apply) {
  ScanRegistration out;
  if (scan_index.size() != points.size()) return out;
  std::map<uint32_t, std::size_t> slot;
  for (uint32_t s : scan_index) slot.emplace(s, 0);
  if (slot.size() < 2) return out;
  std::vector<Scan> scans(slot.size());
  std::size_t k = 0;
  for (auto& [number, at] : slot) {
    at = k;
    scans[k++].number = number;
  }
  for (std::size_t i = 0; i < points.size(); ++i) scans[slot[scan_index[i]]].members.push_back(static_cast<int32_t>(i));
  Vec3 centre = Vec3::Zero();
  for (const Vec3& p : points) centre += p;
  centre /= static_cast<double>(points.size());
  std::vector<KnnIndex> indices;
  indices.reserve(scans.size());
  std::vector<double> spacings;
  for (Scan& scan : scans) {
    std::vector<Vec3> own;
    own.reserve(scan.members.size());
    for (int32_t i : scan.members) own.push_back(points[i]);
    scan.box = bounding_box(own);
    const std::size_t stride = std::max<std::size_t>(1, (own.size() + kRegisterSamples - 1) / kRegisterSamples);
    for (std::size_t i = 0; i < own.size(); i += stride) scan.samples.push_back(own[i]);
    QC_ASSIGN_OR_RETURN(KnnIndex index, KnnIndex::build(std::move(own)));
    scan.movable = scan.members.size() >= kRegisterMinScanPoints;
    scan.sample_normals.assign(scan.samples.size(), Vec3::Zero());
    std::vector<double> gaps(scan.samples.size(), 0);
    parallel_for(static_cast<int64_t>(scan.samples.size()), [&](int64_t i) {
      scan.sample_normals[i] = plane_normal(index, scan.samples[i]);
      int32_t idx[2];
      double d2[2];
      if (index.knn(scan.samples[i], 2, idx, d2) == 2) gaps[i] = std::sqrt(d2[1]);
    }, 64);
    if (scan.movable) spacings.push_back(median(std::move(gaps)));
    scan.view = orient_towards_view(scan.samples, scan.sample_normals, centre);
    indices.push_back(std::move(index));
  }
  out.spacing = median(spacings);
  Registrar reg{scans, indices, kRegisterPairSpacings * out.spacing, kRegisterInPlaneSpacings * out.spacing};
  out.scans.resize(scans.size());
  std::vector<double> before, after;
  std::vector<std::size_t> count_before, count_after;
  if (out.spacing > 0) {
    reg.measure(before, count_before, out.residual_before, out.pairs_before);
    double last = 0;
    for (out.sweeps = 0; out.sweeps < kRegisterSweeps;) {
      double moved = 0;
      std::vector<double> residuals;
      for (std::size_t s = 0; s < scans.size(); ++s) {
        if (scans[s].movable) moved = std::max(moved, reg.step(s, out.spacing, residuals));
      }
      ++out.sweeps;
      QC_RETURN_IF_ERROR(check_progress(progress, "register", static_cast<double>(out.sweeps) / kRegisterSweeps));
      const double residual = median(std::move(residuals));
      if (moved < kRegisterSettled * out.spacing || (out.sweeps > 1 && residual > kRegisterSweepGain * last)) break;
      last = residual;
    }
    // The scans moved together (each towards the others): the mean displacement of the points is
    // taken out, so that the cloud stays where it was.
    Vec3 drift = Vec3::Zero();
    for (const Scan& scan : scans) {
      for (const Vec3& p : scan.samples) {
        drift += (scan.pose.apply(p) - p) * (static_cast<double>(scan.members.size()) / static_cast<double>(scan.samples.size()));
      }
    }
    drift /= static_cast<double>(points.size());
    for (Scan& scan : scans) scan.pose.t -= drift;
    reg.measure(after, count_after, out.residual_after, out.pairs_after);
  } else {
    before.assign(scans.size(), 0);
    after = before;
    count_before.assign(scans.size(), 0);
    count_after = count_before;
  }
  out.applied = apply && out.pairs_before > 0 && out.residual_after < kRegisterMinGain * out.residual_before;
  for (std::size_t s = 0; s < scans.size(); ++s) {
    const Scan& scan = scans[s];
    ScanCorrection& c = out.scans[s];
    c.scan = scan.number;
    c.points = scan.members.size();
    c.pairs = count_after[s];
    Vec3 centroid = Vec3::Zero();
    for (int32_t i : scan.members) centroid += points[i];
    centroid /= static_cast<double>(scan.members.size());
    c.shift = (scan.pose.apply(centroid) - centroid).norm();
    c.rotation_deg = Eigen::AngleAxisd(scan.pose.r).angle() * 180 / M_PI;
    c.residual_before = before[s];
    c.residual_after = after[s];
  }
  if (!out.applied) return out;
  const bool with_normals = normals.size() == points.size();
  for (const Scan& scan : scans) {
    for (int32_t i : scan.members) {
      points[i] = scan.pose.apply(points[i]);
      if (with_normals) normals[i] = scan.pose.r * normals[i];
    }
  }
  return out;
}

namespace {

std::string fmt(double x) {
  char buf[64];
  std::snprintf(buf, sizeof buf, "%.3g", x);
  return buf;
}

// The scan whose pairs disagree the most before registration.
const ScanCorrection* worst_scan(const ScanRegistration& registration) {
  const ScanCorrection* worst = nullptr;
  for (const ScanCorrection& c : registration.scans) {
    if (c.pairs > 0 && (worst == nullptr || c.residual_before > worst->residual_before)) worst = &c;
  }
  return worst;
}

}  // namespace

void report_registration(const ScanRegistration& registration, double scale, Diagnostics& diag) {
  diag.counts["registration_scans"] = static_cast<double>(registration.scans.size());
  diag.counts["registration_applied"] = registration.applied ? 1 : 0;
  diag.counts["registration_sweeps"] = registration.sweeps;
  diag.counts["registration_pairs"] = static_cast<double>(registration.pairs_after);
  diag.counts["registration_residual_before"] = registration.residual_before * scale;
  diag.counts["registration_residual_after"] = registration.residual_after * scale;
  double max_shift = 0, max_rotation = 0;
  const ScanCorrection* largest = nullptr;
  for (const ScanCorrection& c : registration.scans) {
    const std::string name = "registration_scan_" + std::to_string(c.scan) + "_";
    diag.counts[name + "shift"] = c.shift * scale;
    diag.counts[name + "rotation_deg"] = c.rotation_deg;
    diag.counts[name + "residual_before"] = c.residual_before * scale;
    diag.counts[name + "residual_after"] = c.residual_after * scale;
    if (largest == nullptr || c.shift > largest->shift) largest = &c;
    max_shift = std::max(max_shift, c.shift);
    max_rotation = std::max(max_rotation, c.rotation_deg);
  }
  diag.counts["registration_max_shift"] = max_shift * scale;
  diag.counts["registration_max_rotation_deg"] = max_rotation;
  const ScanCorrection* worst = worst_scan(registration);
  if (!registration.applied || worst == nullptr || largest == nullptr) return;
  const double s = registration.spacing;
  diag.warnings.push_back(
      "the " + std::to_string(registration.scans.size()) + " scans disagreed by a median " +
      fmt(registration.residual_before * scale) + " (" + fmt(registration.residual_before / s) +
      " of a scan's point spacing) where they overlap, scan " + std::to_string(worst->scan) + " the most (" +
      fmt(worst->residual_before * scale) + "); each was moved onto the others (rigid point-to-plane ICP, " +
      "the largest correction scan " + std::to_string(largest->scan) + "'s: " + fmt(largest->shift * scale) +
      " and " + fmt(largest->rotation_deg) + " degrees), after which they disagree by " +
      fmt(registration.residual_after * scale) + " (" + fmt(registration.residual_after / s) +
      " of a spacing); register them better for a sharper mesh");
}

std::string misregistered_advice(const ScanRegistration& registration, bool registered, double scale) {
  const std::string scans = std::to_string(registration.scans.size());
  std::string text = "; the cloud is " + scans + " scans, and layers that each come from a different scan are one "
                     "surface seen twice: sampling them more densely keeps the layers; register the scans";
  if (registration.pairs_before == 0) return text;
  text += ": they disagree by a median " + fmt(registration.residual_before * scale) + " (" +
          fmt(registration.residual_before / registration.spacing) + " of a scan's point spacing) where they overlap";
  if (!registered) return text + " (fine registration was turned off)";
  return text + (registration.applied ? ", " + fmt(registration.residual_after * scale) + " after the fine registration"
                                      : " and the fine registration did not bring them closer");
}

}  // namespace quadcloud
