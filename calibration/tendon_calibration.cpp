// Tendon calibration of the parallel continuum robot (see tendon_calibration.hpp).
#include "calibration/tendon_calibration.hpp"

#include <ceres/ceres.h>

#include <Eigen/SVD>
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <limits>
#include <memory>
#include <numeric>
#include <random>
#include <sstream>

#include "calibration/identifiability.hpp"
#include "problems/error.hpp"
#include "problems/text_files.hpp"

namespace trajcal {
namespace {

using Clock = std::chrono::steady_clock;
constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
// Residual of a sample the model has no solution for (CC: the chord circles do not meet) [m]:
// large enough to push the fit away, finite so the solver carries on.
constexpr double kFailureResidual = 0.05;

double seconds_since(Clock::time_point start) {
  return std::chrono::duration<double>(Clock::now() - start).count();
}

std::string fmt(const char* format, double a, double b = 0.0, double c = 0.0) {
  char buf[256];
  std::snprintf(buf, sizeof buf, format, a, b, c);
  return buf;
}

double dead_zone(double x, double half_width) {
  return x > half_width ? x - half_width : (x < -half_width ? x + half_width : 0.0);
}

// --- parameter layout ---------------------------------------------------------------------------
// Full vector: base[i].x, base[i].y (2n) | arm_length | ratio[i] (n) | zero_offset[i] (n) |
// deadband (1 or n) | friction (rod only). The order is the identifiability priority.
struct Layout {
  int n = 0;
  int num_deadband = 1;
  bool has_friction = false;
  int arm_length = 0, ratio = 0, offset = 0, deadband = 0, friction = -1, size = 0;
  std::vector<std::string> names, units;
  std::vector<double> lower, upper;  // bounds (+-inf: none)

  Layout(const PcrParameters& robot, bool per_arm_deadband, bool rod) {
    n = robot.num_arms();
    num_deadband = per_arm_deadband ? n : 1;
    has_friction = rod;
    const double inf = std::numeric_limits<double>::infinity();
    auto add = [&](const std::string& name, const char* unit, double lo, double hi) {
      names.push_back(name);
      units.push_back(unit);
      lower.push_back(lo);
      upper.push_back(hi);
    };
    for (int i = 0; i < n; ++i) {
      add("base[" + std::to_string(i) + "].x", "m", -inf, inf);
      add("base[" + std::to_string(i) + "].y", "m", -inf, inf);
    }
    arm_length = static_cast<int>(names.size());
    add("arm_length", "m", 0.5 * robot.arm_length, 1.5 * robot.arm_length);
    ratio = static_cast<int>(names.size());
    for (int i = 0; i < n; ++i) add("ratio[" + std::to_string(i) + "]", "1", 0.5, 2.0);
    offset = static_cast<int>(names.size());
    for (int i = 0; i < n; ++i) add("zero_offset[" + std::to_string(i) + "]", "rad", -inf, inf);
    deadband = static_cast<int>(names.size());
    if (num_deadband == 1)
      add("deadband", "m", 0.0, 0.02);
    else
      for (int i = 0; i < n; ++i) add("deadband[" + std::to_string(i) + "]", "m", 0.0, 0.02);
    if (rod) {
      friction = static_cast<int>(names.size());
      add("friction", "N", 0.0, 2.0);
    }
    size = static_cast<int>(names.size());
  }

  Eigen::VectorXd pack(const PcrParameters& robot, const TendonParameters& t) const {
    Eigen::VectorXd v(size);
    for (int i = 0; i < n; ++i) v.segment<2>(2 * i) = robot.bases[i];
    v[arm_length] = robot.arm_length;
    for (int i = 0; i < n; ++i) {
      v[ratio + i] = t.ratio[i];
      v[offset + i] = t.zero_offset[i];
    }
    // A shared band starts at the mean of the given widths.
    if (num_deadband == 1)
      v[deadband] = t.deadband.mean();
    else
      for (int i = 0; i < n; ++i) v[deadband + i] = t.deadband[i];
    if (has_friction) v[friction] = t.friction;
    return v;
  }

  void unpack(const Eigen::VectorXd& v, const PcrParameters& nominal, PcrParameters* robot,
              TendonParameters* t) const {
    *robot = nominal;
    for (int i = 0; i < n; ++i) robot->bases[i] = v.segment<2>(2 * i);
    robot->arm_length = v[arm_length];
    *t = TendonParameters::nominal(n);
    for (int i = 0; i < n; ++i) {
      t->ratio[i] = v[ratio + i];
      t->zero_offset[i] = v[offset + i];
      t->deadband[i] = v[deadband + (num_deadband == 1 ? 0 : i)];
    }
    t->friction = has_friction ? v[friction] : 0.0;
  }

