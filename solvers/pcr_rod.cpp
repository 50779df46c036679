#include "solvers/pcr_rod.hpp"

#include <cvode/cvode.h>
#include <kinsol/kinsol.h>
#include <kinsol/kinsol_ls.h>
#include <nvector/nvector_serial.h>
#include <sundials/sundials_context.h>
#include <sunlinsol/sunlinsol_dense.h>
#include <sunmatrix/sunmatrix_dense.h>
#include <sunnonlinsol/sunnonlinsol_fixedpoint.h>

#include <Eigen/LU>
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>

#include "problems/error.hpp"

namespace trajcal {

const char* to_string(PcrRodStatus status) {
  switch (status) {
    case PcrRodStatus::Success: return "success";
    case PcrRodStatus::NotConverged: return "not converged";
    case PcrRodStatus::InvalidInput: return "invalid input";
    case PcrRodStatus::IntegrationFailed: return "integration failed";
  }
  return "unknown";
}

namespace {

constexpr int kArmStates = 20;
// A warm start is tried first only when the tangent predictor moves the EE by at most
// kWarmStartReach arm lengths and every base angle by at most kWarmStartAngle [rad]; the same
// for solve_inverse with the target move. Beyond, the CC guess goes first.
constexpr double kWarmStartReach = 0.1;
constexpr double kWarmStartAngle = 0.5;
constexpr double kInverseWarmStartReach = 0.1;
// Newton iterations per load-continuation step.
constexpr int kContinuationIterations = 8;
constexpr int kMaxUnknowns = 4 * kMaxPcrArms + 2;
using Vec = Eigen::Matrix<double, Eigen::Dynamic, 1, 0, kMaxUnknowns, 1>;
using Mat = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, 0, kMaxUnknowns, kMaxUnknowns>;
using ArmState = std::array<double, kArmStates>;

// An arm's integrated state (dimensionless): (x, y) relative to the base / l, theta, mu = m l/EI,
// then the sensitivities d(x, y, theta, mu) / d(theta0, fx, fy, t) as four rows of four, with
// f = F l^2 / EI and t = tau l / EI.
enum : int { kX = 0, kY = 1, kTh = 2, kMu = 3, kSx = 4, kSy = 8, kSth = 12, kSmu = 16 };

inline void arm_rhs(const double* y, double* dy, double fx, double fy) {
  const double c = std::cos(y[kTh]);
  const double s = std::sin(y[kTh]);
  dy[kX] = c;
  dy[kY] = s;
  dy[kTh] = y[kMu];
  dy[kMu] = fx * s - fy * c;
  const double a = fx * c + fy * s;  // d(mu')/d theta
  for (int j = 0; j < 4; ++j) {
    const double st = y[kSth + j];
    dy[kSx + j] = -s * st;
    dy[kSy + j] = c * st;
    dy[kSth + j] = y[kSmu + j];
    dy[kSmu + j] = a * st;
  }
  dy[kSmu + 1] += s;  // d(mu')/d fx
  dy[kSmu + 2] -= c;  // d(mu')/d fy
}

inline void arm_initial(double theta0, double t, double* y) {
  std::fill(y, y + kArmStates, 0.0);
  y[kTh] = theta0;
  y[kMu] = t;
  y[kSth + 0] = 1.0;
  y[kSmu + 3] = 1.0;
}

inline void rk4_step(double* y, double h, double fx, double fy) {
  double k1[kArmStates], k2[kArmStates], k3[kArmStates], k4[kArmStates], tmp[kArmStates];
  arm_rhs(y, k1, fx, fy);
  for (int j = 0; j < kArmStates; ++j) tmp[j] = y[j] + 0.5 * h * k1[j];
  arm_rhs(tmp, k2, fx, fy);
  for (int j = 0; j < kArmStates; ++j) tmp[j] = y[j] + 0.5 * h * k2[j];
  arm_rhs(tmp, k3, fx, fy);
  for (int j = 0; j < kArmStates; ++j) tmp[j] = y[j] + h * k3[j];
  arm_rhs(tmp, k4, fx, fy);
  const double h6 = h / 6.0;
  for (int j = 0; j < kArmStates; ++j) y[j] += h6 * (k1[j] + 2.0 * (k2[j] + k3[j]) + k4[j]);
}

bool all_finite(const double* v, int n) {
  for (int i = 0; i < n; ++i)
    if (!std::isfinite(v[i])) return false;
  return true;
}

void silent_error_handler(int, const char* module, const char* function, char* msg, void* data) {
  // Keep the last SUNDIALS message for the result (no printing; fixed buffer, no allocation).
  char* buffer = static_cast<char*>(data);
  std::snprintf(buffer, 256, "%s/%s: %s", module ? module : "", function ? function : "",
                msg ? msg : "");
}

void silent_info_handler(const char*, const char*, char*, void*) {}

std::string format(const char* fmt, double a, double b = 0.0, double c = 0.0) {
  char buffer[256];
  std::snprintf(buffer, sizeof buffer, fmt, a, b, c);
  return buffer;
}

}  // namespace

struct PcrRodModel::Impl {
  PcrModel model;
  PcrRodOptions opt;
  int n = 0;   // arms
  int nu = 0;  // unknowns = residuals = 4 n + 2
  double l = 0, ei = 0, lt = 0;
  double force_scale = 0;   // F -> f = F l^2 / EI
  double moment_scale = 0;  // tau -> t = tau l / EI
  double dtheta_per_q = 0;  // turning angle theta(l) - theta(0) per motor angle: r_m / (G l_t)
  std::array<Eigen::Vector2d, kMaxPcrArms> base_scaled{};

