// Preconditioned conjugate gradients for the engine's Hermitian positive definite systems given as
// operators (the field solves: the mesh field without a matrix, the cross field with a two-level
// preconditioner). Real or complex Eigen vectors.
#pragma once

#include <complex>

namespace quadcloud {

// Solves A x = b from the start `x`. `apply(v, out)` sets out = A v; `precondition(r, out)` sets
// out = M^-1 r (M Hermitian positive definite). True when |b - A x| <= tolerance |b| within
// `max_iterations` and x is finite; false otherwise, or when A or M showed not positive definite
// (the caller then falls back to a factorization).
template <typename Vector, typename Apply, typename Precondition>
bool conjugate_gradient(const Apply& apply, const Precondition& precondition, const Vector& b, double tolerance,
                        int max_iterations, Vector& x) {
  const double b_norm = b.norm();
  if (!(b_norm > 0)) {
    x.setZero();
    return true;
  }
  Vector r, z, p, ap;
  apply(x, ap);
  r = b - ap;
  precondition(r, z);
  p = z;
  double rz = std::real(r.dot(z));
  for (int it = 0; it < max_iterations; ++it) {
    if (r.norm() <= tolerance * b_norm) return x.allFinite();
    apply(p, ap);
    const double pap = std::real(p.dot(ap));
    if (!(pap > 0) || !(rz > 0)) return false;
    const double alpha = rz / pap;
    x += alpha * p;
    r -= alpha * ap;
    precondition(r, z);
    const double rz_next = std::real(r.dot(z));
    p = z + (rz_next / rz) * p;
    rz = rz_next;
  }
  return r.norm() <= tolerance * b_norm && x.allFinite();
}

}  // namespace quadcloud