  // Finite-difference step of parameter j (its unit's scale).
  double step(int j) const {
    if (j < arm_length + 1) return 1e-6;           // m
    if (j < offset) return 1e-6;                   // ratio
    if (j < deadband) return 1e-4;                 // rad
    if (j < deadband + num_deadband) return 1e-7;  // m
    return 1e-5;                                   // N
  }
};

// Whether `name` is selected by the user's `pattern` (exact, or a prefix ending before "[" or
// ".": "base" -> every base coordinate, "base[0]" -> base[0].x and base[0].y).
bool name_matches(const std::string& name, const std::string& pattern) {
  if (name == pattern) return true;
  if (name.size() <= pattern.size() || name.compare(0, pattern.size(), pattern) != 0) return false;
  const char next = name[pattern.size()];
  return next == '[' || next == '.';
}

// --- model evaluation ---------------------------------------------------------------------------

// Predicted EE of every sample; false entries in *ok where the model has no solution.
// Throws trajcal::Error when the parameters do not make a valid robot.
void predict_all(PcrEeModel kind, const PcrParameters& robot, const TendonParameters& tendons,
                 const std::vector<PcrAlignedSample>& samples, const PcrRodOptions& rod_options,
                 std::vector<Eigen::Vector2d>* ee, std::vector<char>* ok) {
  const PcrModel model(robot);
  const int n = model.num_arms();
  ee->assign(samples.size(), Eigen::Vector2d::Constant(kNaN));
  ok->assign(samples.size(), 0);
  std::unique_ptr<PcrRodModel> rod;
  if (kind == PcrEeModel::Rod) rod = std::make_unique<PcrRodModel>(model, rod_options);
  const double q_max = model.max_motor_angle();
  const double effective_per_curvature =
      robot.gear_ratio * robot.arm_length * robot.tendon_offset / robot.spindle_radius;
  for (size_t k = 0; k < samples.size(); ++k) {
    const PcrAlignedSample& s = samples[k];
    if (s.q.size() != n) continue;
    PcrArmVector kappa_dot(n);
    const bool with_rate = kind == PcrEeModel::Rod && tendons.friction > 0 && s.qdot.size() == n;
    const PcrArmVector kappa =
        tendon_curvatures(robot, tendons, s.q, with_rate ? &s.qdot : nullptr, &kappa_dot);
    Eigen::Vector2d p;
    const PcrFkStatus status = model.forward(kappa, &p);
    if (kind == PcrEeModel::Cc) {
      if (status == PcrFkStatus::Ok) {
        (*ee)[k] = p;
        (*ok)[k] = 1;
      }
      continue;
    }
    PcrArmVector q_eff(n);
    for (int i = 0; i < n; ++i)
      q_eff[i] = std::clamp(kappa[i] * effective_per_curvature, -q_max, q_max);
    PcrRodLoads loads;
    if (tendons.friction > 0) {
      loads.friction_force = tendons.friction;
      PcrEeJacobian J;
      if (with_rate && status == PcrFkStatus::Ok && model.ee_jacobian(kappa, &J))
        loads.ee_velocity = J * kappa_dot;
    }
    PcrRodResult r = rod->solve(q_eff, loads);
    if (!r.success()) {
      rod->reset();  // a failed warm start: retry from the CC guess
      r = rod->solve(q_eff, loads);
    }
    if (r.success()) {
      (*ee)[k] = r.ee;
      (*ok)[k] = 1;
    } else {
      rod->reset();
    }
  }
}

// The rod replay's time line: decimated motor samples merged with the aligned samples (at
// the robot time of their tracker reading); `reset` starts the friction history afresh (first
// step, after a gap in the motor log).
struct Timeline {
  std::vector<double> t;
  std::vector<PcrArmVector> q;
  std::vector<char> reset;
};

// steps_of[s][k]: the step of sample k of sets[s].
Timeline make_timeline(const PcrMotorLog& motors, double rate, const PcrAlignOptions& align,
                       const std::vector<const std::vector<PcrAlignedSample>*>& sets,
                       std::vector<std::vector<int>>* steps_of) {
  const std::vector<PcrMotorSample>& m = motors.samples;
  std::vector<int> segment(m.size(), 0);
  for (size_t j = 1; j < m.size(); ++j)
    segment[j] = segment[j - 1] + (m[j].t - m[j - 1].t > align.max_motor_gap ? 1 : 0);
  struct Entry {
    double t;
    const PcrArmVector* q;
    int segment, set, index;
  };
  std::vector<Entry> entries;
  const double period = 1.0 / rate;
  double kept = -std::numeric_limits<double>::infinity();
  for (size_t j = 0; j < m.size(); ++j) {
    const bool edge =
        j == 0 || j + 1 == m.size() || segment[j] != segment[j - 1] || segment[j + 1] != segment[j];
    if (edge || m[j].t - kept >= period * (1.0 - 1e-9)) {
      entries.push_back({m[j].t, &m[j].q, segment[j], -1, -1});
      kept = m[j].t;
    }
  }
  for (size_t s = 0; s < sets.size(); ++s)
    for (size_t k = 0; k < sets[s]->size(); ++k) {
      const PcrAlignedSample& a = (*sets[s])[k];
      const double t = a.t - align.tracker_delay;
      auto it = std::lower_bound(m.begin(), m.end(), t,
                                 [](const PcrMotorSample& ms, double v) { return ms.t < v; });
      const size_t j = std::min(static_cast<size_t>(it - m.begin()), m.size() - 1);
      entries.push_back({t, &a.q, segment[j], static_cast<int>(s), static_cast<int>(k)});
    }
  std::stable_sort(entries.begin(), entries.end(), [](const Entry& a, const Entry& b) {
    return a.t < b.t || (a.t == b.t && a.set < b.set);
  });
  Timeline line;
  steps_of->assign(sets.size(), {});
  for (size_t s = 0; s < sets.size(); ++s) (*steps_of)[s].assign(sets[s]->size(), -1);
  for (size_t e = 0; e < entries.size(); ++e) {
    line.t.push_back(entries[e].t);
    line.q.push_back(*entries[e].q);
    line.reset.push_back(e == 0 || entries[e].segment != entries[e - 1].segment);
    if (entries[e].set >= 0) (*steps_of)[entries[e].set][entries[e].index] = static_cast<int>(e);
  }
  return line;
}

// The quasi-static rod model stepped through the time line with implicit friction against
// the previous step's EE (as the simulator's plant does it); a failed step holds the last EE.
void replay_all(const PcrParameters& robot, const TendonParameters& tendons, const Timeline& line,
                const PcrRodOptions& rod_options, std::vector<Eigen::Vector2d>* ee,
                std::vector<char>* ok) {
  const PcrModel model(robot);
  PcrRodModel rod(model, rod_options);
  const int n = model.num_arms();
  const double q_max = model.max_motor_angle();
  const double effective_per_curvature =
      robot.gear_ratio * robot.arm_length * robot.tendon_offset / robot.spindle_radius;
  ee->assign(line.t.size(), Eigen::Vector2d::Constant(kNaN));
  ok->assign(line.t.size(), 0);
  Eigen::Vector2d previous = Eigen::Vector2d::Constant(kNaN);
  for (size_t s = 0; s < line.t.size(); ++s) {
    const bool fresh = line.reset[s] || !previous.allFinite();
    if (!fresh && line.t[s] - line.t[s - 1] < 1e-6) {  // same instant as the previous step
      (*ee)[s] = (*ee)[s - 1];
      (*ok)[s] = (*ok)[s - 1];
      continue;
    }
    const PcrArmVector kappa = tendon_curvatures(robot, tendons, line.q[s]);
    PcrArmVector q_eff(n);
    for (int i = 0; i < n; ++i)
      q_eff[i] = std::clamp(kappa[i] * effective_per_curvature, -q_max, q_max);
    PcrRodLoads loads;
    if (!fresh && tendons.friction > 0) {
      loads.friction_force = tendons.friction;
      loads.dt = line.t[s] - line.t[s - 1];
      loads.previous_ee = previous;
    }
    PcrRodResult r = rod.solve(q_eff, loads);
    if (!r.success()) {
      rod.reset();
      r = rod.solve(q_eff, loads);
    }
    if (r.success()) {
      previous = r.ee;
      (*ee)[s] = r.ee;
      (*ok)[s] = 1;
    } else {
      rod.reset();
      (*ee)[s] = previous;  // the plant's convention: hold the last state
    }
  }
}

// Residuals and finite-difference Jacobians of the fit samples over a parameter subset.
class Evaluator {
 public:
  // With a time line, the rod model is replayed and fit sample k is its step fit_steps[k].
  Evaluator(const Layout& layout, const PcrParameters& nominal, PcrEeModel kind,
            const PcrRodOptions& rod, const std::vector<PcrAlignedSample>& samples,
            const Timeline* timeline = nullptr, std::vector<int> fit_steps = {})
      : layout_(layout),
        nominal_(nominal),
        kind_(kind),
        rod_(rod),
        samples_(samples),
        timeline_(timeline),
        fit_steps_(std::move(fit_steps)) {}