  // SUNDIALS objects, created once.
  SUNContext ctx = nullptr;
  void* cvode = nullptr;
  N_Vector y = nullptr, ydky = nullptr;
  SUNNonlinearSolver nls = nullptr;
  void* kinsol = nullptr;
  N_Vector u = nullptr, uscale = nullptr, fscale = nullptr;
  SUNMatrix jmat = nullptr;
  SUNLinearSolver ls = nullptr;
  char sundials_message[256] = {0};

  // The system being solved.
  bool inverse = false;
  std::array<double, kMaxPcrArms> dtheta{};        // forward: turning angles from the motor angles
  Eigen::Vector2d load = Eigen::Vector2d::Zero();  // dimensionless EE load (ext + friction)
  // Implicit friction (PcrRodLoads::dt > 0), dimensionless: f = -mag d / sqrt(|d|^2 + delta^2)
  // with d = EE - anchor; scaled by friction_factor during load continuation.
  bool implicit_friction = false;
  Eigen::Vector2d friction_anchor = Eigen::Vector2d::Zero();
  double friction_mag = 0, friction_delta = 0, friction_factor = 1;
  Eigen::Vector2d ee_fixed = Eigen::Vector2d::Zero();  // inverse: dimensionless target
  std::array<double, 2 * kMaxPcrArms> f{};             // forces for the CVODE right-hand side
  int passes = 0;
  bool integration_failed = false;

  // Last evaluation.
  bool cache_valid = false;
  Vec cache_u, cache_r;
  Mat cache_j;
  std::array<ArmState, kMaxPcrArms> cache_end{};

  // Last converged solution, forward layout.
  bool has_solution = false;
  Vec sol_u;
  Mat sol_j;
  std::array<double, kMaxPcrArms> sol_dtheta{};
  Eigen::Vector2d sol_load = Eigen::Vector2d::Zero();
  std::array<ArmState, kMaxPcrArms> sol_end{};

  Eigen::PartialPivLU<Mat> lu;

  Impl(const PcrModel& m, const PcrRodOptions& o) : model(m), opt(o) {}
  ~Impl() { release(); }

  void release() {
    if (kinsol) KINFree(&kinsol);
    if (ls) SUNLinSolFree(ls);
    if (jmat) SUNMatDestroy(jmat);
    if (cvode) CVodeFree(&cvode);
    if (nls) SUNNonlinSolFree(nls);
    for (N_Vector* v : {&y, &ydky, &u, &uscale, &fscale})
      if (*v) {
        N_VDestroy(*v);
        *v = nullptr;
      }
    if (ctx) SUNContext_Free(&ctx);
    kinsol = cvode = nullptr;
    ctx = nullptr;
    ls = nullptr;
    jmat = nullptr;
    nls = nullptr;
  }

  void init();
  bool integrate(const double* uu, ArmState* end);
  bool integrate_cvode(const double* uu, ArmState* end);
  void assemble(const double* uu, const ArmState* end, bool inverse_layout, const double* turning,
                Vec* r, Mat* j) const;
  bool evaluate(const double* uu);
  // The arm states depend on u only; the residual also on the problem data (motor angles,
  // loads, target), so it is reassembled on a cache hit.
  bool ensure(const double* uu) {
    if (cache_valid && std::memcmp(cache_u.data(), uu, sizeof(double) * nu) == 0) {
      assemble(uu, cache_end.data(), inverse, dtheta.data(), &cache_r, &cache_j);
      return true;
    }
    return evaluate(uu);
  }
  bool newton(Vec* guess, int* iterations, std::string* failure);
  // The EE must stay on the workspace side of O_0 -> O_1 (the branch of the CC model).
  bool on_workspace_side(const double* uu) const {
    if (inverse) return true;
    const Eigen::Vector2d a = base_scaled[0], d = base_scaled[1] - base_scaled[0];
    const Eigen::Vector2d r = Eigen::Vector2d(uu[4 * n], uu[4 * n + 1]) - a;
    return d.x() * r.y() - d.y() * r.x() > 0.0;
  }
  // Base angles into [-pi, pi] (shifting the cached arm states alike: a whole turn changes
  // nothing physically, but a warm start from far away may land on any multiple of 2 pi).
  void normalize_angles(Vec* uu) {
    for (int i = 0; i < n; ++i) {
      const double theta0 = (*uu)[4 * i];
      const double shift = std::remainder(theta0, 2.0 * M_PI) - theta0;
      if (shift == 0.0) continue;
      (*uu)[4 * i] += shift;
      cache_u[4 * i] += shift;
      cache_end[i][kTh] += shift;
    }
  }
  bool cc_guess_forward(const PcrArmVector& q, Vec* guess) const;
  bool cc_guess_inverse(const Eigen::Vector2d& target, Vec* guess) const;
  bool solve_with_restarts(const Vec* warm, const Vec* warm_predicted, bool warm_first,
                           const PcrArmVector* q, const Eigen::Vector2d* target, Vec* u_out,
                           int* iterations, std::string* failure);
  void store_solution(const Vec& uu);
  void fill_result(const Vec& uu, PcrRodResult* result) const;
  bool validate_loads(const PcrRodLoads& loads, std::string* message) const;
  Eigen::Vector2d friction(const PcrRodLoads& loads) const;  // explicit friction only
  void set_implicit_friction(const PcrRodLoads& loads);
  Eigen::Vector2d implicit_friction_at(const Eigen::Vector2d& ee) const;  // [N]

