// Closed-loop arm + momentum observer simulation; the model and its choices are in the header.
#include "solvers/observer_simulation.hpp"

#include <cvode/cvode.h>
#include <nvector/nvector_serial.h>
#include <sundials/sundials_context.h>
#include <sunlinsol/sunlinsol_dense.h>
#include <sunmatrix/sunmatrix_dense.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <random>
#include <sstream>

#include "problems/error.hpp"

namespace trajcal {
namespace {

constexpr double kTwoPi = 6.283185307179586476925286766559;
// Events closer than this to a sample are applied at the sample [s].
constexpr double kEventSnap = 1e-9;

std::string num(double v) {
  std::ostringstream os;
  os << v;
  return os.str();
}

// 1 or n entries -> n entries; empty allowed (-> `fallback`) when allow_empty.
Eigen::VectorXd expand(const Eigen::VectorXd& v, int n, const std::string& what, bool allow_empty,
                       double fallback = 0.0) {
  if (v.size() == 0) {
    if (allow_empty) return Eigen::VectorXd::Constant(n, fallback);
    throw Error(what + ": missing (give 1 or " + std::to_string(n) + " values)");
  }
  if (v.size() != 1 && v.size() != n)
    throw Error(what + ": " + std::to_string(v.size()) + " values, expected 1 or " +
                std::to_string(n) + " (one per joint)");
  if (!v.allFinite()) throw Error(what + ": values must be finite");
  return v.size() == 1 ? Eigen::VectorXd::Constant(n, v[0]) : v;
}

void check_nonnegative(const Eigen::VectorXd& v, const std::string& what) {
  for (int i = 0; i < v.size(); ++i)
    if (!(v[i] >= 0))
      throw Error(what + "[" + std::to_string(i) + "] = " + num(v[i]) + " must be >= 0");
}

void check_vector(const Eigen::VectorXd& v, int n, const std::string& what) {
  if (v.size() != n)
    throw Error(what + ": " + std::to_string(v.size()) + " values, expected " + std::to_string(n) +
                " (one per joint)");
  if (!v.allFinite()) throw Error(what + ": values must be finite");
}

void silent_error_handler(int, const char* module, const char* function, char* msg, void* data) {
  std::snprintf(static_cast<char*>(data), 256, "%s/%s: %s", module ? module : "",
                function ? function : "", msg ? msg : "");
}

// Penetration of one obstacle and its rate (delta > 0: in contact).
struct ContactGeometry {
  double delta = 0.0, delta_dot = 0.0;
};

}  // namespace

// ---- reference ------------------------------------------------------------------------------

int JointReference::dof() const {
  return kind == ReferenceKind::Samples ? static_cast<int>(positions.rows())
                                        : static_cast<int>(start.size());
}

double JointReference::end_time() const {
  switch (kind) {
    case ReferenceKind::Quintic: return start_time + duration;
    case ReferenceKind::Samples: return times.empty() ? 0.0 : times.back();
    default: return 0.0;
  }
}

void JointReference::validate(int n) const {
  if (kind == ReferenceKind::Samples) {
    if (positions.rows() != n)
      throw Error("reference: samples have " + std::to_string(positions.rows()) +
                  " joints, expected " + std::to_string(n));
    if (times.size() < 2 || static_cast<Eigen::Index>(times.size()) != positions.cols())
      throw Error("reference: samples need >= 2 times, one per position column");
    for (size_t k = 0; k < times.size(); ++k) {
      if (!std::isfinite(times[k]) || (k > 0 && !(times[k] > times[k - 1])))
        throw Error("reference: sample times must be finite and increasing (sample " +
                    std::to_string(k) + ")");
    }
    if (!positions.allFinite()) throw Error("reference: sample positions must be finite");
    for (const Eigen::MatrixXd* m : {&velocities, &accelerations})
      if (m->size() != 0 && (m->rows() != n || m->cols() != positions.cols() || !m->allFinite()))
        throw Error("reference: sample velocities / accelerations must be finite, " +
                    std::to_string(n) + " x " + std::to_string(positions.cols()));
    return;
  }
  check_vector(start, n, "reference: start");
  if (kind == ReferenceKind::Quintic) {
    check_vector(goal, n, "reference: goal");
    if (!(duration > 0) || !std::isfinite(duration) || !std::isfinite(start_time))
      throw Error("reference: a quintic needs a finite start time and a duration > 0");
  }
  if (kind == ReferenceKind::Sinusoid) {
    for (size_t k = 0; k < terms.size(); ++k) {
      const std::string what = "reference: sinusoid term " + std::to_string(k + 1) + ": ";
      check_vector(terms[k].amplitude, n, what + "amplitude");
      check_vector(terms[k].frequency, n, what + "frequency");
      check_vector(terms[k].phase, n, what + "phase");
    }
  }
}

void JointReference::evaluate(double t, Eigen::Ref<Eigen::VectorXd> q,
                              Eigen::Ref<Eigen::VectorXd> qd,
                              Eigen::Ref<Eigen::VectorXd> qdd) const {
  double u = t, direction = 1.0;
  const double end = end_time();
  if (ping_pong && end > 0.0) {
    double m = std::fmod(t, 2.0 * end);
    if (m < 0) m += 2.0 * end;
    if (m > end) {
      u = 2.0 * end - m;
      direction = -1.0;
    } else {
      u = m;
    }
  }
  switch (kind) {
    case ReferenceKind::Hold:
      q = start;
      qd.setZero();
      qdd.setZero();
      break;
    case ReferenceKind::Quintic: {
      const double s = (u - start_time) / duration;
      double p = 0, dp = 0, ddp = 0;
      if (s >= 1.0) {
        p = 1.0;
      } else if (s > 0.0) {
        const double s2 = s * s, s3 = s2 * s;
        p = s3 * (10.0 - 15.0 * s + 6.0 * s2);
        dp = 30.0 * s2 * (1.0 - 2.0 * s + s2) / duration;
        ddp = 60.0 * s * (1.0 - 3.0 * s + 2.0 * s2) / (duration * duration);
      }
      q = start + p * (goal - start);
      qd = dp * (goal - start);
      qdd = ddp * (goal - start);
      break;
    }
    case ReferenceKind::Sinusoid:
      q = start;
      qd.setZero();
      qdd.setZero();
      for (const SinusoidTerm& term : terms)
        for (int i = 0; i < q.size(); ++i) {
          const double w = kTwoPi * term.frequency[i];
          const double a = w * u + term.phase[i];
          const double s = std::sin(a), c = std::cos(a);
          q[i] += term.amplitude[i] * s;
          qd[i] += term.amplitude[i] * w * c;
          qdd[i] -= term.amplitude[i] * w * w * s;
        }
      break;
    case ReferenceKind::Samples: {
      const size_t last = times.size() - 1;
      if (u <= times.front() || u >= times.back()) {
        q = positions.col(u <= times.front() ? 0 : last);
        qd.setZero();
        qdd.setZero();
        break;
      }
      const size_t k =
          static_cast<size_t>(std::upper_bound(times.begin(), times.end(), u) - times.begin() - 1);
      const double h = times[k + 1] - times[k], a = (u - times[k]) / h;
      q = (1.0 - a) * positions.col(k) + a * positions.col(k + 1);
      if (velocities.size())
        qd = (1.0 - a) * velocities.col(k) + a * velocities.col(k + 1);
      else
        qd = (positions.col(k + 1) - positions.col(k)) / h;
      if (accelerations.size())
        qdd = (1.0 - a) * accelerations.col(k) + a * accelerations.col(k + 1);
      else
        qdd.setZero();
      break;
    }
  }
  qd *= direction;
}

// ---- names ----------------------------------------------------------------------------------

const char* controller_kind_name(ControllerKind kind) {
  switch (kind) {
    case ControllerKind::None: return "none";
    case ControllerKind::PdGravity: return "pd-gravity";
    case ControllerKind::ComputedTorque: return "computed-torque";
  }
  return "unknown";
}

ControllerKind parse_controller_kind(const std::string& name) {
  if (name == "none") return ControllerKind::None;
  if (name == "pd-gravity" || name == "pd") return ControllerKind::PdGravity;
  if (name == "computed-torque") return ControllerKind::ComputedTorque;
  throw Error("unknown controller '" + name + "' (expected none, pd-gravity or computed-torque)");
}

const char* controller_timing_name(ControllerTiming timing) {
  return timing == ControllerTiming::Continuous ? "continuous" : "sampled";
}

ControllerTiming parse_controller_timing(const std::string& name) {
  if (name == "sampled") return ControllerTiming::Sampled;
  if (name == "continuous") return ControllerTiming::Continuous;
  throw Error("unknown controller timing '" + name + "' (expected sampled or continuous)");
}

double quantize_angle(double q, double counts_per_rev) {
  if (!(counts_per_rev > 0)) return q;
  const double step = kTwoPi / counts_per_rev;
  return std::round(q / step) * step;
}

// ---- simulation -----------------------------------------------------------------------------

namespace {

struct PendingEvent {
  double time;
  enum Action { TorqueOn, TorqueOff, ObstacleOn, ObstacleOff } action;
  int index;
};

class Simulation {
 public:
  Simulation(const RigidBodyModel& plant, const RigidBodyModel& nominal,
             const ObserverSimulationParameters& p, const ObserverSampleCallback& callback);
  ~Simulation() { release(); }
  Simulation(const Simulation&) = delete;
  Simulation& operator=(const Simulation&) = delete;