  int num_samples() const { return static_cast<int>(samples_.size()); }
  long solves() const { return solves_; }

  // Residuals (2 per sample) at the full parameter vector; *failures counts samples without
  // a model solution (their residual is the failure residual). False when the parameters do
  // not make a valid robot.
  bool residuals(const Eigen::VectorXd& full, Eigen::VectorXd* r, int* failures = nullptr) {
    PcrParameters robot;
    TendonParameters t;
    layout_.unpack(full, nominal_, &robot, &t);
    try {
      if (timeline_) {
        replay_all(robot, t, *timeline_, rod_, &step_ee_, &step_ok_);
        ee_.resize(samples_.size());
        ok_.resize(samples_.size());
        for (size_t k = 0; k < samples_.size(); ++k) {
          ee_[k] = step_ee_[fit_steps_[k]];
          ok_[k] = step_ok_[fit_steps_[k]];
        }
        solves_ += static_cast<long>(timeline_->t.size());
      } else {
        predict_all(kind_, robot, t, samples_, rod_, &ee_, &ok_);
        solves_ += static_cast<long>(samples_.size());
      }
    } catch (const Error&) {
      return false;
    }
    r->resize(2 * samples_.size());
    int bad = 0;
    for (size_t k = 0; k < samples_.size(); ++k) {
      if (ok_[k]) {
        r->segment<2>(2 * k) = ee_[k] - samples_[k].ee;
      } else {
        r->segment<2>(2 * k).setConstant(kFailureResidual);
        ++bad;
      }
    }
    if (failures) *failures = bad;
    return true;
  }

  // d residuals / d full[columns]: central differences for the CC model (cheap), forward
  // differences from r0 = residuals(full) for the rod model.
  bool jacobian(const Eigen::VectorXd& full, const Eigen::VectorXd& r0,
                const std::vector<int>& columns, Eigen::MatrixXd* J) {
    J->resize(2 * samples_.size(), static_cast<Eigen::Index>(columns.size()));
    Eigen::VectorXd rp, rm;
    for (size_t c = 0; c < columns.size(); ++c) {
      const int j = columns[c];
      const double h = layout_.step(j);
      Eigen::VectorXd xp = full, xm = full;
      // Keep the evaluation points inside the bounds (a band width of 0 is a bound).
      double hp = h, hm = h;
      if (xp[j] + hp > layout_.upper[j]) hp = 0.0;
      if (xm[j] - hm < layout_.lower[j]) hm = 0.0;
      if (kind_ == PcrEeModel::Rod && hp > 0.0) hm = 0.0;
      xp[j] += hp;
      xm[j] -= hm;
      if (hp == 0.0 && hm == 0.0) return false;
      if (hp > 0.0 && !residuals(xp, &rp)) return false;
      if (hm > 0.0 && !residuals(xm, &rm)) return false;
      const Eigen::VectorXd& up = hp > 0.0 ? rp : r0;
      const Eigen::VectorXd& down = hm > 0.0 ? rm : r0;
      J->col(static_cast<Eigen::Index>(c)) = (up - down) / (hp + hm);
    }
    return true;
  }

 private:
  const Layout& layout_;
  const PcrParameters& nominal_;
  PcrEeModel kind_;
  PcrRodOptions rod_;
  const std::vector<PcrAlignedSample>& samples_;
  const Timeline* timeline_;
  std::vector<int> fit_steps_;
  std::vector<Eigen::Vector2d> ee_, step_ee_;
  std::vector<char> ok_, step_ok_;
  long solves_ = 0;
};

// Ceres sees one 2-D residual block per sample over one parameter block (the free
// parameters); all blocks are evaluated at the same point in turn, so the evaluator computes
// every sample (and the whole Jacobian) once per point and the blocks read from the cache.
class SharedEvaluation {
 public:
  SharedEvaluation(Evaluator* evaluator, Eigen::VectorXd full, std::vector<int> free)
      : evaluator_(evaluator), full_(std::move(full)), free_(std::move(free)) {}

  int num_free() const { return static_cast<int>(free_.size()); }
  const std::vector<int>& free() const { return free_; }

  Eigen::VectorXd full_at(const double* x) const {
    Eigen::VectorXd v = full_;
    for (size_t c = 0; c < free_.size(); ++c) v[free_[c]] = x[c];
    return v;
  }

  bool update(const double* x, bool need_jacobian) {
    const size_t bytes = sizeof(double) * free_.size();
    const bool same = have_point_ && std::memcmp(x, point_.data(), bytes) == 0;
    if (!same) {
      point_.assign(x, x + free_.size());
      have_point_ = false;
      have_jacobian_ = false;
      if (!evaluator_->residuals(full_at(x), &r_)) return false;
      have_point_ = true;
    }
    if (need_jacobian && !have_jacobian_) {
      if (!evaluator_->jacobian(full_at(x), r_, free_, &J_)) return false;
      have_jacobian_ = true;
      jacobian_point_ = point_;
      jacobian_r_ = r_;
      jacobian_J_ = J_;
    }
    return true;
  }
  // A point whose residuals and Jacobian are known already.
  void seed(const double* x, const Eigen::VectorXd& r, const Eigen::MatrixXd& J) {
    point_.assign(x, x + free_.size());
    r_ = r;
    J_ = J;
    have_point_ = have_jacobian_ = true;
    jacobian_point_ = point_;
    jacobian_r_ = r;
    jacobian_J_ = J;
  }
  // The residuals and Jacobian at x when the last Jacobian was evaluated there.
  bool cached_jacobian(const double* x, Eigen::VectorXd* r, Eigen::MatrixXd* J) const {
    if (jacobian_point_.size() != free_.size() ||
        std::memcmp(x, jacobian_point_.data(), sizeof(double) * free_.size()) != 0)
      return false;
    *r = jacobian_r_;
    *J = jacobian_J_;
    return true;
  }
  const Eigen::VectorXd& residuals() const { return r_; }
  const Eigen::MatrixXd& jacobian() const { return J_; }

 private:
  Evaluator* evaluator_;
  Eigen::VectorXd full_;
  std::vector<int> free_;
  std::vector<double> point_;
  bool have_point_ = false, have_jacobian_ = false;
  Eigen::VectorXd r_;
  Eigen::MatrixXd J_;
  std::vector<double> jacobian_point_;
  Eigen::VectorXd jacobian_r_;
  Eigen::MatrixXd jacobian_J_;
};

class SampleCost : public ceres::CostFunction {
 public:
  SampleCost(SharedEvaluation* shared, int sample) : shared_(shared), sample_(sample) {
    set_num_residuals(2);
    mutable_parameter_block_sizes()->push_back(shared->num_free());
  }
  bool Evaluate(double const* const* parameters, double* residuals,
                double** jacobians) const override {
    const bool need_jacobian = jacobians != nullptr && jacobians[0] != nullptr;
    if (!shared_->update(parameters[0], need_jacobian)) return false;
    residuals[0] = shared_->residuals()[2 * sample_];
    residuals[1] = shared_->residuals()[2 * sample_ + 1];
    if (need_jacobian) {
      const int p = shared_->num_free();
      for (int row = 0; row < 2; ++row)
        for (int c = 0; c < p; ++c)
          jacobians[0][row * p + c] = shared_->jacobian()(2 * sample_ + row, c);
    }
    return true;
  }

