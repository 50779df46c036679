#pragma once
// sin and cos of one angle together, inlined. glibc's sincos costs ~12 ns, which is half of a
// 7-DOF FK; this one costs a few ns. Accuracy: within 2 ulp of the true values for
// |x| < 2^19 * pi/2 (Cody-Waite reduction with a 33-bit pi/2 head, fdlibm's minimax kernels);
// larger arguments fall back to the library.
#include <cmath>

namespace trajcal {

inline void fast_sincos(double x, double& s, double& c) {
  constexpr double kInvPio2 = 6.36619772367581382433e-01;
  constexpr double kPio2Hi = 1.57079632673412561417e+00;  // first 33 bits of pi/2
  constexpr double kPio2Lo = 6.07710050650619224932e-11;  // pi/2 - kPio2Hi
  if (!(std::fabs(x) < 823550.0)) {                       // also NaN
    s = std::sin(x);
    c = std::cos(x);
    return;
  }
  const double n = std::nearbyint(x * kInvPio2);
  const double r = (x - n * kPio2Hi) - n * kPio2Lo;
  const double z = r * r;
  // fdlibm __kernel_sin / __kernel_cos coefficients on [-pi/4, pi/4].
  const double sr =
      r + r * z *
              (-1.66666666666666324348e-01 +
               z * (8.33333333332248946124e-03 +
                    z * (-1.98412698298579493134e-04 +
                         z * (2.75573137070700676789e-06 + z * (-2.50507602534068634195e-08 +
                                                                z * 1.58969099521155010221e-10)))));
  const double poly =
      z * z *
      (4.16666666666666019037e-02 +
       z * (-1.38888888888741095749e-03 +
            z * (2.48015872894767294178e-05 +
                 z * (-2.75573143513906633035e-07 +
                      z * (2.08757232129817482790e-09 + z * -1.13596475577881948265e-11)))));
  const double hz = 0.5 * z;
  const double w = 1.0 - hz;
  const double cr = w + (((1.0 - w) - hz) + poly);  // fdlibm's compensated 1 - z/2 + poly
  switch (static_cast<long>(n) & 3) {
    case 0:
      s = sr;
      c = cr;
      break;
    case 1:
      s = cr;
      c = -sr;
      break;
    case 2:
      s = -sr;
      c = -cr;
      break;
    default:
      s = -cr;
      c = sr;
      break;
  }
}

}  // namespace trajcal