  ObserverSimulationResult run();

 private:
  // plant + environment
  void external_torque(const Eigen::Ref<const Eigen::VectorXd>& q,
                       const Eigen::Ref<const Eigen::VectorXd>& qd,
                       Eigen::Ref<Eigen::VectorXd> out);
  ContactGeometry contact_geometry(int c, const Eigen::Ref<const Eigen::VectorXd>& q,
                                   const Eigen::Ref<const Eigen::VectorXd>& qd, bool jacobian);
  bool plant_acceleration(const double* y, Eigen::Ref<Eigen::VectorXd> qdd);
  // CVODE callbacks
  int rhs(double t, const double* y, double* ydot);
  int jacobian(const double* y, const double* fy, SUNMatrix J);
  void roots(const double* y, double* g);
  static int rhs_cb(realtype t, N_Vector y, N_Vector ydot, void* self) {
    return static_cast<Simulation*>(self)->rhs(t, N_VGetArrayPointer(y), N_VGetArrayPointer(ydot));
  }
  static int jac_cb(realtype t, N_Vector y, N_Vector fy, SUNMatrix J, void* self, N_Vector,
                    N_Vector, N_Vector) {
    auto* simulation = static_cast<Simulation*>(self);
    simulation->rhs_time_ = t;
    return simulation->jacobian(N_VGetArrayPointer(y), N_VGetArrayPointer(fy), J);
  }
  static int root_cb(realtype, N_Vector y, realtype* g, void* self) {
    static_cast<Simulation*>(self)->roots(N_VGetArrayPointer(y), g);
    return 0;
  }

  void init_cvode(double t0);
  void reinit(double t);
  void harvest_counts();
  void release();
  bool apply_events_up_to(double t);  // true when something changed
  void sample(long k, double t);
  // The controller torque from (q, q') at t into tau_applied_.
  void control(double t, const Eigen::Ref<const Eigen::VectorXd>& q,
               const Eigen::Ref<const Eigen::VectorXd>& qd);
  void rk4_step(double t, double h);
  std::string fail(const std::string& what, double t) const;