 private:
  SharedEvaluation* shared_;
  int sample_;
};

// rho'(s) of the robust loss at s = |r|^2 (the IRLS weight).
double loss_weight(TendonCalibrationOptions::Loss loss, double scale, double s) {
  const double a2 = scale * scale;
  switch (loss) {
    case TendonCalibrationOptions::Loss::None: return 1.0;
    case TendonCalibrationOptions::Loss::Huber: return s <= a2 ? 1.0 : scale / std::sqrt(s);
    case TendonCalibrationOptions::Loss::Cauchy: return 1.0 / (1.0 + s / a2);
  }
  return 1.0;
}

std::vector<PcrAlignedSample> pick(const std::vector<PcrAlignedSample>& samples,
                                   const std::vector<size_t>& index, int max_count) {
  std::vector<size_t> chosen = index;
  if (max_count > 0 && static_cast<int>(index.size()) > max_count) {
    chosen.clear();
    // Evenly spread over the (time-ordered) indices.
    for (int k = 0; k < max_count; ++k)
      chosen.push_back(index[static_cast<size_t>((k + 0.5) * index.size() / max_count)]);
  }
  std::vector<PcrAlignedSample> out;
  out.reserve(chosen.size());
  for (size_t i : chosen) out.push_back(samples[i]);
  return out;
}

PcrEeErrorStats stats_of(const std::vector<Eigen::Vector2d>& ee,
                         const std::vector<PcrAlignedSample>& samples) {
  PcrEeErrorStats s;
  double sum = 0.0, sum2 = 0.0;
  for (size_t k = 0; k < samples.size(); ++k) {
    if (!ee[k].allFinite()) {
      ++s.failures;
      continue;
    }
    const double e = (ee[k] - samples[k].ee).norm();
    ++s.samples;
    sum += e;
    sum2 += e * e;
    s.max = std::max(s.max, e);
  }
  if (s.samples > 0) {
    s.mean = sum / s.samples;
    s.rmse = std::sqrt(sum2 / s.samples);
  }
  return s;
}

std::string correlation_hint(const std::string& a, const std::string& b) {
  auto has = [&](const char* prefix) { return a.rfind(prefix, 0) == 0 || b.rfind(prefix, 0) == 0; };
  if (has("arm_length") && has("ratio"))
    return ": the arm length and the tendon ratio both set the chord; poses near straight arms "
           "(the chord is the arm length) and strongly bent ones separate them";
  auto axis = [](const std::string& name) { return name.substr(name.size() - 2); };
  if (a.rfind("base", 0) == 0 && b.rfind("base", 0) == 0 && axis(a) == axis(b))
    return ": a common shift of the bases moves the whole workspace; only the tracker's "
           "registration to the robot frame fixes it";
  if (has("arm_length") && (axis(a) == ".y" || axis(b) == ".y"))
    return ": the arm length and the bases' y both set how high the end effector reaches";
  if (has("zero_offset") && has("deadband"))
    return ": the zero offset and the dead-band are separated only by poses bent to both sides";
  return "";
}

}  // namespace

// --- public API ---------------------------------------------------------------------------------

const char* to_string(PcrEeModel model) {
  return model == PcrEeModel::Rod ? "rod" : "cc";
}

PcrEeModel parse_pcr_ee_model(const std::string& name) {
  if (name == "cc") return PcrEeModel::Cc;
  if (name == "rod") return PcrEeModel::Rod;
  throw Error("unknown PCR model '" + name + "' (expected cc or rod)");
}

const char* to_string(TendonCalibrationStatus status) {
  switch (status) {
    case TendonCalibrationStatus::Converged: return "converged";
    case TendonCalibrationStatus::NoConvergence: return "no_convergence";
    case TendonCalibrationStatus::Failed: return "failed";
  }
  return "?";
}

TendonParameters TendonParameters::nominal(int arms) {
  TendonParameters t;
  t.ratio = PcrArmVector::Ones(arms);
  t.zero_offset = PcrArmVector::Zero(arms);
  t.deadband = PcrArmVector::Zero(arms);
  t.friction = 0.0;
  return t;
}

void TendonParameters::validate(int arms) const {
  auto check = [&](const PcrArmVector& v, const char* what) {
    if (v.size() != arms)
      throw Error(std::string("tendon parameters: ") + what + " has " + std::to_string(v.size()) +
                  " values, the robot has " + std::to_string(arms) + " arms");
    if (!v.allFinite()) throw Error(std::string("tendon parameters: ") + what + " is not finite");
  };
  check(ratio, "ratio");
  check(zero_offset, "zero_offset");
  check(deadband, "deadband");
  if (!(ratio.minCoeff() > 0)) throw Error("tendon parameters: ratio must be > 0");
  if (!(deadband.minCoeff() >= 0)) throw Error("tendon parameters: deadband must be >= 0");
  if (!(std::isfinite(friction) && friction >= 0))
    throw Error("tendon parameters: friction must be >= 0");
}

PcrArmVector tendon_curvatures(const PcrParameters& robot, const TendonParameters& tendons,
                               const PcrArmVector& q, const PcrArmVector* qdot,
                               PcrArmVector* kappa_dot) {
  const int n = static_cast<int>(q.size());
  PcrArmVector kappa(n);
  if (kappa_dot) kappa_dot->setZero(n);
  const double lt_l = robot.arm_length * robot.tendon_offset;
  for (int i = 0; i < n; ++i) {
    const double per_rad = robot.spindle_radius / (robot.gear_ratio * tendons.ratio[i]);
    const double x = per_rad * (q[i] - tendons.zero_offset[i]);
    const double h = 0.5 * tendons.deadband[i];
    kappa[i] = dead_zone(x, h) / lt_l;
    if (qdot && kappa_dot && std::abs(x) > h) (*kappa_dot)[i] = per_rad * (*qdot)[i] / lt_l;
  }
  return kappa;
}

int predict_pcr_ee(PcrEeModel model, const PcrParameters& robot, const TendonParameters& tendons,
                   const std::vector<PcrAlignedSample>& samples, std::vector<Eigen::Vector2d>* ee,
                   const PcrRodOptions& rod) {
  tendons.validate(robot.num_arms());
  std::vector<char> ok;
  predict_all(model, robot, tendons, samples, rod, ee, &ok);
  return static_cast<int>(std::count(ok.begin(), ok.end(), 0));
}

PcrEeErrorStats pcr_ee_errors(PcrEeModel model, const PcrParameters& robot,
                              const TendonParameters& tendons,
                              const std::vector<PcrAlignedSample>& samples,
                              const PcrRodOptions& rod) {
  std::vector<Eigen::Vector2d> ee;
  predict_pcr_ee(model, robot, tendons, samples, &ee, rod);
  return stats_of(ee, samples);
}

const TendonCalibrationParameter* TendonCalibrationResult::find(const std::string& name) const {
  for (const TendonCalibrationParameter& p : parameters)
    if (p.name == name) return &p;
  return nullptr;
}

namespace {

TendonCalibrationResult calibrate(const PcrParameters& robot,
                                  const std::vector<PcrAlignedSample>& samples,
                                  const TendonCalibrationOptions& options,
                                  const TendonParameters* initial, const PcrMotorLog* motors,
                                  Clock::time_point start) {
  const PcrModel nominal_model(robot);  // validates the robot
  const int n = nominal_model.num_arms();
  const TendonParameters init = initial ? *initial : TendonParameters::nominal(n);
  init.validate(n);
  if (!(options.holdout >= 0 && options.holdout < 1))
    throw Error("tendon calibration: holdout must be in [0, 1) (got " + fmt("%g", options.holdout) +
                ")");
  if (!(options.loss_scale > 0)) throw Error("tendon calibration: loss_scale must be > 0");
  if (options.max_iterations < 1) throw Error("tendon calibration: max_iterations must be >= 1");
  if (options.max_fit_samples < 0 || options.max_holdout_samples < 0)
    throw Error("tendon calibration: sample limits must be >= 0");
  if (!(options.rank_tolerance > 0 && options.rank_tolerance < 1))
    throw Error("tendon calibration: rank_tolerance must be in (0, 1)");
  for (size_t k = 0; k < samples.size(); ++k)
    if (samples[k].q.size() != n || !samples[k].q.allFinite() || !samples[k].ee.allFinite())
      throw Error("tendon calibration: sample " + std::to_string(k) + " needs " +
                  std::to_string(n) + " finite motor angles and a finite end effector");

  const bool rod = options.model == PcrEeModel::Rod;
  TendonCalibrationResult res;
  res.model = options.model;
  res.robot = robot;
  res.tendons = init;
  res.aligned_samples = static_cast<int>(samples.size());

  // Hold-out split (seeded), then the per-model sample limits.
  std::vector<size_t> order(samples.size());
  std::iota(order.begin(), order.end(), 0);
  std::mt19937_64 rng(options.seed);
  std::shuffle(order.begin(), order.end(), rng);
  const size_t num_holdout = static_cast<size_t>(std::lround(options.holdout * samples.size()));
  std::vector<size_t> hold_index(order.begin(), order.begin() + num_holdout);
  std::vector<size_t> fit_index(order.begin() + num_holdout, order.end());
  std::sort(hold_index.begin(), hold_index.end());
  std::sort(fit_index.begin(), fit_index.end());
  const bool replay = rod && motors != nullptr && options.replay_rate > 0;
  const bool per_sample_rod = rod && !replay;
  const int max_fit =
      options.max_fit_samples > 0 ? options.max_fit_samples : (per_sample_rod ? 150 : 0);
  const int max_hold =
      options.max_holdout_samples > 0 ? options.max_holdout_samples : (per_sample_rod ? 300 : 0);
  const std::vector<PcrAlignedSample> fit = pick(samples, fit_index, max_fit);
  const std::vector<PcrAlignedSample> hold = pick(samples, hold_index, max_hold);
  res.fit_samples = static_cast<int>(fit.size());
  res.holdout_samples = static_cast<int>(hold.size());
  Timeline timeline;
  std::vector<std::vector<int>> steps;
  if (replay) {
    timeline = make_timeline(*motors, options.replay_rate, options.align, {&fit, &hold}, &steps);
    res.replayed = true;
    res.replay_steps = static_cast<int>(timeline.t.size());
  }
  // Errors of the fit and held-out sets (one replay serves both).
  auto errors = [&](const PcrParameters& r, const TendonParameters& t, PcrEeErrorStats* on_fit,
                    PcrEeErrorStats* on_hold) {
    if (!replay) {
      *on_fit = pcr_ee_errors(options.model, r, t, fit, options.rod);
      *on_hold = pcr_ee_errors(options.model, r, t, hold, options.rod);
      return;
    }
    std::vector<Eigen::Vector2d> ee, picked;
    std::vector<char> ok;
    replay_all(r, t, timeline, options.rod, &ee, &ok);
    for (int set = 0; set < 2; ++set) {
      const std::vector<PcrAlignedSample>& samples_of = set == 0 ? fit : hold;
      picked.assign(samples_of.size(), Eigen::Vector2d::Constant(kNaN));
      for (size_t k = 0; k < samples_of.size(); ++k)
        if (ok[steps[set][k]]) picked[k] = ee[steps[set][k]];
      *(set == 0 ? on_fit : on_hold) = stats_of(picked, samples_of);
    }
  };

  // Parameters and masks.
  const Layout layout(robot, options.per_arm_deadband, rod);
  const Eigen::VectorXd x0 = layout.pack(robot, init);
  std::vector<char> free(layout.size, 1);
  auto mask_range = [&](int first, int count, bool on) {
    for (int j = first; j < first + count; ++j) free[j] = free[j] && on;
  };
  mask_range(0, 2 * n, options.fit_bases);
  mask_range(layout.arm_length, 1, options.fit_arm_length);
  mask_range(layout.ratio, n, options.fit_ratio);
  mask_range(layout.offset, n, options.fit_zero_offset);
  mask_range(layout.deadband, layout.num_deadband, options.fit_deadband);
  if (rod) mask_range(layout.friction, 1, options.fit_friction);
  for (const std::string& pattern : options.fixed) {
    bool any = false;
    for (int j = 0; j < layout.size; ++j)
      if (name_matches(layout.names[j], pattern) ||
          (pattern == "friction" && !rod && layout.names[j] == pattern)) {
        free[j] = 0;
        any = true;
      }
    if (!any && !(pattern == "friction" && !rod)) {
      std::string all;
      for (const std::string& name : layout.names) all += (all.empty() ? "" : ", ") + name;
      throw Error("tendon calibration: unknown parameter '" + pattern +
                  "' to fix (parameters: " + all + ")");
    }
  }

  // Errors before.
  PcrParameters robot0;
  TendonParameters tendons0;
  layout.unpack(x0, robot, &robot0, &tendons0);
  errors(robot0, tendons0, &res.fit_before, &res.holdout_before);

  auto fill_parameters = [&](const Eigen::VectorXd& x, const Eigen::VectorXd& sigma) {
    res.parameters.clear();
    for (int j = 0; j < layout.size; ++j) {
      TendonCalibrationParameter p;
      p.name = layout.names[j];
      p.unit = layout.units[j];
      p.initial = x0[j];
      p.value = x[j];
      p.sigma = sigma[j];
      p.fitted = std::find(res.fitted_names.begin(), res.fitted_names.end(), p.name) !=
                 res.fitted_names.end();
      res.parameters.push_back(p);
    }
    layout.unpack(x, robot, &res.robot, &res.tendons);
  };
  fill_parameters(x0, Eigen::VectorXd::Zero(layout.size));

  // Data coverage: both bend sides per arm (else zero offset and dead-band mix).
  for (int i = 0; i < n; ++i) {
    int pos = 0, neg = 0;
    const double h = 0.5 * tendons0.deadband[i];
    const double per_rad = robot.spindle_radius / (robot.gear_ratio * tendons0.ratio[i]);
    for (const PcrAlignedSample& s : fit) {
      const double x = per_rad * (s.q[i] - tendons0.zero_offset[i]);
      pos += x > h + 0.002;
      neg += x < -h - 0.002;
    }
    if (std::min(pos, neg) < 3)
      res.warnings.push_back(
          "arm " + std::to_string(i) + " bent to one side only in the fit samples (" +
          std::to_string(pos) + " to the positive, " + std::to_string(neg) +
          " to the negative side): its zero offset and the dead-band are not separable");
  }

  std::vector<int> free_index;
  for (int j = 0; j < layout.size; ++j)
    if (free[j]) free_index.push_back(j);
  Evaluator evaluator(layout, robot, options.model, options.rod, fit, replay ? &timeline : nullptr,
                      replay ? steps[0] : std::vector<int>{});
  if (free_index.empty()) {
    res.status = TendonCalibrationStatus::Failed;
    res.message = "no parameter to fit (every parameter is masked or fixed)";
    res.total_time_s = seconds_since(start);
    return res;
  }
  if (2 * fit.size() < free_index.size() + 1) {
    res.status = TendonCalibrationStatus::Failed;
    res.message = std::to_string(fit.size()) + " fit samples (" + std::to_string(2 * fit.size()) +
                  " residuals) for " + std::to_string(free_index.size()) +
                  " parameters: not enough data";
    res.total_time_s = seconds_since(start);
    return res;
  }

  const Clock::time_point fit_start = Clock::now();
  // The rod model starts from the (fast) CC fit of the same samples: fewer rod iterations.
  Eigen::VectorXd x_start = x0;
  if (rod && options.rod_start_from_cc) {
    TendonCalibrationOptions cc = options;
    cc.model = PcrEeModel::Cc;
    cc.holdout = 0.0;
    cc.max_fit_samples = 0;
    cc.fixed.erase(std::remove(cc.fixed.begin(), cc.fixed.end(), "friction"), cc.fixed.end());
    const TendonCalibrationResult first = calibrate(robot, fit, cc, &init, nullptr, Clock::now());
    if (first.status != TendonCalibrationStatus::Failed) {
      TendonParameters t = first.tendons;
      t.friction = init.friction;
      x_start = layout.pack(first.robot, t);
    }
  }

  // Identifiability at the start values.
  Eigen::VectorXd r_start;
  Eigen::MatrixXd J_start;
  {
    if (!evaluator.residuals(x_start, &r_start) ||
        !evaluator.jacobian(x_start, r_start, free_index, &J_start))
      throw Error("tendon calibration: the model cannot be evaluated at the initial values");
    std::vector<std::string> names;
    for (int j : free_index) names.push_back(layout.names[j]);
    IdentifiabilityOptions io;
    io.rank_tolerance = options.rank_tolerance;
    const IdentifiabilityResult id = analyse_identifiability(J_start, names, io);
    std::vector<int> kept;
    Eigen::MatrixXd J_kept(J_start.rows(), static_cast<Eigen::Index>(id.identifiable.size()));
    for (size_t c = 0; c < id.identifiable.size(); ++c) {
      kept.push_back(free_index[id.identifiable[c]]);
      J_kept.col(static_cast<Eigen::Index>(c)) = J_start.col(id.identifiable[c]);
    }
    for (const RemovedParameter& r : id.removed)
      res.dropped.push_back(r.name + ": " + r.reason + " (kept at its initial value)");
    free_index = kept;
    J_start = J_kept;
  }
  for (int j : free_index) res.fitted_names.push_back(layout.names[j]);

  // The fit.
  Eigen::VectorXd x_free(static_cast<Eigen::Index>(free_index.size()));
  for (size_t c = 0; c < free_index.size(); ++c) x_free[c] = x_start[free_index[c]];
  SharedEvaluation shared(&evaluator, x_start, free_index);
  shared.seed(x_free.data(), r_start, J_start);  // Ceres starts with this very Jacobian
  std::unique_ptr<ceres::LossFunction> loss;
  if (options.loss == TendonCalibrationOptions::Loss::Huber)
    loss = std::make_unique<ceres::HuberLoss>(options.loss_scale);
  else if (options.loss == TendonCalibrationOptions::Loss::Cauchy)
    loss = std::make_unique<ceres::CauchyLoss>(options.loss_scale);
  ceres::Problem::Options problem_options;
  problem_options.loss_function_ownership = ceres::DO_NOT_TAKE_OWNERSHIP;
  ceres::Problem problem(problem_options);
  for (int k = 0; k < evaluator.num_samples(); ++k)
    problem.AddResidualBlock(new SampleCost(&shared, k), loss.get(), x_free.data());
  for (size_t c = 0; c < free_index.size(); ++c) {
    const int j = free_index[c];
    if (std::isfinite(layout.lower[j]))
      problem.SetParameterLowerBound(x_free.data(), static_cast<int>(c), layout.lower[j]);
    if (std::isfinite(layout.upper[j]))
      problem.SetParameterUpperBound(x_free.data(), static_cast<int>(c), layout.upper[j]);
  }
  ceres::Solver::Options solver_options;
  solver_options.trust_region_strategy_type = ceres::LEVENBERG_MARQUARDT;
  solver_options.linear_solver_type = ceres::DENSE_QR;
  solver_options.max_num_iterations = options.max_iterations;
  solver_options.function_tolerance = 1e-9;
  solver_options.gradient_tolerance = 1e-14;
  solver_options.parameter_tolerance = 1e-9;
  solver_options.num_threads = 1;  // the shared evaluation cache is not thread-safe
  solver_options.logging_type = ceres::SILENT;
  solver_options.minimizer_progress_to_stdout = false;
  ceres::Solver::Summary summary;
  ceres::Solve(solver_options, &problem, &summary);
  res.iterations = static_cast<int>(summary.iterations.size()) - 1;
  res.initial_cost = summary.initial_cost;
  res.final_cost = summary.final_cost;
  if (summary.termination_type == ceres::CONVERGENCE) {
    res.status = TendonCalibrationStatus::Converged;
  } else if (summary.termination_type == ceres::NO_CONVERGENCE) {
    res.status = TendonCalibrationStatus::NoConvergence;
    res.message = "the iteration limit (" + std::to_string(options.max_iterations) +
                  ") was reached before convergence";
  } else {
    res.status = TendonCalibrationStatus::Failed;
    res.message = "Ceres: " + summary.message;
  }

  // Covariance at the solution (Ceres has usually evaluated the Jacobian there already).
  const Eigen::VectorXd x = shared.full_at(x_free.data());
  Eigen::VectorXd r;
  Eigen::MatrixXd J;
  Eigen::VectorXd sigma = Eigen::VectorXd::Zero(layout.size);
  if (shared.cached_jacobian(x_free.data(), &r, &J) ||
      (evaluator.residuals(x, &r) && evaluator.jacobian(x, r, free_index, &J))) {
    const int m = evaluator.num_samples();
    const int p = static_cast<int>(free_index.size());
    Eigen::MatrixXd Jw = J;
    double weighted = 0.0;
    for (int k = 0; k < m; ++k) {
      const double s = r.segment<2>(2 * k).squaredNorm();
      const double w = loss_weight(options.loss, options.loss_scale, s);
      Jw.middleRows(2 * k, 2) *= std::sqrt(w);
      weighted += w * s;
      res.outliers += s > options.loss_scale * options.loss_scale;
    }
    const int dof = std::max(1, 2 * m - p);
    res.residual_sigma = std::sqrt(weighted / dof);
    const Eigen::JacobiSVD<Eigen::MatrixXd> svd(Jw, Eigen::ComputeThinU | Eigen::ComputeThinV);
    const Eigen::VectorXd& sv = svd.singularValues();
    Eigen::VectorXd inv2 = Eigen::VectorXd::Zero(sv.size());
    for (Eigen::Index i = 0; i < sv.size(); ++i)
      if (sv[i] > 1e-12 * sv[0]) inv2[i] = 1.0 / (sv[i] * sv[i]);
    res.covariance = res.residual_sigma * res.residual_sigma * svd.matrixV() * inv2.asDiagonal() *
                     svd.matrixV().transpose();
    res.correlation = res.covariance;
    for (int a = 0; a < p; ++a)
      for (int b = 0; b < p; ++b) {
        const double d = std::sqrt(res.covariance(a, a) * res.covariance(b, b));
        res.correlation(a, b) = d > 0 ? res.covariance(a, b) / d : 0.0;
      }
    for (int c = 0; c < p; ++c) sigma[free_index[c]] = std::sqrt(res.covariance(c, c));
    // Condition number of the unit-column Jacobian (units do not matter).
    Eigen::MatrixXd Jn = J;
    for (int c = 0; c < p; ++c) {
      const double norm = Jn.col(c).norm();
      if (norm > 0) Jn.col(c) /= norm;
    }
    const Eigen::VectorXd sn = Eigen::JacobiSVD<Eigen::MatrixXd>(Jn).singularValues();
    res.condition_number =
        sn[sn.size() - 1] > 0 ? sn[0] / sn[sn.size() - 1] : std::numeric_limits<double>::infinity();
    for (int a = 0; a < p; ++a)
      for (int b = a + 1; b < p; ++b)
        if (std::abs(res.correlation(a, b)) > options.correlation_warning)
          res.warnings.push_back(res.fitted_names[a] + " and " + res.fitted_names[b] +
                                 " are strongly correlated (" + fmt("%.3f", res.correlation(a, b)) +
                                 ")" + correlation_hint(res.fitted_names[a], res.fitted_names[b]));
  } else {
    res.warnings.push_back("the covariance could not be evaluated at the solution");
  }
  res.fit_time_s = seconds_since(fit_start);
  res.model_evaluations = evaluator.solves();
  fill_parameters(x, sigma);
  for (int j : free_index) {
    const double span = std::max(1.0, std::abs(x[j]));
    if (x[j] <= layout.lower[j] + 1e-9 * span || x[j] >= layout.upper[j] - 1e-9 * span)
      res.warnings.push_back(layout.names[j] + " = " + fmt("%.6g", x[j]) + " sits on its bound [" +
                             fmt("%g", layout.lower[j]) + ", " + fmt("%g", layout.upper[j]) +
                             "]: its sigma is not meaningful");
  }

  errors(res.robot, res.tendons, &res.fit_after, &res.holdout_after);
  if (!rod) {
    // Friction's signature: the measured EE lags behind the CC prediction along its motion.
    const PcrModel fitted(res.robot);
    double sum = 0.0, sum2 = 0.0;
    int moving = 0;
    for (int k = 0; k < evaluator.num_samples() && r.size() == 2 * evaluator.num_samples(); ++k) {
      PcrArmVector kappa_dot(n);
      const PcrArmVector kappa =
          tendon_curvatures(res.robot, res.tendons, fit[k].q, &fit[k].qdot, &kappa_dot);
      PcrEeJacobian Jk;
      if (!fitted.ee_jacobian(kappa, &Jk)) continue;
      const Eigen::Vector2d v = Jk * kappa_dot;
      if (!(v.norm() > 0.01)) continue;  // [m/s]
      const double lag = r.segment<2>(2 * k).dot(v.normalized());
      sum += lag;
      sum2 += lag * lag;
      ++moving;
    }
    if (moving >= 10) {
      const double mean = sum / moving;
      const double sd = std::sqrt(std::max(0.0, sum2 / moving - mean * mean));
      if (mean > 5e-4 && mean > 3.0 * sd / std::sqrt(static_cast<double>(moving)))
        res.warnings.push_back(
            "the measured end effector lags " + fmt("%.2f", mean * 1e3) +
            " mm behind the CC model along its motion (mean over " + std::to_string(moving) +
            " moving samples): the signature of friction on the table, which the CC model "
            "cannot represent; calibrate with the rod model");
    }
  }
  if (res.holdout_after.samples > 0 && res.fit_after.rmse > 0 &&
      res.holdout_after.rmse > 2.0 * res.fit_after.rmse)
    res.warnings.push_back("the held-out RMSE (" + fmt("%.3g", res.holdout_after.rmse * 1e3) +
                           " mm) is more than twice the fit RMSE (" +
                           fmt("%.3g", res.fit_after.rmse * 1e3) +
                           " mm): too few or too similar fit samples");
  res.total_time_s = seconds_since(start);
  return res;
}

}  // namespace

TendonCalibrationResult calibrate_tendons(const PcrParameters& robot,
                                          const std::vector<PcrAlignedSample>& samples,
                                          const TendonCalibrationOptions& options,
                                          const TendonParameters* initial) {
  return calibrate(robot, samples, options, initial, nullptr, Clock::now());
}

TendonCalibrationResult calibrate_tendons(const PcrParameters& robot, const PcrLog& log,
                                          const TendonCalibrationOptions& options,
                                          const TendonParameters* initial) {
  const Clock::time_point start = Clock::now();
  if (log.motors.num_motors != robot.num_arms())
    throw Error((log.directory.empty() ? std::string("PCR log") : log.directory) + ": " +
                std::to_string(log.motors.num_motors) + " motors, the robot '" + robot.name +
                "' has " + std::to_string(robot.num_arms()) + " arms");
  if (!(options.replay_rate >= 0))
    throw Error("tendon calibration: replay_rate must be >= 0 (got " +
                fmt("%g", options.replay_rate) + ")");
  const PcrAlignment aligned = align_pcr_log(log, options.align);
  return calibrate(robot, aligned.samples, options, initial, &log.motors, start);
}

// --- output -------------------------------------------------------------------------------------

void write_calibrated_pcr_yaml(const TendonCalibrationResult& result, const std::string& path,
                               const std::string& name) {
  const PcrParameters& p = result.robot;
  const TendonParameters& t = result.tendons;
  const int n = p.num_arms();
  auto g = [](double v) { return fmt("%.9g", v); };
  std::ostringstream y;
  y << "# Calibrated by `trajcal calibrate tendons` (" << to_string(result.model) << " model, "
    << result.fit_samples << " fit samples): held-out EE RMSE "
    << fmt("%.3f", result.holdout_after.rmse * 1e3) << " mm (before "
    << fmt("%.3f", result.holdout_before.rmse * 1e3) << " mm), status " << to_string(result.status)
    << ".\n";
  y << "# Motor readings map to curvatures through tendon_calibration (problems/pcr_params.hpp):\n"
       "# kappa_i = dz(r_m (q_i - zero_offset_i) / (G ratio_i), deadband_i / 2) / (l l_t).\n";
  if (result.model == PcrEeModel::Rod)
    y << "# EE friction on the table mu N = " << fmt("%.4f", t.friction)
      << " N (a property of the set-up, not of the robot).\n";
  y << "name: " << name << "\n";
  y << "pcr:\n";
  y << "  arm_length: " << g(p.arm_length) << "        # l [m]\n";
  y << "  bases: [";
  for (int i = 0; i < n; ++i)
    y << (i ? ", " : "") << "[" << g(p.bases[i].x()) << ", " << g(p.bases[i].y()) << "]";
  y << "]   # O_i [m], robot frame\n";
  y << "  tendon_offset: " << g(p.tendon_offset) << "   # l_t [m]\n";
  y << "  gear_ratio: " << g(p.gear_ratio) << "\n";
  y << "  spindle_radius: " << g(p.spindle_radius) << "   # r_m [m]\n";
  y << "  max_curvature: " << g(p.max_curvature) << "   # [1/m]\n";
  std::string material;
  for (char c : p.beam.material) {
    if (c == '"' || c == '\\') material += '\\';
    material += c;
  }
  y << "  beam: {material: \"" << material << "\", thickness: " << g(p.beam.thickness)
    << ", width: " << g(p.beam.width) << ", youngs_modulus: " << g(p.beam.youngs_modulus) << "}\n";
  auto list = [&](const PcrArmVector& v, double scale) {
    std::string out = "[";
    for (int i = 0; i < n; ++i) out += (i ? ", " : "") + g(v[i] * scale);
    return out + "]";
  };
  y << "  tendon_calibration:\n";
  y << "    ratio: " << list(t.ratio, 1.0)
    << "         # effective (l_t / r_m)_i over the nominal\n";
  y << "    zero_offset: " << list(t.zero_offset, 1.0)
    << "   # motor reading at straight arm [rad]\n";
  y << "    deadband: " << list(t.deadband, 1.0)
    << "      # slack band width as tendon length [m]\n";
  write_file_atomically(path, y.str());
}

nlohmann::json tendon_calibration_report(const TendonCalibrationResult& r) {
  auto stats = [](const PcrEeErrorStats& s) {
    return nlohmann::json{{"samples", s.samples},
                          {"failures", s.failures},
                          {"rmse_m", s.rmse},
                          {"mean_m", s.mean},
                          {"max_m", s.max}};
  };
  nlohmann::json params = nlohmann::json::array();
  for (const TendonCalibrationParameter& p : r.parameters)
    params.push_back({{"name", p.name},
                      {"unit", p.unit},
                      {"initial", p.initial},
                      {"value", p.value},
                      {"sigma", p.sigma},
                      {"fitted", p.fitted}});
  nlohmann::json correlation = nlohmann::json::array();
  for (Eigen::Index a = 0; a < r.correlation.rows(); ++a) {
    nlohmann::json row = nlohmann::json::array();
    for (Eigen::Index b = 0; b < r.correlation.cols(); ++b) row.push_back(r.correlation(a, b));
    correlation.push_back(row);
  }
  nlohmann::json arms = nlohmann::json::array();
  for (int i = 0; i < r.tendons.ratio.size(); ++i)
    arms.push_back({{"ratio", r.tendons.ratio[i]},
                    {"zero_offset_rad", r.tendons.zero_offset[i]},
                    {"deadband_m", r.tendons.deadband[i]},
                    {"base_m", {r.robot.bases[i].x(), r.robot.bases[i].y()}}});
  nlohmann::json j = {
      {"status", to_string(r.status)},
      {"model", to_string(r.model)},
      {"parameters", params},
      {"arms", arms},
      {"arm_length_m", r.robot.arm_length},
      {"samples",
       {{"aligned", r.aligned_samples},
        {"fit", r.fit_samples},
        {"holdout", r.holdout_samples},
        {"outliers", r.outliers}}},
      {"errors",
       {{"fit_before", stats(r.fit_before)},
        {"fit_after", stats(r.fit_after)},
        {"holdout_before", stats(r.holdout_before)},
        {"holdout_after", stats(r.holdout_after)}}},
      {"residual_sigma_m", r.residual_sigma},
      {"condition_number", std::isfinite(r.condition_number) ? nlohmann::json(r.condition_number)
                                                             : nlohmann::json(nullptr)},
      {"fitted", r.fitted_names},
      {"correlation", correlation},
      {"dropped", r.dropped},
      {"warnings", r.warnings},
      {"iterations", r.iterations},
      {"initial_cost", r.initial_cost},
      {"final_cost", r.final_cost},
      {"model_evaluations", r.model_evaluations},
      {"fit_time_s", r.fit_time_s},
      {"total_time_s", r.total_time_s}};
  if (r.model == PcrEeModel::Rod) {
    j["friction_N"] = r.tendons.friction;
    j["replayed"] = r.replayed;
    j["replay_steps"] = r.replay_steps;
  }
  if (!r.message.empty()) j["message"] = r.message;
  return j;
}

}  // namespace trajcal