  static int cvode_rhs(realtype s, N_Vector y, N_Vector ydot, void* data);
  static int kinsol_func(N_Vector uu, N_Vector fval, void* data);
  static int kinsol_jac(N_Vector uu, N_Vector fu, SUNMatrix jac, void* data, N_Vector tmp1,
                        N_Vector tmp2);
};

int PcrRodModel::Impl::cvode_rhs(realtype, N_Vector y, N_Vector ydot, void* data) {
  const auto* m = static_cast<const Impl*>(data);
  const double* yy = N_VGetArrayPointer(y);
  double* dy = N_VGetArrayPointer(ydot);
  for (int i = 0; i < m->n; ++i)
    arm_rhs(yy + kArmStates * i, dy + kArmStates * i, m->f[2 * i], m->f[2 * i + 1]);
  return 0;
}

int PcrRodModel::Impl::kinsol_func(N_Vector uu, N_Vector fval, void* data) {
  auto* m = static_cast<Impl*>(data);
  if (!m->ensure(N_VGetArrayPointer(uu))) return 1;  // recoverable
  std::copy(m->cache_r.data(), m->cache_r.data() + m->nu, N_VGetArrayPointer(fval));
  return 0;
}

int PcrRodModel::Impl::kinsol_jac(N_Vector uu, N_Vector, SUNMatrix jac, void* data, N_Vector,
                                  N_Vector) {
  auto* m = static_cast<Impl*>(data);
  if (!m->ensure(N_VGetArrayPointer(uu))) return 1;
  // Both column-major with leading dimension nu.
  std::copy(m->cache_j.data(), m->cache_j.data() + m->nu * m->nu, SUNDenseMatrix_Data(jac));
  return 0;
}

void PcrRodModel::Impl::init() {
  const PcrParameters& p = model.params();
  n = model.num_arms();
  nu = 4 * n + 2;
  l = p.arm_length;
  ei = model.bending_stiffness();
  lt = p.tendon_offset;
  force_scale = l * l / ei;
  moment_scale = l / ei;
  dtheta_per_q = p.spindle_radius / (p.gear_ratio * p.tendon_offset);
  if (n < 2 || n > kMaxPcrArms) throw Error("pcr rod model: needs 2 to 4 arms");
  for (int i = 0; i < n; ++i) base_scaled[i] = model.base(i) / l;
  if (!(std::isfinite(ei) && ei > 0.0))
    throw Error("pcr rod model: bending stiffness EI must be positive");

  const PcrRodOptions& o = opt;
  auto positive = [](double v, const char* what) {
    if (!(std::isfinite(v) && v > 0.0))
      throw Error(std::string("pcr rod options: ") + what + " must be positive (got " +
                  std::to_string(v) + ")");
  };
  positive(o.rel_tol, "rel_tol");
  positive(o.abs_tol, "abs_tol");
  positive(o.residual_tol, "residual_tol");
  positive(o.friction_eps, "friction_eps");
  positive(static_cast<double>(o.max_ode_steps), "max_ode_steps");
  positive(o.fixed_steps, "fixed_steps");
  positive(o.max_newton_iterations, "max_newton_iterations");

  auto check = [&](bool ok, const char* what) {
    if (!ok) {
      release();
      throw Error(std::string("pcr rod model: SUNDIALS setup failed (") + what + ")");
    }
  };
  check(SUNContext_Create(nullptr, &ctx) == 0, "SUNContext_Create");
  y = N_VNew_Serial(kArmStates * n, ctx);
  ydky = N_VNew_Serial(kArmStates * n, ctx);
  check(y && ydky, "N_VNew_Serial");
  N_VConst(0.0, y);
  cvode = CVodeCreate(CV_ADAMS, ctx);
  check(cvode != nullptr, "CVodeCreate");
  check(CVodeInit(cvode, cvode_rhs, 0.0, y) == CV_SUCCESS, "CVodeInit");
  check(CVodeSetErrHandlerFn(cvode, silent_error_handler, sundials_message) == CV_SUCCESS,
        "CVodeSetErrHandlerFn");
  check(CVodeSetUserData(cvode, this) == CV_SUCCESS, "CVodeSetUserData");
  check(CVodeSStolerances(cvode, o.rel_tol, o.abs_tol) == CV_SUCCESS, "CVodeSStolerances");
  check(CVodeSetMaxNumSteps(cvode, o.max_ode_steps) == CV_SUCCESS, "CVodeSetMaxNumSteps");
  // Adams on a non-stiff problem: fixed-point iteration, no Jacobian of the ODE needed.
  nls = SUNNonlinSol_FixedPoint(y, 0, ctx);
  check(nls != nullptr, "SUNNonlinSol_FixedPoint");
  check(CVodeSetNonlinearSolver(cvode, nls) == CV_SUCCESS, "CVodeSetNonlinearSolver");

  u = N_VNew_Serial(nu, ctx);
  uscale = N_VNew_Serial(nu, ctx);
  fscale = N_VNew_Serial(nu, ctx);
  check(u && uscale && fscale, "N_VNew_Serial");
  N_VConst(0.0, u);
  N_VConst(1.0, uscale);
  N_VConst(1.0, fscale);
  kinsol = KINCreate(ctx);
  check(kinsol != nullptr, "KINCreate");
  check(KINInit(kinsol, kinsol_func, u) == KIN_SUCCESS, "KINInit");
  check(KINSetErrHandlerFn(kinsol, silent_error_handler, sundials_message) == KIN_SUCCESS,
        "KINSetErrHandlerFn");
  check(KINSetInfoHandlerFn(kinsol, silent_info_handler, nullptr) == KIN_SUCCESS,
        "KINSetInfoHandlerFn");
  check(KINSetUserData(kinsol, this) == KIN_SUCCESS, "KINSetUserData");
  jmat = SUNDenseMatrix(nu, nu, ctx);
  check(jmat != nullptr, "SUNDenseMatrix");
  ls = SUNLinSol_Dense(u, jmat, ctx);
  check(ls != nullptr, "SUNLinSol_Dense");
  check(KINSetLinearSolver(kinsol, ls, jmat) == KINLS_SUCCESS, "KINSetLinearSolver");
  check(KINSetJacFn(kinsol, kinsol_jac) == KINLS_SUCCESS, "KINSetJacFn");
  check(KINSetMaxSetupCalls(kinsol, 1) == KIN_SUCCESS, "KINSetMaxSetupCalls");  // exact Newton
  check(KINSetNumMaxIters(kinsol, o.max_newton_iterations) == KIN_SUCCESS, "KINSetNumMaxIters");
  check(KINSetFuncNormTol(kinsol, o.residual_tol) == KIN_SUCCESS, "KINSetFuncNormTol");
  check(KINSetScaledStepTol(kinsol, 1e-15) == KIN_SUCCESS, "KINSetScaledStepTol");

  cache_u.setZero(nu);
  cache_r.setZero(nu);
  cache_j.setZero(nu, nu);
  sol_u.setZero(nu);
  sol_j.setZero(nu, nu);
}

bool PcrRodModel::Impl::integrate_cvode(const double* uu, ArmState* end) {
  double* yy = N_VGetArrayPointer(y);
  for (int i = 0; i < n; ++i) {
    arm_initial(uu[4 * i], uu[4 * i + 3], yy + kArmStates * i);
    f[2 * i] = uu[4 * i + 1];
    f[2 * i + 1] = uu[4 * i + 2];
  }
  if (CVodeReInit(cvode, 0.0, y) != CV_SUCCESS) return false;
  if (CVodeSetStopTime(cvode, 1.0) != CV_SUCCESS) return false;
  realtype t = 0.0;
  const int flag = CVode(cvode, 1.0, y, &t, CV_NORMAL);
  if (flag < 0 || std::abs(t - 1.0) > 1e-14) return false;
  for (int i = 0; i < n; ++i)
    std::copy(yy + kArmStates * i, yy + kArmStates * (i + 1), end[i].data());
  return true;
}

bool PcrRodModel::Impl::integrate(const double* uu, ArmState* end) {
  ++passes;
  if (!all_finite(uu, nu)) return false;
  bool ok = true;
  if (opt.integrator == PcrRodOptions::Integrator::Cvode) {
    ok = integrate_cvode(uu, end);
  } else {
    const int steps = opt.fixed_steps;
    const double h = 1.0 / steps;
    for (int i = 0; i < n; ++i) {
      double* yy = end[i].data();
      arm_initial(uu[4 * i], uu[4 * i + 3], yy);
      for (int k = 0; k < steps; ++k) rk4_step(yy, h, uu[4 * i + 1], uu[4 * i + 2]);
    }
  }
  for (int i = 0; ok && i < n; ++i) ok = all_finite(end[i].data(), kArmStates);
  if (!ok) integration_failed = true;
  return ok;
}

void PcrRodModel::Impl::assemble(const double* uu, const ArmState* end, bool inverse_layout,
                                 const double* turning, Vec* r_out, Mat* j_out) const {
  Vec& r = *r_out;
  Mat& j = *j_out;
  r.setZero(nu);
  j.setZero(nu, nu);
  const int e = 4 * n;  // first row / column after the arm blocks
  const double ex = inverse_layout ? ee_fixed.x() : uu[e];
  const double ey = inverse_layout ? ee_fixed.y() : uu[e + 1];
  for (int i = 0; i < n; ++i) {
    const double* s = end[i].data();
    const int b = 4 * i;
    const double target = inverse_layout ? uu[e + i] : turning[i];
    r[b] = s[kTh] - uu[b] - target;
    r[b + 1] = s[kMu] - uu[b + 3];
    r[b + 2] = base_scaled[i].x() + s[kX] - ex;
    r[b + 3] = base_scaled[i].y() + s[kY] - ey;
    for (int c = 0; c < 4; ++c) {
      j(b, b + c) = s[kSth + c];
      j(b + 1, b + c) = s[kSmu + c];
      j(b + 2, b + c) = s[kSx + c];
      j(b + 3, b + c) = s[kSy + c];
    }
    j(b, b) -= 1.0;
    j(b + 1, b + 3) -= 1.0;
    if (inverse_layout) {
      j(b, e + i) = -1.0;
    } else {
      j(b + 2, e) = -1.0;
      j(b + 3, e + 1) = -1.0;
    }
    r[e] += uu[b + 1];
    r[e + 1] += uu[b + 2];
    j(e, b + 1) = 1.0;
    j(e + 1, b + 2) = 1.0;
  }
  r[e] -= load.x();
  r[e + 1] -= load.y();
  if (implicit_friction) {
    const Eigen::Vector2d d = Eigen::Vector2d(ex, ey) - friction_anchor;
    const double rho = std::sqrt(d.squaredNorm() + friction_delta * friction_delta);
    const double mag = friction_mag * friction_factor;
    r[e] += mag * d.x() / rho;  // r = sum F_i - load - f(EE), f = -mag d / rho
    r[e + 1] += mag * d.y() / rho;
    if (!inverse_layout) {
      const Eigen::Matrix2d dfd =
          mag * (Eigen::Matrix2d::Identity() / rho - d * d.transpose() / (rho * rho * rho));
      j(e, e) += dfd(0, 0);
      j(e, e + 1) += dfd(0, 1);
      j(e + 1, e) += dfd(1, 0);
      j(e + 1, e + 1) += dfd(1, 1);
    }
  }
}

bool PcrRodModel::Impl::evaluate(const double* uu) {
  cache_valid = false;
  if (!integrate(uu, cache_end.data())) return false;
  std::copy(uu, uu + nu, cache_u.data());
  assemble(uu, cache_end.data(), inverse, dtheta.data(), &cache_r, &cache_j);
  cache_valid = true;
  return true;
}

bool PcrRodModel::Impl::newton(Vec* guess, int* iterations, std::string* failure) {
  std::copy(guess->data(), guess->data() + nu, N_VGetArrayPointer(u));
  sundials_message[0] = '\0';
  const int flag = KINSol(kinsol, u, KIN_LINESEARCH, uscale, fscale);
  long nni = 0;
  KINGetNumNonlinSolvIters(kinsol, &nni);
  *iterations += static_cast<int>(nni);
  const double* uu = N_VGetArrayPointer(u);
  std::copy(uu, uu + nu, guess->data());
  if (flag >= 0 && ensure(uu) && cache_r.lpNorm<Eigen::Infinity>() <= opt.residual_tol) {
    if (on_workspace_side(uu)) {
      normalize_angles(guess);
      return true;
    }
    if (failure) *failure = "Newton converged to the mirror branch (EE behind the bases)";
    return false;
  }
  if (failure) {
    char* name = KINGetReturnFlagName(flag);
    const double norm = cache_valid ? cache_r.lpNorm<Eigen::Infinity>() : NAN;
    *failure = std::string("KINSOL ") + (name ? name : "?") +
               format(" after %.0f iterations, residual %.3g", static_cast<double>(nni), norm);
    if (sundials_message[0]) *failure += std::string(" (") + sundials_message + ")";
    std::free(name);
  }
  return false;
}

bool PcrRodModel::Impl::cc_guess_forward(const PcrArmVector& q, Vec* guess) const {
  PcrArmVector kappa(n);
  for (int i = 0; i < n; ++i) kappa[i] = model.curvature(q[i]);
  Eigen::Vector2d ee;
  if (model.forward(kappa, &ee) != PcrFkStatus::Ok) return false;
  guess->setZero(nu);
  for (int i = 0; i < n; ++i) {
    (*guess)[4 * i] = model.base_angle(i, kappa[i], ee);
    (*guess)[4 * i + 3] = kappa[i] * l;
  }
  (*guess)[4 * n] = ee.x() / l;
  (*guess)[4 * n + 1] = ee.y() / l;
  return true;
}

bool PcrRodModel::Impl::cc_guess_inverse(const Eigen::Vector2d& target, Vec* guess) const {
  const PcrArmVector signs = model.default_bend_signs();
  guess->setZero(nu);
  for (int i = 0; i < n; ++i) {
    double sign = signs[i];
    if (has_solution && std::abs(sol_dtheta[i]) > 1e-9) sign = sol_dtheta[i] > 0 ? 1.0 : -1.0;
    const double kappa = sign * model.curvature_for_distance((target - model.base(i)).norm());
    if (!std::isfinite(kappa)) return false;
    (*guess)[4 * i] = model.base_angle(i, kappa, target);
    (*guess)[4 * i + 3] = kappa * l;
    (*guess)[4 * n + i] = kappa * l;
  }
  return true;
}

// Tries, in order: the predicted warm start, the plain warm start, the CC guess (the CC guess
// first when !warm_first), then load continuation from the CC guess.
bool PcrRodModel::Impl::solve_with_restarts(const Vec* warm, const Vec* warm_predicted,
                                            bool warm_first, const PcrArmVector* q,
                                            const Eigen::Vector2d* target, Vec* u_out,
                                            int* iterations, std::string* failure) {
  Vec guess;
  auto attempt = [&]() {
    if (!newton(&guess, iterations, failure)) return false;
    *u_out = guess;
    return true;
  };
  auto cold = [&](Vec* g) { return q ? cc_guess_forward(*q, g) : cc_guess_inverse(*target, g); };
  if (warm_first) {
    for (const Vec* w : {warm_predicted, warm}) {
      if (!w) continue;
      guess = *w;
      if (attempt()) return true;
    }
  }
  const bool have_cold = cold(&guess);
  if (have_cold && attempt()) return true;
  if (!warm_first) {
    for (const Vec* w : {warm_predicted, warm}) {
      if (!w) continue;
      guess = *w;
      if (attempt()) return true;
    }
  }
  if (!have_cold) {
    if (failure && failure->empty())
      *failure = q ? "the CC forward kinematics has no solution for these motor angles (no "
                     "initial guess)"
                   : "the target is out of reach of the CC model (no initial guess)";
    return false;
  }
  // Load continuation from the CC guess (the solution at zero load): adaptive steps, tangent
  // predictor du = J^-1 (d load on the force rows).
  const Eigen::Vector2d full_load = load;
  if ((full_load.norm() == 0.0 && !implicit_friction) || !cold(&guess)) return false;
  Vec current = guess, trial, rhs = Vec::Zero(nu);
  double a = 0.0, step = 0.25;
  // A continuation step that needs many iterations is too long: shorten it instead.
  KINSetNumMaxIters(kinsol, std::min(opt.max_newton_iterations, kContinuationIterations));
  bool have_tangent = false;
  Mat tangent_j;
  for (int tries = 0; tries < 64 && a < 1.0; ++tries) {
    const double next = std::min(1.0, a + step);
    trial = current;
    if (have_tangent) {
      rhs.tail<2>() = full_load * (next - a);
      lu.compute(tangent_j);
      trial += lu.solve(rhs);
    }
    load = full_load * next;
    friction_factor = next;
    if (newton(&trial, iterations, failure)) {
      current = trial;
      a = next;
      tangent_j = cache_j;  // at the converged point
      have_tangent = true;
      step = std::min(0.5, 1.5 * step);
    } else {
      step *= 0.5;
      if (step < 1.0 / 256) break;
    }
  }
  load = full_load;
  friction_factor = 1.0;
  KINSetNumMaxIters(kinsol, opt.max_newton_iterations);
  if (a < 1.0) return false;
  *u_out = current;
  return true;
}

void PcrRodModel::Impl::store_solution(const Vec& uu) {
  // uu is the converged point of the current mode and cache_end holds its arm states.
  sol_u = uu;
  for (int i = 0; i < n; ++i) sol_dtheta[i] = inverse ? uu[4 * n + i] : dtheta[i];
  if (inverse) {
    sol_u[4 * n] = ee_fixed.x();
    sol_u[4 * n + 1] = ee_fixed.y();
  }
  sol_load = load;
  sol_end = cache_end;
  // Forward-layout Jacobian at the solution (for the predictor, ee_jacobian, ee_compliance).
  Vec r;
  assemble(sol_u.data(), sol_end.data(), false, sol_dtheta.data(), &r, &sol_j);
  has_solution = true;
}

void PcrRodModel::Impl::fill_result(const Vec& uu, PcrRodResult* res) const {
  res->num_arms = n;
  res->ee =
      inverse ? Eigen::Vector2d(ee_fixed * l) : Eigen::Vector2d(uu[4 * n] * l, uu[4 * n + 1] * l);
  for (int i = 0; i < n; ++i) {
    PcrRodArmState& a = res->arms[i];
    const double turning = inverse ? uu[4 * n + i] : dtheta[i];
    a.motor_angle = turning / dtheta_per_q;
    a.base_angle = uu[4 * i];
    a.tip_angle = cache_end[i][kTh];
    a.tendon_moment = uu[4 * i + 3] / moment_scale;
    a.tendon_tension = a.tendon_moment / lt;
    a.tip_force = Eigen::Vector2d(uu[4 * i + 1], uu[4 * i + 2]) / force_scale;
  }
  res->residual_norm = cache_valid ? cache_r.lpNorm<Eigen::Infinity>() : NAN;
}

bool PcrRodModel::Impl::validate_loads(const PcrRodLoads& loads, std::string* message) const {
  if (!loads.ee_force.allFinite()) return *message = "loads.ee_force is not finite", false;
  if (!loads.ee_velocity.allFinite()) return *message = "loads.ee_velocity is not finite", false;
  if (!(std::isfinite(loads.dt) && loads.dt >= 0.0))
    return *message = format("loads.dt must be >= 0 s (got %g)", loads.dt), false;
  if (!loads.previous_ee.allFinite()) return *message = "loads.previous_ee is not finite", false;
  if (!(std::isfinite(loads.friction_force) && loads.friction_force >= 0.0))
    return *message = format("loads.friction_force must be >= 0 N (got %g)", loads.friction_force),
           false;
  return true;
}

void PcrRodModel::Impl::set_implicit_friction(const PcrRodLoads& loads) {
  implicit_friction = loads.dt > 0.0 && loads.friction_force > 0.0;
  friction_factor = 1.0;
  if (!implicit_friction) return;
  friction_anchor = loads.previous_ee / l;
  friction_delta = opt.friction_eps * loads.dt / l;
  friction_mag = loads.friction_force * force_scale;
}

Eigen::Vector2d PcrRodModel::Impl::implicit_friction_at(const Eigen::Vector2d& ee) const {
  if (!implicit_friction) return Eigen::Vector2d::Zero();
  const Eigen::Vector2d d = ee / l - friction_anchor;
  return -(friction_mag / force_scale) * d /
         std::sqrt(d.squaredNorm() + friction_delta * friction_delta);
}

Eigen::Vector2d PcrRodModel::Impl::friction(const PcrRodLoads& loads) const {
  if (loads.friction_force == 0.0 || loads.dt > 0.0) return Eigen::Vector2d::Zero();
  const double eps = opt.friction_eps;
  return -loads.friction_force * loads.ee_velocity /
         std::sqrt(loads.ee_velocity.squaredNorm() + eps * eps);
}

PcrRodModel::PcrRodModel(const PcrModel& model, PcrRodOptions options)
    : impl_(std::make_unique<Impl>(model, options)) {
  impl_->init();
}

PcrRodModel::~PcrRodModel() = default;
PcrRodModel::PcrRodModel(PcrRodModel&&) noexcept = default;
PcrRodModel& PcrRodModel::operator=(PcrRodModel&&) noexcept = default;

const PcrModel& PcrRodModel::cc_model() const {
  return impl_->model;
}
const PcrRodOptions& PcrRodModel::options() const {
  return impl_->opt;
}
int PcrRodModel::num_arms() const {
  return impl_->n;
}
bool PcrRodModel::has_solution() const {
  return impl_->has_solution;
}
void PcrRodModel::reset() {
  impl_->has_solution = false;
}

namespace {
double elapsed_us(std::chrono::steady_clock::time_point start) {
  return std::chrono::duration<double, std::micro>(std::chrono::steady_clock::now() - start)
      .count();
}
}  // namespace

PcrRodResult PcrRodModel::solve(const PcrArmVector& motor_angles, const PcrRodLoads& loads) {
  const auto start = std::chrono::steady_clock::now();
  Impl& m = *impl_;
  PcrRodResult res;
  res.num_arms = m.n;
  auto invalid = [&](std::string message) {
    res.status = PcrRodStatus::InvalidInput;
    res.message = std::move(message);
    res.time_us = elapsed_us(start);
    return res;
  };
  if (motor_angles.size() != m.n)
    return invalid(format("expected %.0f motor angles, got %.0f", m.n,
                          static_cast<double>(motor_angles.size())));
  const double q_max = m.model.max_motor_angle();
  for (int i = 0; i < m.n; ++i) {
    if (!std::isfinite(motor_angles[i]))
      return invalid(format("motor angle %.0f is not finite", i));
    if (std::abs(motor_angles[i]) > q_max * (1.0 + 1e-12))
      return invalid(format("motor angle %.0f = %.6g rad is beyond the limit +-%.6g rad", i,
                            motor_angles[i], q_max));
  }
  std::string message;
  if (!m.validate_loads(loads, &message)) return invalid(std::move(message));

  m.inverse = false;
  for (int i = 0; i < m.n; ++i) m.dtheta[i] = motor_angles[i] * m.dtheta_per_q;
  res.friction = m.friction(loads);
  m.load = (loads.ee_force + res.friction) * m.force_scale;
  m.set_implicit_friction(loads);
  m.passes = 0;
  m.integration_failed = false;

  Vec predicted;
  const bool warm = m.has_solution;
  if (!warm && !m.cc_guess_forward(motor_angles, &predicted))
    return invalid(
        "the CC forward kinematics has no solution for these motor angles (the "
        "chord circles do not meet): no initial guess");
  if (warm) {
    // Tangent predictor: du = J^-1 (d dtheta on the tendon rows, d load on the force rows).
    Vec rhs = Vec::Zero(m.nu);
    for (int i = 0; i < m.n; ++i) rhs[4 * i] = m.dtheta[i] - m.sol_dtheta[i];
    rhs.tail<2>() = m.load - m.sol_load;
    predicted = m.sol_u;
    if (rhs.lpNorm<Eigen::Infinity>() > 0.0) {
      m.lu.compute(m.sol_j);
      predicted += m.lu.solve(rhs);
    }
  }
  Vec solution;
  int iterations = 0;
  std::string failure;
  // A warm start far from the last solution may lead Newton to another equilibrium (the
  // rods have several): then the CC guess goes first.
  bool warm_first = warm && (predicted - m.sol_u).tail<2>().norm() <= kWarmStartReach;
  for (int i = 0; warm_first && i < m.n; ++i)
    warm_first = std::abs(predicted[4 * i] - m.sol_u[4 * i]) <= kWarmStartAngle;
  const bool ok =
      m.solve_with_restarts(warm ? &m.sol_u : nullptr, warm ? &predicted : nullptr, warm_first,
                            &motor_angles, nullptr, &solution, &iterations, &failure);
  res.newton_iterations = iterations;
  res.integrations = m.passes;
  if (ok) {
    m.store_solution(solution);
    m.fill_result(solution, &res);
    if (m.implicit_friction) res.friction = m.implicit_friction_at(res.ee);
    res.status = PcrRodStatus::Success;
  } else {
    if (m.cache_valid) m.fill_result(m.cache_u, &res);
    res.status = (m.integration_failed && !m.cache_valid) ? PcrRodStatus::IntegrationFailed
                                                          : PcrRodStatus::NotConverged;
    res.message = failure.empty() ? "Newton did not converge" : failure;
  }
  res.time_us = elapsed_us(start);
  return res;
}

PcrRodResult PcrRodModel::solve_inverse(const Eigen::Vector2d& target, const PcrRodLoads& loads,
                                        PcrArmVector* motor_angles) {
  const auto start = std::chrono::steady_clock::now();
  Impl& m = *impl_;
  PcrRodResult res;
  res.num_arms = m.n;
  auto invalid = [&](std::string message) {
    res.status = PcrRodStatus::InvalidInput;
    res.message = std::move(message);
    res.time_us = elapsed_us(start);
    return res;
  };
  if (m.n != 2)
    return invalid(
        format("solve_inverse needs exactly 2 arms (the robot has %.0f: the "
               "actuation is redundant)",
               m.n));
  if (!target.allFinite()) return invalid("target is not finite");
  std::string message;
  if (!m.validate_loads(loads, &message)) return invalid(std::move(message));
  int failing_arm = -1;
  const PcrReach reach = m.model.reach_all(target, &failing_arm);
  if (reach != PcrReach::Ok)
    return invalid(std::string("target (") + format("%.6g, %.6g", target.x(), target.y()) +
                   ") is out of reach of arm " + std::to_string(failing_arm) + ": " +
                   to_string(reach));

  m.inverse = true;
  m.ee_fixed = target / m.l;
  res.friction = m.friction(loads);
  m.load = (loads.ee_force + res.friction) * m.force_scale;
  m.set_implicit_friction(loads);
  m.passes = 0;
  m.integration_failed = false;

  Vec warm;
  if (m.has_solution) {
    warm = m.sol_u;
    for (int i = 0; i < m.n; ++i) warm[4 * m.n + i] = m.sol_dtheta[i];
  }
  Vec solution;
  int iterations = 0;
  std::string failure;
  const bool warm_first =
      m.has_solution && (m.ee_fixed - m.sol_u.tail<2>()).norm() <= kInverseWarmStartReach;
  const bool ok = m.solve_with_restarts(m.has_solution ? &warm : nullptr, nullptr, warm_first,
                                        nullptr, &target, &solution, &iterations, &failure);
  res.newton_iterations = iterations;
  res.integrations = m.passes;
  if (ok) {
    m.fill_result(solution, &res);
    if (m.implicit_friction) res.friction = m.implicit_friction_at(res.ee);
    const double q_max = m.model.max_motor_angle();
    for (int i = 0; i < m.n; ++i) {
      if (std::abs(res.arms[i].motor_angle) > q_max) {
        res.status = PcrRodStatus::InvalidInput;
        res.message = format("the target needs motor angle %.0f = %.6g rad, beyond +-%.6g rad", i,
                             res.arms[i].motor_angle, q_max);
        m.inverse = false;
        res.time_us = elapsed_us(start);
        return res;
      }
    }
    m.store_solution(solution);
    res.status = PcrRodStatus::Success;
    if (motor_angles) {
      motor_angles->resize(m.n);
      for (int i = 0; i < m.n; ++i) (*motor_angles)[i] = res.arms[i].motor_angle;
    }
  } else {
    if (m.cache_valid) m.fill_result(m.cache_u, &res);
    res.status = (m.integration_failed && !m.cache_valid) ? PcrRodStatus::IntegrationFailed
                                                          : PcrRodStatus::NotConverged;
    res.message = failure.empty() ? "Newton did not converge" : failure;
  }
  m.inverse = false;
  res.time_us = elapsed_us(start);
  return res;
}

std::vector<Eigen::Vector2d> PcrRodModel::arm_shape(int arm, int samples) const {
  const Impl& m = *impl_;
  std::vector<Eigen::Vector2d> points;
  if (!m.has_solution || arm < 0 || arm >= m.n || samples < 2) return points;
  points.resize(samples);
  const Eigen::Vector2d base = m.model.base(arm);
  points[0] = base;
  const double* su = m.sol_u.data();
  if (m.opt.integrator == PcrRodOptions::Integrator::Cvode) {
    // The same integration as the solve (one-step mode with the same tout gives the same
    // steps, so the last point is the solved tip), sampled by CVODE's interpolant.
    Impl& w = *impl_;
    double* yy = N_VGetArrayPointer(w.y);
    for (int i = 0; i < m.n; ++i) {
      arm_initial(su[4 * i], su[4 * i + 3], yy + kArmStates * i);
      w.f[2 * i] = su[4 * i + 1];
      w.f[2 * i + 1] = su[4 * i + 2];
    }
    if (CVodeReInit(w.cvode, 0.0, w.y) != CV_SUCCESS || CVodeSetStopTime(w.cvode, 1.0) != 0)
      return {};
    realtype t = 0.0;
    int k = 1;
    while (k < samples) {
      if (CVode(w.cvode, 1.0, w.y, &t, CV_ONE_STEP) < 0) return {};
      for (; k < samples; ++k) {
        const double s = k == samples - 1 ? 1.0 : static_cast<double>(k) / (samples - 1);
        if (s > t) break;
        const double* src = yy;
        if (s < t) {
          if (CVodeGetDky(w.cvode, s, 0, w.ydky) != CV_SUCCESS) return {};
          src = N_VGetArrayPointer(w.ydky);
        }
        src += kArmStates * arm;
        points[k] = base + m.l * Eigen::Vector2d(src[kX], src[kY]);
      }
    }
  } else {
    // RK4 nodes, cubic Hermite in between (slopes cos, sin theta): the nodes are the solve's.
    const int steps = m.opt.fixed_steps;
    const double h = 1.0 / steps;
    ArmState y0, y1;
    arm_initial(su[4 * arm], su[4 * arm + 3], y0.data());
    const double fx = su[4 * arm + 1], fy = su[4 * arm + 2];
    int k = 1;
    for (int step = 0; step < steps && k < samples; ++step) {
      y1 = y0;
      rk4_step(y1.data(), h, fx, fy);
      const double s0 = step * h, s1 = step == steps - 1 ? 1.0 : (step + 1) * h;
      for (; k < samples; ++k) {
        const double s = k == samples - 1 ? 1.0 : static_cast<double>(k) / (samples - 1);
        if (s > s1) break;
        const double tau = (s - s0) / h;
        const double h00 = (1 + 2 * tau) * (1 - tau) * (1 - tau), h10 = tau * (1 - tau) * (1 - tau);
        const double h01 = tau * tau * (3 - 2 * tau), h11 = tau * tau * (tau - 1);
        const Eigen::Vector2d p0(y0[kX], y0[kY]), p1(y1[kX], y1[kY]);
        const Eigen::Vector2d d0(std::cos(y0[kTh]), std::sin(y0[kTh]));
        const Eigen::Vector2d d1(std::cos(y1[kTh]), std::sin(y1[kTh]));
        const Eigen::Vector2d p = h00 * p0 + h10 * h * d0 + h01 * p1 + h11 * h * d1;
        points[k] = base + m.l * (k == samples - 1 ? p1 : p);
      }
      y0 = y1;
    }
  }
  return points;
}

bool PcrRodModel::ee_jacobian(PcrEeJacobian* jacobian) const {
  Impl& m = *impl_;
  if (!m.has_solution || !jacobian) return false;
  m.lu.compute(m.sol_j);
  if (!(m.lu.rcond() > 1e-14)) return false;
  jacobian->resize(2, m.n);
  for (int i = 0; i < m.n; ++i) {
    Vec rhs = Vec::Zero(m.nu);
    rhs[4 * i] = 1.0;  // d r / d dtheta_i = -1 on the tendon row
    const Vec du = m.lu.solve(rhs);
    jacobian->col(i) = du.tail<2>() * (m.l * m.dtheta_per_q);
  }
  return jacobian->allFinite();
}

bool PcrRodModel::ee_compliance(Eigen::Matrix2d* compliance) const {
  Impl& m = *impl_;
  if (!m.has_solution || !compliance) return false;
  m.lu.compute(m.sol_j);
  if (!(m.lu.rcond() > 1e-14)) return false;
  for (int k = 0; k < 2; ++k) {
    Vec rhs = Vec::Zero(m.nu);
    rhs[4 * m.n + k] = 1.0;  // d r / d load = -1 on the force rows
    const Vec du = m.lu.solve(rhs);
    compliance->col(k) = du.tail<2>() * (m.l * m.force_scale);
  }
  return compliance->allFinite();
}

}  // namespace trajcal