  const RigidBodyModel& plant_;
  const RigidBodyModel& nominal_;
  const ObserverSimulationParameters& p_;
  const ObserverSampleCallback& callback_;
  int n_ = 0;
  int size_ = 0;  // CVODE state size
  double T_ = 0.0;

  // parameters expanded to n entries
  Eigen::VectorXd kp_, kd_, torque_limit_, noise_sigma_;
  std::vector<ContactEvent> contacts_;  // normals normalised

  RigidBodyData plant_data_, nominal_data_;
  ChainData chain_data_;
  Eigen::Matrix<double, 6, Eigen::Dynamic> J6_;
  Eigen::Matrix<double, 3, Eigen::Dynamic> Jp_;
  std::vector<MomentumObserver> discrete_, continuous_;
  std::vector<int> offset_;  // of each continuous observer in y

  // event state
  std::vector<PendingEvent> events_;
  size_t next_event_ = 0;
  std::vector<char> torque_active_, obstacle_present_, in_contact_;

  // signals
  Eigen::VectorXd y_state_;  // plant [q; qd] for Rk4
  Eigen::VectorXd tau_applied_, tau_ext_, tau_ext_rhs_, qdd_, q_ref_, qd_ref_, qdd_ref_;
  Eigen::VectorXd q_m_, qd_m_, q_m_prev_, qd_filtered_, tau_m_, tau_prev_, tau_tmp_;
  std::vector<Eigen::VectorXd> r_discrete_, r_continuous_;
  std::vector<double> work_y_, work_dot_;
  Eigen::VectorXd work_qdd_, q_view_, qd_view_;
  Eigen::VectorXd rk_[5];  // RK4 stages and the stage state
  double filter_a_ = 1.0;
  std::mt19937_64 rng_;
  std::normal_distribution<double> normal_{0.0, 1.0};
  double update_ns_ = 0.0;
  long updates_ = 0;

  // SUNDIALS
  SUNContext ctx_ = nullptr;
  void* cvode_ = nullptr;
  N_Vector y_ = nullptr;
  SUNMatrix A_ = nullptr;
  SUNLinearSolver ls_ = nullptr;
  char message_[256] = {0};
  bool cvode_mode_ = false;
  bool continuous_control_ = false;  // ControllerTiming::Continuous
  double rhs_time_ = 0.0;            // t of the right-hand side being evaluated
  // Jacobian reuse across the per-sample restarts
  std::vector<double> jac_cache_;
  long jac_sample_ = 0, current_sample_ = 0;
  long jac_convergence_failures_ = 0;  // CVODE's count (since its last restart) at the last use
  double initial_step_ = 0.0;          // first step after the next restart [s]
  bool jac_valid_ = false;

  ObserverSimulationResult result_;
};

Simulation::Simulation(const RigidBodyModel& plant, const RigidBodyModel& nominal,
                       const ObserverSimulationParameters& p,
                       const ObserverSampleCallback& callback)
    : plant_(plant),
      nominal_(nominal),
      p_(p),
      callback_(callback),
      n_(plant.dof()),
      T_(p.sample_period),
      plant_data_(plant),
      nominal_data_(nominal),
      chain_data_(plant.chain()),
      rng_(p.sensors.seed) {
  const int n = n_;
  if (nominal.dof() != n)
    throw Error("observer simulation: the nominal model has " + std::to_string(nominal.dof()) +
                " joints, the plant " + std::to_string(n));
  if (!(p.sample_period > 0) || !std::isfinite(p.sample_period))
    throw Error("observer simulation: sample_period must be > 0 s");
  if (!(p.duration > 0) || !std::isfinite(p.duration))
    throw Error("observer simulation: duration must be > 0 s");
  if (!(p.rel_tol > 0) || !(p.abs_tol > 0))
    throw Error("observer simulation: rel_tol and abs_tol must be > 0");
  if (p.max_steps_per_sample < 1) throw Error("observer simulation: max_steps_per_sample < 1");
  if (p.rk4_substeps < 1) throw Error("observer simulation: rk4_substeps must be >= 1");
  cvode_mode_ = p.integrator == PlantIntegrator::Cvode;
  continuous_control_ = p.controller.timing == ControllerTiming::Continuous &&
                        p.controller.kind != ControllerKind::None;
  if (!cvode_mode_ && (!p.torque_events.empty() || !p.contacts.empty()))
    throw Error("observer simulation: the RK4 plant takes no events (use CVODE)");
  p.reference.validate(n);
  if (p.initial_q.size()) check_vector(p.initial_q, n, "initial q");
  if (p.initial_qd.size()) check_vector(p.initial_qd, n, "initial qd");

  const ControllerParameters& c = p.controller;
  const bool control = c.kind != ControllerKind::None;
  kp_ = expand(c.kp, n, "controller kp", !control);
  kd_ = expand(c.kd, n, "controller kd", !control);
  check_nonnegative(kp_, "controller kp");
  check_nonnegative(kd_, "controller kd");
  torque_limit_ = expand(c.torque_limit, n, "controller torque_limit", true,
                         std::numeric_limits<double>::infinity());
  for (int i = 0; i < n; ++i)
    if (!(torque_limit_[i] > 0))
      throw Error("controller torque_limit[" + std::to_string(i) + "] must be > 0");

  const SensorParameters& s = p.sensors;
  if (!(s.counts_per_rev >= 0) || !std::isfinite(s.counts_per_rev))
    throw Error("sensors: counts_per_rev must be >= 0");
  if (!(s.velocity_filter_hz >= 0) || !std::isfinite(s.velocity_filter_hz))
    throw Error("sensors: velocity_filter_hz must be >= 0");
  noise_sigma_ = expand(s.torque_noise, n, "sensors torque_noise", true, 0.0);
  check_nonnegative(noise_sigma_, "sensors torque_noise");
  filter_a_ = s.velocity_filter_hz > 0 ? -std::expm1(-kTwoPi * s.velocity_filter_hz * T_) : 1.0;

  for (size_t e = 0; e < p.torque_events.size(); ++e) {
    const TorqueEvent& ev = p.torque_events[e];
    const std::string what = "torque event " + std::to_string(e + 1);
    if (ev.joint < 0 || ev.joint >= n)
      throw Error(what + ": joint index " + std::to_string(ev.joint) + " outside 0.." +
                  std::to_string(n - 1));
    if (!std::isfinite(ev.start) || !(ev.duration > 0) || !std::isfinite(ev.torque))
      throw Error(what + ": needs a finite start, duration > 0 and a finite torque");
    events_.push_back({ev.start, PendingEvent::TorqueOn, static_cast<int>(e)});
    if (std::isfinite(ev.duration))
      events_.push_back({ev.start + ev.duration, PendingEvent::TorqueOff, static_cast<int>(e)});
  }
  contacts_ = p.contacts;
  for (size_t e = 0; e < contacts_.size(); ++e) {
    ContactEvent& ct = contacts_[e];
    const std::string what = "contact " + std::to_string(e + 1);
    if (!(ct.stiffness >= 0) || !(ct.damping >= 0) || !std::isfinite(ct.stiffness) ||
        !std::isfinite(ct.damping))
      throw Error(what + ": stiffness and damping must be finite and >= 0");
    if (!std::isfinite(ct.start) || !(ct.end > ct.start))
      throw Error(what + ": needs a finite start before its end");
    if (ct.kind == ContactKind::Joint) {
      if (ct.joint < 0 || ct.joint >= n)
        throw Error(what + ": joint index " + std::to_string(ct.joint) + " outside 0.." +
                    std::to_string(n - 1));
      if (!std::isfinite(ct.position) || !(ct.side == 1.0 || ct.side == -1.0))
        throw Error(what + ": a joint wall needs a finite position and side +1 or -1");
    } else {
      if (!ct.point.allFinite() || !ct.tip_offset.allFinite() || !ct.normal.allFinite() ||
          !(ct.normal.norm() > 0))
        throw Error(what + ": a plane needs a finite point, offset and a non-zero normal");
      ct.normal.normalize();
    }
    events_.push_back({ct.start, PendingEvent::ObstacleOn, static_cast<int>(e)});
    if (std::isfinite(ct.end))
      events_.push_back({ct.end, PendingEvent::ObstacleOff, static_cast<int>(e)});
  }
  std::stable_sort(events_.begin(), events_.end(),
                   [](const PendingEvent& a, const PendingEvent& b) { return a.time < b.time; });
  torque_active_.assign(p.torque_events.size(), 0);
  obstacle_present_.assign(contacts_.size(), 0);
  in_contact_.assign(contacts_.size(), 0);

  // Observers (their constructors validate the gains).
  size_ = 2 * n;
  for (const MomentumObserverParameters& op : p.observers) {
    discrete_.emplace_back(nominal, op);
    result_.observer_names.push_back(discrete_.back().name());
    if (cvode_mode_ && p.continuous_observers) {
      continuous_.emplace_back(nominal, op);
      offset_.push_back(size_);
      size_ += continuous_.back().state_size();
    }
  }

  J6_.setZero(6, n);
  Jp_.setZero(3, n);
  for (Eigen::VectorXd* v :
       {&tau_applied_, &tau_ext_, &tau_ext_rhs_, &qdd_, &q_ref_, &qd_ref_, &qdd_ref_, &q_m_, &qd_m_,
        &q_m_prev_, &qd_filtered_, &tau_m_, &tau_prev_, &tau_tmp_, &work_qdd_})
    v->setZero(n);
  y_state_.setZero(2 * n);
  q_view_.setZero(n);
  qd_view_.setZero(n);
  for (Eigen::VectorXd& v : rk_) v.setZero(2 * n);
  r_discrete_.assign(discrete_.size(), Eigen::VectorXd::Zero(n));
  r_continuous_.assign(continuous_.size(), Eigen::VectorXd::Zero(n));
  work_y_.assign(size_, 0.0);
  work_dot_.assign(size_, 0.0);
}

void Simulation::release() {
  if (ls_) SUNLinSolFree(ls_);
  if (A_) SUNMatDestroy(A_);
  if (cvode_) CVodeFree(&cvode_);
  if (y_) N_VDestroy(y_);
  if (ctx_) SUNContext_Free(&ctx_);
  ls_ = nullptr;
  A_ = nullptr;
  cvode_ = nullptr;
  y_ = nullptr;
  ctx_ = nullptr;
}

std::string Simulation::fail(const std::string& what, double t) const {
  char buffer[64];
  std::snprintf(buffer, sizeof buffer, "at t = %.6f s: ", t);
  return std::string(buffer) + what + (message_[0] ? std::string(" (") + message_ + ")" : "");
}

ContactGeometry Simulation::contact_geometry(int c, const Eigen::Ref<const Eigen::VectorXd>& q,
                                             const Eigen::Ref<const Eigen::VectorXd>& qd,
                                             bool jacobian) {
  const ContactEvent& ct = contacts_[c];
  ContactGeometry g;
  if (ct.kind == ContactKind::Joint) {
    g.delta = ct.side * (q[ct.joint] - ct.position);
    g.delta_dot = ct.side * qd[ct.joint];
    return g;
  }
  if (!jacobian) {
    const Eigen::Vector3d point = plant_.chain().tip_pose(q) * ct.tip_offset;
    g.delta = -(point - ct.point).dot(ct.normal);
    return g;
  }
  const Eigen::Isometry3d T = plant_.chain().jacobian(chain_data_, q, J6_);
  const Eigen::Vector3d point = T * ct.tip_offset;
  for (int i = 0; i < n_; ++i) {
    const Eigen::Vector3d& z = chain_data_.axis[i];
    if (plant_.chain().joint_types()[i] == JointType::Prismatic)
      Jp_.col(i) = z;
    else
      Jp_.col(i) = z.cross(point - chain_data_.origin[i]);
  }
  g.delta = -(point - ct.point).dot(ct.normal);
  g.delta_dot = -(Jp_ * qd).dot(ct.normal);
  return g;
}

void Simulation::external_torque(const Eigen::Ref<const Eigen::VectorXd>& q,
                                 const Eigen::Ref<const Eigen::VectorXd>& qd,
                                 Eigen::Ref<Eigen::VectorXd> out) {
  out.setZero();
  for (size_t e = 0; e < torque_active_.size(); ++e)
    if (torque_active_[e]) out[p_.torque_events[e].joint] += p_.torque_events[e].torque;
  for (size_t c = 0; c < contacts_.size(); ++c) {
    if (!in_contact_[c]) continue;
    const ContactEvent& ct = contacts_[c];
    const ContactGeometry g = contact_geometry(static_cast<int>(c), q, qd, true);
    const double f = std::max(0.0, ct.stiffness * g.delta + ct.damping * g.delta_dot);
    if (ct.kind == ContactKind::Joint)
      out[ct.joint] -= ct.side * f;
    else
      out.noalias() += Jp_.transpose() * (f * ct.normal);
  }
}

bool Simulation::plant_acceleration(const double* y, Eigen::Ref<Eigen::VectorXd> qdd) {
  const Eigen::Map<const Eigen::VectorXd> q(y, n_), qd(y + n_, n_);
  if (continuous_control_) control(rhs_time_, q, qd);
  external_torque(q, qd, tau_ext_rhs_);
  forward_dynamics(plant_, plant_data_, q, qd, tau_applied_, tau_ext_rhs_, qdd);
  return qdd.allFinite();
}

int Simulation::rhs(double t, const double* y, double* ydot) {
  ++result_.counts.rhs_evaluations;
  rhs_time_ = t;
  Eigen::Map<Eigen::VectorXd> qdd(ydot + n_, n_);
  if (!plant_acceleration(y, qdd)) return 1;  // recoverable: CVODE retries a smaller step
  std::copy(y + n_, y + 2 * n_, ydot);
  const Eigen::Map<const Eigen::VectorXd> q(y, n_), qd(y + n_, n_);
  for (size_t o = 0; o < continuous_.size(); ++o)
    continuous_[o].derivative(q, qd, tau_applied_, y + offset_[o], ydot + offset_[o]);
  return 0;
}

int Simulation::jacobian(const double* y, const double* fy, SUNMatrix J) {
  double* data = SUNDenseMatrix_Data(J);
  const long entries = static_cast<long>(size_) * size_;
  // CVODE asks for a Jacobian after every restart (each sample) and after error-test failures;
  // a recent one serves unless the Newton iteration failed to converge since it was handed out
  // (then the matrix, not the step, was the problem) or an event changed the dynamics.
  long convergence_failures = 0;
  CVodeGetNumNonlinSolvConvFails(cvode_, &convergence_failures);
  if (!continuous_control_ && jac_valid_ && convergence_failures == jac_convergence_failures_ &&
      current_sample_ - jac_sample_ <= p_.jacobian_reuse_samples) {
    std::copy(jac_cache_.begin(), jac_cache_.end(), data);
    ++result_.counts.jacobian_reuses;
    return 0;
  }
  jac_convergence_failures_ = convergence_failures;
  ++result_.counts.jacobian_evaluations;
  SUNMatZero(J);
  const long ld = size_;
  auto at = [&](int row, int col) -> double& { return data[static_cast<long>(col) * ld + row]; };
  const double sqrt_eps = std::sqrt(std::numeric_limits<double>::epsilon());
  std::copy(y, y + size_, work_y_.begin());
  const int n = n_;
  for (int i = 0; i < n; ++i) at(i, n + i) = 1.0;
  for (int j = 0; j < 2 * n; ++j) {
    const double yj = work_y_[j];
    const double h = sqrt_eps * std::max(std::abs(yj), 1.0);
    work_y_[j] = yj + h;
    if (!plant_acceleration(work_y_.data(), work_qdd_)) return 1;
    work_y_[j] = yj;
    for (int i = 0; i < n; ++i) at(n + i, j) = (work_qdd_[i] - fy[n + i]) / h;
  }
  const Eigen::Map<const Eigen::VectorXd> q(y, n), qd(y + n, n);
  if (continuous_control_) control(rhs_time_, q, qd);  // the torque at y, not a perturbed y
  for (size_t o = 0; o < continuous_.size(); ++o) {
    const int off = offset_[o], m = continuous_[o].state_size();
    for (int group = 0; group * n < m; ++group) {
      for (int i = 0; i < n; ++i) {
        const int s = off + group * n + i;
        work_y_[s] = y[s] + sqrt_eps * std::max(std::abs(y[s]), 1.0);
      }
      continuous_[o].derivative(q, qd, tau_applied_, work_y_.data() + off, work_dot_.data() + off);
      for (int i = 0; i < n; ++i) {
        const int s = off + group * n + i;
        const double h = work_y_[s] - y[s];
        for (int row = off + i; row < off + m; row += n)
          at(row, s) = (work_dot_[row] - fy[row]) / h;
        work_y_[s] = y[s];
      }
    }
  }
  jac_cache_.assign(data, data + entries);
  jac_sample_ = current_sample_;
  jac_valid_ = true;
  return 0;
}

void Simulation::roots(const double* y, double* g) {
  const Eigen::Map<const Eigen::VectorXd> q(y, n_), qd(y + n_, n_);
  for (size_t c = 0; c < contacts_.size(); ++c)
    g[c] = obstacle_present_[c] ? contact_geometry(static_cast<int>(c), q, qd, false).delta : -1.0;
}

void Simulation::init_cvode(double t0) {
  auto check = [&](bool ok, const char* what) {
    if (!ok) {
      release();
      throw Error(std::string("observer simulation: SUNDIALS setup failed: ") + what);
    }
  };
  check(SUNContext_Create(nullptr, &ctx_) == 0, "SUNContext_Create");
  y_ = N_VNew_Serial(size_, ctx_);
  check(y_ != nullptr, "N_VNew_Serial");
  std::copy(work_y_.begin(), work_y_.end(), N_VGetArrayPointer(y_));
  cvode_ = CVodeCreate(CV_BDF, ctx_);
  check(cvode_ != nullptr, "CVodeCreate");
  check(CVodeInit(cvode_, rhs_cb, t0, y_) == CV_SUCCESS, "CVodeInit");
  check(CVodeSetErrHandlerFn(cvode_, silent_error_handler, message_) == CV_SUCCESS,
        "CVodeSetErrHandlerFn");
  check(CVodeSetUserData(cvode_, this) == CV_SUCCESS, "CVodeSetUserData");
  check(CVodeSStolerances(cvode_, p_.rel_tol, p_.abs_tol) == CV_SUCCESS, "CVodeSStolerances");
  check(CVodeSetMaxNumSteps(cvode_, p_.max_steps_per_sample) == CV_SUCCESS, "CVodeSetMaxNumSteps");
  A_ = SUNDenseMatrix(size_, size_, ctx_);
  check(A_ != nullptr, "SUNDenseMatrix");
  ls_ = SUNLinSol_Dense(y_, A_, ctx_);
  check(ls_ != nullptr, "SUNLinSol_Dense");
  check(CVodeSetLinearSolver(cvode_, ls_, A_) == CV_SUCCESS, "CVodeSetLinearSolver");
  check(CVodeSetJacFn(cvode_, jac_cb) == CV_SUCCESS, "CVodeSetJacFn");
  if (!contacts_.empty())
    check(CVodeRootInit(cvode_, static_cast<int>(contacts_.size()), root_cb) == CV_SUCCESS,
          "CVodeRootInit");
}

void Simulation::harvest_counts() {
  long v = 0;
  ObserverSimulationCounts& c = result_.counts;
  if (CVodeGetNumSteps(cvode_, &v) == CV_SUCCESS) c.steps += v;
  if (CVodeGetNumErrTestFails(cvode_, &v) == CV_SUCCESS) c.error_test_failures += v;
  if (CVodeGetNumNonlinSolvConvFails(cvode_, &v) == CV_SUCCESS) c.nonlinear_failures += v;
}

void Simulation::reinit(double t) {
  // The first step after a restart: CVODE's own estimate costs ~3 right-hand sides and comes out
  // very small (~1e-7 s); instead grow the previous guess while restarts pass the error test
  // without a failure, cut it by 4 after one.
  long failures = 0;
  CVodeGetNumErrTestFails(cvode_, &failures);
  initial_step_ = failures > 0 ? 0.25 * initial_step_ : std::min(2.0 * initial_step_, T_);
  initial_step_ = std::max(initial_step_, 1e-9);
  harvest_counts();
  if (CVodeReInit(cvode_, t, y_) != CV_SUCCESS) throw Error(fail("CVodeReInit failed", t));
  CVodeSetInitStep(cvode_, initial_step_);
  jac_convergence_failures_ = 0;
  ++result_.counts.reinitialisations;
}

bool Simulation::apply_events_up_to(double t) {
  bool changed = false;
  const double* y = cvode_mode_ && y_ ? N_VGetArrayPointer(y_) : y_state_.data();
  const Eigen::Map<const Eigen::VectorXd> q(y, n_), qd(y + n_, n_);
  while (next_event_ < events_.size() && events_[next_event_].time <= t + kEventSnap) {
    const PendingEvent& e = events_[next_event_++];
    switch (e.action) {
      case PendingEvent::TorqueOn: torque_active_[e.index] = 1; break;
      case PendingEvent::TorqueOff: torque_active_[e.index] = 0; break;
      case PendingEvent::ObstacleOn:
        obstacle_present_[e.index] = 1;
        in_contact_[e.index] = contact_geometry(e.index, q, qd, false).delta > 0.0;
        break;
      case PendingEvent::ObstacleOff:
        obstacle_present_[e.index] = 0;
        in_contact_[e.index] = 0;
        break;
    }
    changed = true;
  }
  return changed;
}

void Simulation::control(double t, const Eigen::Ref<const Eigen::VectorXd>& q,
                         const Eigen::Ref<const Eigen::VectorXd>& qd) {
  const ControllerParameters& c = p_.controller;
  if (c.kind == ControllerKind::None) {
    tau_applied_.setZero();
    return;
  }
  p_.reference.evaluate(t, q_ref_, qd_ref_, qdd_ref_);
  tau_tmp_ = kp_.cwiseProduct(q_ref_ - q) + kd_.cwiseProduct(qd_ref_ - qd);
  if (c.kind == ControllerKind::PdGravity) {
    gravity_torque(nominal_, nominal_data_, q, tau_applied_);
    tau_applied_ += tau_tmp_;
  } else {
    tau_tmp_ += qdd_ref_;
    inverse_dynamics(nominal_, nominal_data_, q, qd, tau_tmp_, tau_applied_);
  }
  if (c.friction_feedforward) {
    friction_torque(nominal_, qd_ref_, tau_tmp_);
    tau_applied_ += tau_tmp_;
  }
  tau_applied_ = tau_applied_.cwiseMax(-torque_limit_).cwiseMin(torque_limit_);
}

void Simulation::sample(long k, double t) {
  const double* y = cvode_mode_ ? N_VGetArrayPointer(y_) : y_state_.data();
  const Eigen::Map<const Eigen::VectorXd> q(y, n_), qd(y + n_, n_);
  const SensorParameters& s = p_.sensors;

  // 1. measurements
  for (int i = 0; i < n_; ++i) q_m_[i] = quantize_angle(q[i], s.counts_per_rev);
  if (s.velocity == VelocityMeasurement::Exact) {
    qd_m_ = qd;
  } else {
    if (k == 0) {
      qd_filtered_ = qd;  // the sensor has been running before t = 0
    } else {
      for (int i = 0; i < n_; ++i)
        qd_filtered_[i] += filter_a_ * ((q_m_[i] - q_m_prev_[i]) / T_ - qd_filtered_[i]);
    }
    q_m_prev_ = q_m_;
    qd_m_ = qd_filtered_;
  }
  // 2. controller (ZOH from t); the measured torque is the mean of the two sides of its step.
  // A continuous controller: its torque at the true state now (no step to average).
  tau_prev_ = tau_applied_;
  if (continuous_control_) {
    control(t, q, qd);
    tau_m_ = tau_applied_;
  } else {
    control(t, q_m_, qd_m_);
    tau_m_ = k == 0 ? tau_applied_ : 0.5 * (tau_prev_ + tau_applied_);
  }
  if (k > 0)
    for (int i = 0; i < n_; ++i)
      if (noise_sigma_[i] > 0) tau_m_[i] += noise_sigma_[i] * normal_(rng_);

  // 3. discrete observers
  if (k == 0) {
    for (MomentumObserver& o : discrete_) o.reset(q_m_, qd_m_, tau_m_);
    for (Eigen::VectorXd& r : r_discrete_) r.setZero();
  } else if (!discrete_.empty()) {
    const auto t0 = std::chrono::steady_clock::now();
    for (size_t o = 0; o < discrete_.size(); ++o)
      r_discrete_[o] = discrete_[o].update(q_m_, qd_m_, tau_m_, T_);
    update_ns_ +=
        std::chrono::duration<double, std::nano>(std::chrono::steady_clock::now() - t0).count();
    updates_ += static_cast<long>(discrete_.size());
  }
  // 4. continuous residuals
  for (size_t o = 0; o < continuous_.size(); ++o)
    continuous_[o].residual(q, qd, y + offset_[o], r_continuous_[o]);
  external_torque(q, qd, tau_ext_);

  if (p_.record) {
    result_.t[k] = t;
    result_.q.col(k) = q;
    result_.qd.col(k) = qd;
    result_.q_measured.col(k) = q_m_;
    result_.qd_measured.col(k) = qd_m_;
    result_.tau.col(k) = tau_applied_;
    result_.tau_measured.col(k) = tau_m_;
    result_.tau_ext.col(k) = tau_ext_;
    for (size_t o = 0; o < discrete_.size(); ++o) result_.r_discrete[o].col(k) = r_discrete_[o];
    for (size_t o = 0; o < continuous_.size(); ++o)
      result_.r_continuous[o].col(k) = r_continuous_[o];
  }
  if (callback_) {
    q_view_ = q;
    qd_view_ = qd;
    ObserverSampleView view;
    view.k = k;
    view.t = t;
    view.q = &q_view_;
    view.qd = &qd_view_;
    view.tau = &tau_applied_;
    view.tau_ext = &tau_ext_;
    view.r_discrete = &r_discrete_;
    view.r_continuous = &r_continuous_;
    callback_(view);
  }
}

void Simulation::rk4_step(double t, double h) {
  const int n = n_;
  auto f = [&](double ts, const Eigen::VectorXd& state, Eigen::VectorXd& out) {
    if (continuous_control_) control(ts, state.head(n), state.tail(n));
    out.head(n) = state.tail(n);
    forward_dynamics(plant_, plant_data_, state.head(n), state.tail(n), tau_applied_,
                     tau_ext_rhs_.head(0), work_qdd_);
    out.tail(n) = work_qdd_;
  };
  f(t, y_state_, rk_[0]);
  rk_[4] = y_state_ + 0.5 * h * rk_[0];
  f(t + 0.5 * h, rk_[4], rk_[1]);
  rk_[4] = y_state_ + 0.5 * h * rk_[1];
  f(t + 0.5 * h, rk_[4], rk_[2]);
  rk_[4] = y_state_ + h * rk_[2];
  f(t + h, rk_[4], rk_[3]);
  y_state_ += (h / 6.0) * (rk_[0] + 2.0 * rk_[1] + 2.0 * rk_[2] + rk_[3]);
}

ObserverSimulationResult Simulation::run() {
  const auto wall0 = std::chrono::steady_clock::now();
  const int n = n_;
  const long N = std::max(1L, std::lround(p_.duration / T_));
  result_.simulated_time_s = static_cast<double>(N) * T_;

  // initial state
  Eigen::VectorXd q0(n), qd0(n), qdd0(n);
  p_.reference.evaluate(0.0, q0, qd0, qdd0);
  if (p_.initial_q.size()) q0 = p_.initial_q;
  if (p_.initial_qd.size()) qd0 = p_.initial_qd;
  std::copy(q0.data(), q0.data() + n, work_y_.begin());
  std::copy(qd0.data(), qd0.data() + n, work_y_.begin() + n);
  for (size_t o = 0; o < continuous_.size(); ++o)
    continuous_[o].initial_state(q0, qd0, work_y_.data() + offset_[o]);
  y_state_.head(n) = q0;
  y_state_.tail(n) = qd0;

  if (p_.record) {
    result_.t.setZero(N + 1);
    for (Eigen::MatrixXd* m : {&result_.q, &result_.qd, &result_.q_measured, &result_.qd_measured,
                               &result_.tau, &result_.tau_measured, &result_.tau_ext})
      m->setZero(n, N + 1);
    result_.r_discrete.assign(discrete_.size(), Eigen::MatrixXd::Zero(n, N + 1));
    result_.r_continuous.assign(continuous_.size(), Eigen::MatrixXd::Zero(n, N + 1));
  }
  initial_step_ = 0.01 * T_;
  if (cvode_mode_) init_cvode(0.0);

  result_.ok = true;
  double t_now = 0.0;
  const double t_end = static_cast<double>(N) * T_;
  // An event this close to a sample is applied at that sample (apply_events_up_to).
  auto snap_to_sample = [&](double t) {
    const double nearest = std::round(t / T_) * T_;
    return std::abs(t - nearest) <= kEventSnap ? nearest : t;
  };
  try {
    for (long k = 0; k <= N; ++k) {
      const double t_k = static_cast<double>(k) * T_;
      bool changed = false;
      if (apply_events_up_to(t_k) && k > 0) {
        result_.discontinuities.push_back(t_now);
        jac_valid_ = false;
        changed = true;
      }
      sample(k, t_k);
      ++result_.counts.samples;
      if (k == N) break;
      // The ZOH torque (and maybe an event) changed at t_k: restart BDF there. A continuous
      // controller: only an event is a discontinuity.
      current_sample_ = k;
      if (cvode_mode_ && k > 0 && (changed || !continuous_control_)) reinit(t_now);
      const double t_next = static_cast<double>(k + 1) * T_;
      if (!cvode_mode_) {
        const double h = T_ / p_.rk4_substeps;
        for (int s = 0; s < p_.rk4_substeps; ++s) rk4_step(t_k + s * h, h);
        if (!y_state_.allFinite()) {
          result_.ok = false;
          result_.message = fail("the RK4 plant diverged", t_next);
          break;
        }
        t_now = t_next;
        continue;
      }
      while (t_now < t_next) {
        double t_stop = t_next;
        bool at_event = false;
        if (next_event_ < events_.size() && events_[next_event_].time < t_next - kEventSnap) {
          t_stop = events_[next_event_].time;
          at_event = true;
        } else if (continuous_control_) {
          // Run on to the next discontinuity (an event applied at a sample: that sample);
          // the samples in between come from CVODE's interpolation.
          t_stop = t_end;
          if (next_event_ < events_.size())
            t_stop = std::min(t_end, snap_to_sample(events_[next_event_].time));
        }
        CVodeSetStopTime(cvode_, t_stop);
        realtype t_ret = t_now;
        const int flag = CVode(cvode_, std::min(t_stop, t_next), y_, &t_ret, CV_NORMAL);
        if (flag < 0) {
          result_.ok = false;
          char* name = CVodeGetReturnFlagName(flag);  // malloc'ed by SUNDIALS
          result_.message = fail(std::string("CVODE failed: ") + (name ? name : "?"), t_ret);
          std::free(name);
          break;
        }
        t_now = t_ret;
        if (flag == CV_ROOT_RETURN) {
          std::vector<int> found(contacts_.size(), 0);
          CVodeGetRootInfo(cvode_, found.data());
          for (size_t c = 0; c < contacts_.size(); ++c) {
            if (found[c] > 0) in_contact_[c] = obstacle_present_[c];
            if (found[c] < 0) in_contact_[c] = 0;
          }
          ++result_.counts.roots;
          reinit(t_now);
          result_.discontinuities.push_back(t_now);
          jac_valid_ = false;
          continue;
        }
        if (at_event && t_now >= t_stop) {
          t_now = t_stop;
          apply_events_up_to(t_stop);
          reinit(t_now);
          result_.discontinuities.push_back(t_now);
          jac_valid_ = false;
        }
      }
      if (!result_.ok) break;
      t_now = t_next;
      if (!N_VGetArrayPointer(y_) ||
          !Eigen::Map<const Eigen::VectorXd>(N_VGetArrayPointer(y_), size_).allFinite()) {
        result_.ok = false;
        result_.message = fail("the state is not finite", t_now);
        break;
      }
    }
  } catch (const Error& e) {
    result_.ok = false;
    result_.message = e.what();
  }
  if (cvode_mode_ && cvode_) harvest_counts();
  result_.wall_time_s =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - wall0).count();
  result_.real_time_factor =
      result_.wall_time_s > 0 ? result_.simulated_time_s / result_.wall_time_s : 0.0;
  result_.observer_update_ns = updates_ > 0 ? update_ns_ / static_cast<double>(updates_) : 0.0;
  return std::move(result_);
}

}  // namespace

ObserverSimulationResult simulate_observers(const RigidBodyModel& plant,
                                            const RigidBodyModel& nominal,
                                            const ObserverSimulationParameters& parameters,
                                            const ObserverSampleCallback& on_sample) {
  Simulation simulation(plant, nominal, parameters, on_sample);
  return simulation.run();
}

}  // namespace trajcal
