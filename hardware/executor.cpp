#include "hardware/executor.hpp"

#include <sched.h>
#include <sys/mman.h>
#include <sys/prctl.h>
#include <time.h>

#include <algorithm>
#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <optional>

#include "hardware/candump_log.hpp"
#include "hardware/simulated_drives.hpp"
#include "problems/error.hpp"
#include "problems/text_files.hpp"
#include "solvers/momentum_observer.hpp"

namespace trajcal::can {

const char* stop_reason_name(StopReason reason) {
  switch (reason) {
    case StopReason::Finished: return "finished";
    case StopReason::PlanRejected: return "plan-rejected";
    case StopReason::BusBudget: return "bus-budget";
    case StopReason::BringUpFailed: return "bring-up-failed";
    case StopReason::StartTooFar: return "start-too-far";
    case StopReason::FollowingError: return "following-error";
    case StopReason::FeedbackTimeout: return "feedback-timeout";
    case StopReason::HeartbeatLost: return "heartbeat-lost";
    case StopReason::DriveFault: return "drive-fault";
    case StopReason::BusError: return "bus-error";
    case StopReason::Collision: return "collision";
    case StopReason::OperatorStop: return "operator-stop";
    case StopReason::LogFull: return "log-full";
  }
  return "unknown";
}

// --- plan loading and validation ---------------------------------------------------------------

RawPlan load_plan_csv(const std::string& path, const std::vector<std::string>& joint_names) {
  std::ifstream in(path);
  if (!in) throw Error(path + ": cannot open plan file");
  std::string line;
  int line_no = 0;
  std::vector<std::string> header;
  while (std::getline(in, line)) {
    ++line_no;
    const std::string s = trim_blanks(line);
    if (s.empty() || s[0] == '#') continue;
    header = split_csv_line(s);
    break;
  }
  if (header.empty()) throw Error(path + ": empty plan file (expected a header `t,<joints>`)");
  for (auto& h : header) h = trim_blanks(h);
  if (header[0] != "t")
    throw Error(path + ":" + std::to_string(line_no) + ": first column must be `t`, found `" +
                header[0] + "`");
  RawPlan plan;
  std::vector<int> columns;
  bool by_name = !joint_names.empty();
  for (const auto& name : joint_names) {
    auto it = std::find(header.begin() + 1, header.end(), name);
    if (it == header.end()) {
      by_name = false;
      break;
    }
    columns.push_back(static_cast<int>(it - header.begin()));
  }
  if (by_name) {
    plan.joint_names = joint_names;
  } else {
    columns.clear();
    for (std::size_t c = 1; c < header.size(); ++c) {
      columns.push_back(static_cast<int>(c));
      plan.joint_names.push_back(header[c]);
    }
  }
  const std::size_t expected = header.size();
  while (std::getline(in, line)) {
    ++line_no;
    const std::string s = trim_blanks(line);
    if (s.empty() || s[0] == '#') continue;
    const std::vector<std::string> cells = split_csv_line(s);
    const std::string where = path + ":" + std::to_string(line_no);
    if (cells.size() != expected)
      throw Error(where + ": " + std::to_string(cells.size()) + " cells, header has " +
                  std::to_string(expected));
    const auto number = [&](int c) {
      const std::string cell = trim_blanks(cells[c]);
      char* end = nullptr;
      const double v = std::strtod(cell.c_str(), &end);
      if (cell.empty() || end == nullptr || *end != '\0')
        throw Error(where + ": column `" + header[c] + "`: not a number: `" + cell + "`");
      return v;  // NaN / inf parse here; validate_arm_plan refuses them with the sample index
    };
    plan.t.push_back(number(0));
    std::vector<double> q;
    q.reserve(columns.size());
    for (int c : columns) q.push_back(number(c));
    plan.q.push_back(std::move(q));
  }
  if (plan.t.empty()) throw Error(path + ": plan has no samples");
  return plan;
}

namespace {

std::string fmt(double v, int precision = 6) {
  char b[40];
  std::snprintf(b, sizeof b, "%.*g", precision, v);
  return b;
}

// Cubic Hermite with central-difference (Catmull-Rom style, non-uniform) tangents.
std::vector<std::vector<double>> resample(const RawPlan& raw, double dt) {
  const int m = static_cast<int>(raw.t.size());
  const int n = static_cast<int>(raw.q[0].size());
  const double t0 = raw.t.front(), duration = raw.t.back() - t0;
  const int samples = static_cast<int>(std::floor(duration / dt + 1e-9)) + 1;
  const auto tangent = [&](int k, int j) {
    if (m == 1) return 0.0;
    const int a = std::max(0, k - 1), b = std::min(m - 1, k + 1);
    return (raw.q[b][j] - raw.q[a][j]) / (raw.t[b] - raw.t[a]);
  };
  std::vector<std::vector<double>> out(samples, std::vector<double>(n));
  int seg = 0;
  for (int s = 0; s < samples; ++s) {
    const double t = t0 + s * dt;
    while (seg + 1 < m - 1 && raw.t[seg + 1] <= t) ++seg;
    if (m == 1) {
      out[s] = raw.q[0];
      continue;
    }
    const double h = raw.t[seg + 1] - raw.t[seg];
    const double u = std::clamp((t - raw.t[seg]) / h, 0.0, 1.0);
    const double h00 = 2 * u * u * u - 3 * u * u + 1, h10 = u * u * u - 2 * u * u + u;
    const double h01 = -2 * u * u * u + 3 * u * u, h11 = u * u * u - u * u;
    for (int j = 0; j < n; ++j)
      out[s][j] = h00 * raw.q[seg][j] + h10 * h * tangent(seg, j) + h01 * raw.q[seg + 1][j] +
                  h11 * h * tangent(seg + 1, j);
  }
  return out;
}

}  // namespace

ArmPlan validate_arm_plan(const RawPlan& raw, const ArmLimits& limits, double sample_period) {
  const int n = static_cast<int>(limits.joint_names.size());
  if (!(sample_period > 0) || !std::isfinite(sample_period))
    throw Error("executor: sample period must be > 0");
  if (raw.q.empty() || raw.t.size() != raw.q.size()) throw Error("plan: no samples");
  const int width = static_cast<int>(raw.q[0].size());
  if (width != n) {
    std::string names;
    for (const auto& name : limits.joint_names) names += (names.empty() ? "" : " ") + name;
    throw Error("plan: " + std::to_string(width) + " joint columns, the chain has " +
                std::to_string(n) + " joints (" + names + ")");
  }
  const auto joint = [&](int j) { return "joint " + limits.joint_names[j]; };
  for (std::size_t k = 0; k < raw.t.size(); ++k) {
    const std::string where = "plan: sample " + std::to_string(k);
    if (!std::isfinite(raw.t[k])) throw Error(where + ": time is not finite");
    if (static_cast<int>(raw.q[k].size()) != n)
      throw Error(where + ": " + std::to_string(raw.q[k].size()) + " values, expected " +
                  std::to_string(n));
    for (int j = 0; j < n; ++j)
      if (!std::isfinite(raw.q[k][j]))
        throw Error(where + " (t = " + fmt(raw.t[k]) + " s), " + joint(j) +
                    ": value is not finite");
    if (k > 0 && !(raw.t[k] > raw.t[k - 1]))
      throw Error(where + " (t = " + fmt(raw.t[k]) + " s): time does not increase (previous " +
                  fmt(raw.t[k - 1]) + " s)");
  }
  bool uniform = true;
  for (std::size_t k = 1; k < raw.t.size() && uniform; ++k)
    uniform = std::abs((raw.t[k] - raw.t[k - 1]) - sample_period) <= 1e-6 * sample_period + 1e-9;
  ArmPlan plan;
  plan.joint_names = limits.joint_names;
  plan.sample_period = sample_period;
  plan.q = uniform ? raw.q : resample(raw, sample_period);
  const double dt = sample_period;
  const auto at = [&](int k) {
    return " (t = " + fmt(k * dt) + " s" + (uniform ? "" : " after resampling") + ")";
  };
  const auto limit = [](const std::vector<double>& v, int j, double fallback) {
    return j < static_cast<int>(v.size()) ? v[j] : fallback;
  };
  const double inf = std::numeric_limits<double>::infinity();
  for (int k = 0; k < plan.samples(); ++k) {
    const std::string where = "plan: sample " + std::to_string(k) + at(k) + ", ";
    for (int j = 0; j < n; ++j) {
      const double q = plan.q[k][j];
      const double lo = limit(limits.lower, j, -inf), hi = limit(limits.upper, j, inf);
      if (q < lo - 1e-9 || q > hi + 1e-9)
        throw Error(where + joint(j) + ": position " + fmt(q) + " rad outside the limits [" +
                    fmt(lo) + ", " + fmt(hi) + "]");
      if (k == 0) continue;
      const double step = plan.q[k][j] - plan.q[k - 1][j];
      if (limits.max_step > 0 && std::abs(step) > limits.max_step)
        throw Error(where + joint(j) + ": step " + fmt(step) + " rad in one sample exceeds " +
                    fmt(limits.max_step) + " rad (discontinuous plan)");
      const double v = step / dt, vmax = limit(limits.velocity, j, inf);
      if (std::abs(v) > vmax * (1 + 1e-6) + 1e-9)
        throw Error(where + joint(j) + ": velocity " + fmt(v) + " rad/s exceeds the limit " +
                    fmt(vmax) + " rad/s");
      if (k < 2) continue;
      const double a = (plan.q[k][j] - 2 * plan.q[k - 1][j] + plan.q[k - 2][j]) / (dt * dt);
      const double amax = limit(limits.acceleration, j, inf);
      if (std::abs(a) > amax * (1 + 1e-6) + 1e-9)
        throw Error(where + joint(j) + ": acceleration " + fmt(a) + " rad/s^2 exceeds the limit " +
                    fmt(amax) + " rad/s^2");
    }
  }
  return plan;
}

// --- the executor ------------------------------------------------------------------------------

namespace {

enum class Phase { BringUp, Approach, Plan, Hold, Ramp, QuickStop, Disable };
const char* phase_name(int phase) {
  static const char* names[] = {"bring-up", "approach",   "plan",   "hold",
                                "ramp",     "quick-stop", "disable"};
  return phase >= 0 && phase < 7 ? names[phase] : "?";
}

// Frames the simulated drives emit go onto their bus endpoint.
struct SimSink : FrameSink {
  Transport* endpoint = nullptr;
  void emit(const Frame& frame) override { endpoint->send(frame); }
};

}  // namespace

// --- CyclePacer ---------------------------------------------------------------------------------

Percentiles percentiles(std::vector<float> v) {
  Percentiles p;
  if (v.empty()) return p;
  double sum = 0;
  for (float x : v) sum += x;
  p.mean = sum / v.size();
  std::sort(v.begin(), v.end());
  p.p50 = v[v.size() / 2];
  p.p99 = v[std::min(v.size() - 1, static_cast<std::size_t>(std::ceil(0.99 * v.size())) - 1)];
  p.max = v.back();
  return p;
}

namespace {

long long monotonic_ns() {
  timespec ts;
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return static_cast<long long>(ts.tv_sec) * 1000000000LL + ts.tv_nsec;
}

// Touches `bytes` of stack below the caller (64 KiB per frame), so that the loop's deeper calls
// find their stack pages present (and, after mlockall, locked).
__attribute__((noinline)) void prefault_stack(long bytes) {
  constexpr long kChunk = 64 * 1024;
  unsigned char chunk[kChunk];
  std::memset(chunk, 0, sizeof chunk);
  asm volatile("" : : "r"(chunk) : "memory");  // the stores are kept
  if (bytes > kChunk) prefault_stack(bytes - kChunk);
}

inline void cpu_relax() {
#if defined(__x86_64__) || defined(__i386__)
  __builtin_ia32_pause();
#endif
}

}  // namespace

CyclePacer::CyclePacer(double period, bool realtime, const RealtimeOptions& options, long capacity)
    : period_ns_(std::llround(period * 1e9)), spin_ns_(std::llround(options.spin * 1e9)) {
  if (!(period > 0)) throw Error("cycle pacer: period must be > 0");
  if (!(options.spin >= 0 && options.spin < period))
    throw Error("cycle pacer: spin must be in [0, period), got " + fmt(options.spin) + " s");
  if (options.priority < 1 || options.priority > 99)
    throw Error("cycle pacer: SCHED_FIFO priority must be in 1..99, got " +
                std::to_string(options.priority));
  if (options.prefault_stack < 0 || options.prefault_stack > (4L << 20))
    throw Error("cycle pacer: prefault_stack must be in 0..4 MiB");
  capacity = std::max(1L, capacity);
  // Allocated and touched here: recording a cycle never faults a page in.
  late_us_.resize(static_cast<std::size_t>(capacity));
  work_us_.resize(static_cast<std::size_t>(capacity));
  late_us_.clear();
  work_us_.clear();
  const auto add_note = [this](const std::string& text) {
    note_ += (note_.empty() ? "" : "; ") + text;
  };
  // The default 50 us timer slack of normal threads would show up as period error.
  const int slack = prctl(PR_GET_TIMERSLACK, 0UL, 0UL, 0UL, 0UL);
  if (slack >= 0) {
    old_slack_ = static_cast<unsigned long>(slack);
    slack_set_ = prctl(PR_SET_TIMERSLACK, 1UL, 0UL, 0UL, 0UL) == 0;
  }
  if (!realtime) {
    note_ = "real-time scheduling not requested";
    return;
  }
  old_policy_ = sched_getscheduler(0);
  sched_param old_param{};
  sched_getparam(0, &old_param);
  old_priority_ = old_param.sched_priority;
  if (options.cpu >= 0) {
    cpu_set_t old_set;
    CPU_ZERO(&old_set);
    if (sched_getaffinity(0, sizeof old_set, &old_set) == 0) {
      cpu_set_t set;
      CPU_ZERO(&set);
      if (options.cpu < CPU_SETSIZE) CPU_SET(options.cpu, &set);
      if (options.cpu < CPU_SETSIZE && sched_setaffinity(0, sizeof set, &set) == 0) {
        const auto* bytes = reinterpret_cast<const unsigned char*>(&old_set);
        old_affinity_.assign(bytes, bytes + sizeof old_set);
        pinned_cpu_ = options.cpu;
      } else {
        add_note("CPU " + std::to_string(options.cpu) + " affinity not granted (" +
                 std::strerror(errno) + ")");
      }
    }
  }
  sched_param sp{};
  sp.sched_priority = options.priority;
  if (sched_setscheduler(0, SCHED_FIFO, &sp) == 0)
    fifo_ = true;
  else
    add_note(std::string("SCHED_FIFO not granted (") + std::strerror(errno) + ")");
  if (options.lock_memory) {
    if (mlockall(MCL_CURRENT | MCL_FUTURE) == 0)
      locked_ = true;
    else
      add_note(std::string("mlockall not granted (") + std::strerror(errno) + ")");
  }
  prefault_stack(options.prefault_stack);
}

CyclePacer::~CyclePacer() {
  if (locked_) munlockall();
  if (fifo_) {
    sched_param sp{};
    sp.sched_priority = old_priority_;
    sched_setscheduler(0, old_policy_, &sp);
  }
  if (!old_affinity_.empty()) {
    cpu_set_t set;
    std::memcpy(&set, old_affinity_.data(), sizeof set);
    sched_setaffinity(0, sizeof set, &set);
  }
  if (slack_set_) prctl(PR_SET_TIMERSLACK, old_slack_, 0UL, 0UL, 0UL);
}

void CyclePacer::start(double first_deadline) {
  deadline_ns_ = std::llround(first_deadline * 1e9);
}

double CyclePacer::wait(bool paced) {
  paced_ = paced;
  if (paced) {
    const long long wake = deadline_ns_ - spin_ns_;
    timespec ts;
    ts.tv_sec = static_cast<time_t>(wake / 1000000000LL);
    ts.tv_nsec = static_cast<long>(wake % 1000000000LL);
    while (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &ts, nullptr) == EINTR) {
    }
    start_ns_ = monotonic_ns();
    if (spin_ns_ > 0 && start_ns_ < deadline_ns_) {
      const long long spin_from = start_ns_;
      while ((start_ns_ = monotonic_ns()) < deadline_ns_) cpu_relax();
      spin_sum_us_ += (start_ns_ - spin_from) * 1e-3;
    }
    late_ = std::max(0LL, start_ns_ - deadline_ns_) * 1e-9;
  } else {
    start_ns_ = monotonic_ns();
    late_ = 0.0;
  }
  return start_ns_ * 1e-9;
}

double CyclePacer::end_cycle(double excluded) {
  const long long end = monotonic_ns();
  const double work = std::max(0.0, (end - start_ns_) * 1e-9 - excluded);
  if (paced_ && end > deadline_ns_ + period_ns_) ++misses_;
  if (late_us_.size() < late_us_.capacity()) {
    late_us_.push_back(paced_ ? static_cast<float>(late_ * 1e6) : 0.0f);
    work_us_.push_back(static_cast<float>(work * 1e6));
  }
  deadline_ns_ += period_ns_;
  return work;
}

TransportStatus send_frames(Transport& transport, const Frame* frames, int count,
                            CandumpWriter* candump, double t) {
  TransportStatus failure = TransportStatus::Ok;
  for (int i = 0; i < count; ++i) {
    const TransportStatus status = transport.send(frames[i]);
    if (status == TransportStatus::Ok) {
      if (candump) candump->write(frames[i], static_cast<std::int64_t>(std::llround(t * 1e6)));
    } else if (status != TransportStatus::WouldBlock && failure == TransportStatus::Ok) {
      failure = status;
    }
  }
  return failure;
}

CycleTiming CyclePacer::timing() const {
  CycleTiming t;
  t.cycles = static_cast<long>(late_us_.size());
  t.deadline_misses = misses_;
  const Percentiles late = percentiles(late_us_), work = percentiles(work_us_);
  t.period_error_p50_us = late.p50;
  t.period_error_p99_us = late.p99;
  t.period_error_max_us = late.max;
  t.period_error_mean_us = late.mean;
  t.work_mean_us = work.mean;
  t.work_p99_us = work.p99;
  t.work_max_us = work.max;
  t.spin_mean_us = t.cycles > 0 ? spin_sum_us_ / t.cycles : 0.0;
  return t;
}

ArmExecutor::ArmExecutor(ArmExecutorParameters parameters) : p_(std::move(parameters)) {
  const int n = static_cast<int>(p_.limits.joint_names.size());
  if (n == 0) throw Error("executor: no joints");
  if (!p_.node_ids.empty() && static_cast<int>(p_.node_ids.size()) != n)
    throw Error("executor: " + std::to_string(p_.node_ids.size()) + " node ids for " +
                std::to_string(n) + " joints");
  if (!p_.counts_per_radian.empty() && static_cast<int>(p_.counts_per_radian.size()) != n)
    throw Error("executor: counts_per_radian has " + std::to_string(p_.counts_per_radian.size()) +
                " entries for " + std::to_string(n) + " joints");
  if (p_.feedback_lag_cycles < 0 || p_.feedback_lag_cycles > 15)
    throw Error("executor: feedback_lag_cycles must be in 0..15");
  if (!(p_.stop_deceleration > 0)) throw Error("executor: stop deceleration must be > 0");
  if (!(p_.following_error_limit > 0)) throw Error("executor: following error limit must be > 0");
  if (!(p_.sample_period > 0)) throw Error("executor: sample period must be > 0");
  if (p_.node_ids.empty())
    for (int i = 0; i < n; ++i) p_.node_ids.push_back(i + 1);
  if (p_.counts_per_radian.empty())
    p_.counts_per_radian.assign(n, Cia402JointConfig::kDefaultCountsPerRadian);
  if (p_.observer_model && p_.observer_model->dof() != n)
    throw Error("executor: observer model has " + std::to_string(p_.observer_model->dof()) +
                " joints, the plan " + std::to_string(n));
  if (!p_.gear_ratios.empty() && static_cast<int>(p_.gear_ratios.size()) != n)
    throw Error("executor: gear_ratios has " + std::to_string(p_.gear_ratios.size()) +
                " entries for " + std::to_string(n) + " joints");
  if (!(p_.observer_gain > 0)) throw Error("executor: observer gain must be > 0");
  p_.master.joints.clear();
  for (int i = 0; i < n; ++i) {
    p_.master.joints.emplace_back(p_.limits.joint_names[i], p_.node_ids[i], p_.counts_per_radian[i],
                                  0.0 /* our own monitor */);
    p_.master.joints.back().torque_feedback = p_.torque_feedback;
    if (!p_.gear_ratios.empty()) p_.master.joints.back().gear_ratio = p_.gear_ratios[i];
  }
  p_.master.feedback_timeout = p_.feedback_timeout;
  p_.master.validate();
}

ArmExecutorResult ArmExecutor::run(const RawPlan& raw) {
  ArmPlan plan;
  try {
    plan = validate_arm_plan(raw, p_.limits, p_.sample_period);
  } catch (const Error& e) {
    ArmExecutorResult result;
    result.reason = StopReason::PlanRejected;
    result.message = e.what();
    result.final_state = cia402_master_state_name(Cia402MasterState::Idle);
    if (!p_.log_dir.empty()) {
      std::filesystem::create_directories(p_.log_dir);
      result.log_csv = (std::filesystem::path(p_.log_dir) / "execute.csv").string();
      write_file_atomically(
          result.log_csv,
          "# trajcal execute log\n# stop_reason: " + std::string(stop_reason_name(result.reason)) +
              "\n# message: " + result.message + "\n# cycles: 0\n# end: plan-rejected\n");
    }
    return result;
  }
  return run(plan);
}

ArmExecutorResult ArmExecutor::run(const ArmPlan& plan) {
  const int n = static_cast<int>(p_.limits.joint_names.size());
  const double dt = p_.sample_period;
  ArmExecutorResult result;
  if (plan.samples() == 0 || static_cast<int>(plan.q[0].size()) != n)
    throw Error("executor: the plan does not match the joints");
  const bool sim = p_.bus == "sim";
  const SimulatedFaults& faults = p_.sim.faults;

  // --- bus and (for sim) drives ---------------------------------------------------------------
  std::shared_ptr<VirtualBus> bus;
  std::unique_ptr<Transport> transport, drive_endpoint;
  std::vector<std::unique_ptr<SimulatedCia402Drive>> drives;
  SimSink sink;
  std::shared_ptr<const RigidBodyModel> arm;  // the arm the simulated drives carry, if any
  std::optional<RigidBodyData> arm_data;
  std::vector<double> arm_inertia;  // [kg m^2] D_ii(q0), the drives' load inertia
  if (sim) {
    bus = p_.sim.bus;
    if (!bus) {
      VirtualBus::Options options;
      options.bitrate = p_.bitrate;
      bus = std::make_shared<VirtualBus>("exec-sim", options);
    }
    transport = bus->open_endpoint("host");
    drive_endpoint = bus->open_endpoint("drives");
    if (p_.sim.carry_arm) arm = p_.sim.arm_model ? p_.sim.arm_model : p_.observer_model;
    if (arm && arm->dof() != n)
      throw Error("executor: the simulated arm model has " + std::to_string(arm->dof()) +
                  " joints, the plan " + std::to_string(n));
    Eigen::VectorXd q0(n);
    for (int i = 0; i < n; ++i)
      q0[i] = i < static_cast<int>(p_.sim.initial_positions.size()) ? p_.sim.initial_positions[i]
                                                                    : plan.q[0][i];
    arm_inertia.assign(n, p_.sim.load_inertia);
    if (arm) {
      arm_data.emplace(*arm);
      Eigen::MatrixXd D(n, n);
      mass_matrix(*arm, *arm_data, q0, D);
      for (int i = 0; i < n; ++i) arm_inertia[i] = D(i, i);
    }
    for (int i = 0; i < n; ++i) {
      SimulatedCia402DriveConfig c;
      c.node_id = p_.node_ids[i];
      c.counts_per_radian = p_.counts_per_radian[i];
      c.motor = p_.sim.motor;
      c.load_inertia = arm_inertia[i];
      c.sync_period = dt;
      c.initial_position = q0[i];
      c.holding_brake = arm != nullptr;  // a carried arm would fall while disabled
      drives.push_back(std::make_unique<SimulatedCia402Drive>(c));
      if (i == faults.drive_fault_joint) drives.back()->inject_fault_at(faults.drive_fault_time);
      if (i == faults.drop_feedback_joint)
        drives.back()->drop_output_from(faults.drop_feedback_time);
      if (i == faults.delay_feedback_joint)
        drives.back()->delay_feedback_cycles(faults.delay_feedback_cycles);
      if (i == faults.collision_joint)
        drives.back()->apply_external_torque(
            faults.collision_time, faults.collision_torque,
            faults.collision_duration >= 1e300 ? 1e300
                                               : faults.collision_time + faults.collision_duration);
    }
    sink.endpoint = drive_endpoint.get();
  } else {
    transport = open_transport(p_.bus, p_.bitrate);
  }
  Cia402Master master(p_.master);

  // --- logs, preallocated ---------------------------------------------------------------------
  std::optional<CandumpWriter> candump;
  if (!p_.log_dir.empty()) {
    std::filesystem::create_directories(p_.log_dir);
    result.log_csv = (std::filesystem::path(p_.log_dir) / "execute.csv").string();
    if (p_.candump) {
      result.candump_log = (std::filesystem::path(p_.log_dir) / "execute.candump.log").string();
      candump.emplace(result.candump_log, sim ? "vcan0" : "can0");
    }
  }
  // The controlled stop lasts at most v_max / stop_deceleration + stop_timeout.
  double vmax_all = 0.1;
  for (int j = 0; j < n; ++j)
    if (j < static_cast<int>(p_.limits.velocity.size()) && std::isfinite(p_.limits.velocity[j]))
      vmax_all = std::max(vmax_all, p_.limits.velocity[j]);
  // An approach move longer than 60 s is refused (StartTooFar).
  const long approach_cap = static_cast<long>(60.0 / dt);
  const long capacity =
      static_cast<long>(p_.bring_up_timeout / dt) + approach_cap + plan.samples() + 200 +
      static_cast<long>((vmax_all / p_.stop_deceleration + p_.stop_timeout + 0.5) / dt);
  constexpr int kJointColumns = 9;  // cmd pos vel statusword state ferr residual current torque
  const int cols = 4 + kJointColumns * n;
  std::vector<double> log;
  // Touched here (resize, then clear keeps the capacity): the rows never fault a page in, even
  // when mlockall is not granted.
  log.resize(static_cast<std::size_t>(capacity) * cols);
  log.clear();

  // --- observer -------------------------------------------------------------------------------
  // Two configurations of the same first-order observer: "measured" (the drives' torque
  // actual, friction compensated with the model's friction) and "model" (inverse dynamics of
  // the commanded acceleration, no friction on either side); which one runs is decided when
  // streaming starts, from what the bring-up mapped (master.torque_feedback()).
  std::optional<MomentumObserver> observer_measured, observer_model_torque;
  MomentumObserver* observer = nullptr;
  std::optional<RigidBodyData> dyn_data;
  if (p_.observer_model) {
    MomentumObserverParameters op =
        default_momentum_observer_parameters(MomentumObserverKind::FirstOrder);
    op.gain_k = Eigen::VectorXd::Constant(1, p_.observer_gain);
    op.friction_compensation = true;
    if (p_.torque_feedback) observer_measured.emplace(*p_.observer_model, op);
    op.friction_compensation = false;
    observer_model_torque.emplace(*p_.observer_model, op);
    dyn_data.emplace(*p_.observer_model);
    result.observer_enabled = true;
    result.observer_note = "first-order momentum observer, K = " + fmt(p_.observer_gain) + "/s";
  } else {
    result.observer_note = "collision observer disabled: no inertial model";
  }
  std::vector<double> threshold(n, 10.0);
  for (int j = 0; j < n && !p_.observer_threshold.empty(); ++j)
    threshold[j] =
        p_.observer_threshold[std::min<std::size_t>(j, p_.observer_threshold.size() - 1)];
  result.observer_threshold = threshold;
  bool observer_measured_torque = false;
  Eigen::VectorXd oq(n), oqd(n), oqdd(n), otau(n);
  bool observer_started = false;
  // The simulated arm's state (true, not measured) for the coupling torques.
  Eigen::VectorXd aq(n), aqd(n), aqdd(n), atau(n);

  // --- real-time (SCHED_FIFO, affinity, mlockall, timer slack; restored when `pacer` ends) ----
  std::optional<CyclePacer> pacer_storage;
  pacer_storage.emplace(dt, p_.realtime, p_.realtime_options, capacity);
  CyclePacer& pacer = *pacer_storage;
  record_realtime_state(pacer, result);

  // --- loop state (all sized here) ------------------------------------------------------------
  std::vector<double> cmd(n), cmd_prev(n), cmd_prev2(n), vel(n), start(n), delta(n);
  constexpr int kHistory = 16;
  std::vector<double> history(kHistory * n);
  long history_count = 0;
  Phase phase = Phase::BringUp;
  StopReason reason = StopReason::Finished;
  const char* reason_text = nullptr;  // static texts in the loop; details composed after it
  int reason_joint = -1;
  double reason_value = 0.0;
  bool stopping = false;
  long k_plan = 0, hold_cycles = 0, phase_cycles = 0, quiet_cycles = 0;
  long approach_samples = 0;
  double phase_start = 0.0;
  bool bus_failed = false, bus_off = false;
  Frame out[256];
  double t_now = 0.0;

  const auto trigger = [&](StopReason r, const char* text, int joint, double value) {
    if (stopping) return;
    stopping = true;
    reason = r;
    reason_text = text;
    reason_joint = joint;
    reason_value = value;
    result.stop_time = t_now;
  };

  pacer.start(monotonic_time_s() + 2 * dt);
  const bool paced = p_.sim.paced || !sim;
  double sim_step_sum = 0.0;
  long cycle = 0;
  bool done = false;
  const double t_begin =
      sim ? 0.0 : monotonic_time_s();  // master time: simulated, or CLOCK_MONOTONIC
  master.bring_up(t_begin);
  while (!done) {
    const double woke = pacer.wait(paced);  // period error: taken here, before any work
    const double t = sim ? cycle * dt : woke;
    t_now = t - t_begin;

    // Receive.
    Frame frame;
    TransportStatus rs;
    while ((rs = transport->receive(frame, 0.0)) == TransportStatus::Ok) {
      master.on_frame(frame);
      if (candump) candump->write(frame, static_cast<std::int64_t>(std::llround(t * 1e6)));
    }
    if (rs == TransportStatus::BusOff || rs == TransportStatus::Closed ||
        rs == TransportStatus::Error) {
      bus_failed = true;
      bus_off = bus_off || rs == TransportStatus::BusOff;
      trigger(StopReason::BusError, rs == TransportStatus::BusOff ? "bus-off" : "transport error",
              -1, 0);
    }
    if (p_.stop_flag && p_.stop_flag->load(std::memory_order_relaxed))
      trigger(StopReason::OperatorStop, "operator stop", -1, 0);

    // Master faults.
    const Cia402MasterState ms = master.state();
    if (ms == Cia402MasterState::Fault) {
      switch (master.fault()) {
        case Cia402Fault::DriveFault:
        case Cia402Fault::DriveLeftOperation: trigger(StopReason::DriveFault, "", -1, 0); break;
        case Cia402Fault::FeedbackTimeout: trigger(StopReason::FeedbackTimeout, "", -1, 0); break;
        case Cia402Fault::HeartbeatLost:
        case Cia402Fault::NmtStateLost: trigger(StopReason::HeartbeatLost, "", -1, 0); break;
        default: trigger(StopReason::BringUpFailed, "", -1, 0); break;
      }
    }

    // Feedback into the monitors (streaming phases only).
    const bool streaming = phase == Phase::Approach || phase == Phase::Plan || phase == Phase::Hold;
    double max_ferr = 0.0;
    for (int j = 0; j < n; ++j) {
      const Cia402JointFeedback& fb = master.joint(j);
      double ferr = 0.0;
      if (streaming && history_count > p_.feedback_lag_cycles) {
        const long idx = (history_count - 1 - p_.feedback_lag_cycles) % kHistory;
        ferr = fb.position - history[idx * n + j];
        if (std::abs(ferr) > p_.following_error_limit)
          trigger(StopReason::FollowingError, "following error", j, ferr);
      }
      max_ferr = std::max(max_ferr, std::abs(ferr));
      oq[j] = fb.position;
      oqd[j] = fb.velocity;
    }
    result.max_following_error = std::max(result.max_following_error, max_ferr);
    if (observer_model_torque && streaming && history_count >= p_.feedback_lag_cycles + 3) {
      if (!observer_started) {
        observer_measured_torque = observer_measured.has_value() && master.torque_feedback();
        observer = observer_measured_torque ? &*observer_measured : &*observer_model_torque;
      }
      if (observer_measured_torque) {
        // The drives' torque actual (k_t x measured current, motor side) x gear ratio.
        for (int j = 0; j < n; ++j) otau[j] = master.joint(j).joint_torque;
      } else {
        // Commanded acceleration of the set-point the measurement corresponds to (lagged).
        const long h0 = history_count - 1 - p_.feedback_lag_cycles;
        const double* c0 = &history[(h0 % kHistory) * n];
        const double* c1 = &history[((h0 - 1) % kHistory) * n];
        const double* c2 = &history[((h0 - 2) % kHistory) * n];
        for (int j = 0; j < n; ++j) oqdd[j] = (c0[j] - 2 * c1[j] + c2[j]) / (dt * dt);
        inverse_dynamics(*p_.observer_model, *dyn_data, oq, oqd, oqdd, otau);
      }
      if (!observer_started) {
        observer->reset(oq, oqd, otau);
        observer_started = true;
      } else {
        const Eigen::VectorXd& r = observer->update(oq, oqd, otau, dt);
        int worst = -1;
        double worst_ratio = 0.0;
        for (int j = 0; j < n; ++j) {
          const double ratio = std::abs(r[j]) / threshold[j];
          if (ratio > worst_ratio) worst_ratio = ratio, worst = j;
        }
        result.max_observer_ratio = std::max(result.max_observer_ratio, worst_ratio);
        if (worst_ratio > 1.0) trigger(StopReason::Collision, "collision", worst, r[worst]);
      }
    }

    // Phase machine: next set-points.
    if (stopping && phase != Phase::Ramp && phase != Phase::QuickStop && phase != Phase::Disable) {
      if (master.state() == Cia402MasterState::Running && !bus_failed && phase != Phase::BringUp) {
        phase = Phase::Ramp;
      } else {
        if (master.state() != Cia402MasterState::Fault) master.quick_stop();
        phase = Phase::QuickStop;
      }
      phase_start = t;
    }
    switch (phase) {
      case Phase::BringUp:
        if (master.state() == Cia402MasterState::Running) {
          double far = 0.0, duration = 0.0;
          int far_joint = 0;
          for (int j = 0; j < n; ++j) {
            start[j] = master.joint(j).position;
            delta[j] = plan.q[0][j] - start[j];
            if (std::abs(delta[j]) > far) far = std::abs(delta[j]), far_joint = j;
            const double lo = j < (int)p_.limits.lower.size() ? p_.limits.lower[j] : -1e300;
            const double hi = j < (int)p_.limits.upper.size() ? p_.limits.upper[j] : 1e300;
            if (start[j] < lo - p_.start_tolerance || start[j] > hi + p_.start_tolerance)
              trigger(StopReason::StartTooFar, "measured position outside the joint limits", j,
                      start[j]);
            const double v = p_.approach_speed_fraction *
                             (j < (int)p_.limits.velocity.size() ? p_.limits.velocity[j] : 1.0);
            const double a =
                p_.approach_speed_fraction *
                (j < (int)p_.limits.acceleration.size() ? p_.limits.acceleration[j] : 10.0);
            const double d = std::abs(delta[j]);
            if (std::isfinite(v) && v > 0) duration = std::max(duration, 1.875 * d / v);
            if (std::isfinite(a) && a > 0) duration = std::max(duration, std::sqrt(5.7735 * d / a));
          }
          cmd = start;
          cmd_prev = start;
          cmd_prev2 = start;
          if (stopping) {
            master.quick_stop();
            phase = Phase::QuickStop;
          } else if (far > p_.start_tolerance) {
            if (!p_.allow_approach) {
              trigger(StopReason::StartTooFar, "start too far from the plan's first sample",
                      far_joint, delta[far_joint]);
              master.quick_stop();
              phase = Phase::QuickStop;
            } else {
              approach_samples = std::max<long>(10, static_cast<long>(std::ceil(duration / dt)));
              if (approach_samples > approach_cap) {
                trigger(StopReason::StartTooFar, "approach move would take more than 60 s",
                        far_joint, delta[far_joint]);
                master.quick_stop();
                phase = Phase::QuickStop;
              } else {
                result.approach_duration = approach_samples * dt;
                phase = Phase::Approach;
              }
            }
          } else {
            phase = Phase::Plan;
          }
          phase_start = t;
          phase_cycles = 0;
        } else if (!stopping && t - t_begin > p_.bring_up_timeout) {
          trigger(StopReason::BringUpFailed, "bring-up timeout", -1, 0);
        }
        break;
      case Phase::Approach: {
        ++phase_cycles;
        const double tau = std::min(1.0, static_cast<double>(phase_cycles) / approach_samples);
        const double s = tau * tau * tau * (10 - 15 * tau + 6 * tau * tau);
        for (int j = 0; j < n; ++j) cmd[j] = start[j] + delta[j] * s;
        if (phase_cycles >= approach_samples) phase = Phase::Plan;
        break;
      }
      case Phase::Plan:
        for (int j = 0; j < n; ++j) cmd[j] = plan.q[k_plan][j];
        ++k_plan;
        result.plan_samples_streamed = k_plan;
        if (k_plan >= plan.samples()) phase = Phase::Hold;
        break;
      case Phase::Hold:
        if (++hold_cycles >= 50) {
          master.quick_stop();
          phase = Phase::QuickStop;
          phase_start = t;
        }
        break;
      case Phase::Ramp: {
        bool all_zero = true;
        for (int j = 0; j < n; ++j) {
          const double dv = p_.stop_deceleration * dt;
          double v = vel[j];
          v = std::abs(v) <= dv ? 0.0 : v - std::copysign(dv, v);
          all_zero = all_zero && v == 0.0;
          cmd[j] += v * dt;
          if (j < (int)p_.limits.lower.size()) cmd[j] = std::max(cmd[j], p_.limits.lower[j]);
          if (j < (int)p_.limits.upper.size()) cmd[j] = std::min(cmd[j], p_.limits.upper[j]);
        }
        if (all_zero || master.state() != Cia402MasterState::Running) {
          if (master.state() != Cia402MasterState::Fault) master.quick_stop();
          phase = Phase::QuickStop;
          phase_start = t;
        }
        break;
      }
      case Phase::QuickStop: {
        bool quiet = true;
        for (int j = 0; j < n; ++j) quiet = quiet && std::abs(master.joint(j).velocity) < 1e-3;
        quiet_cycles = quiet ? quiet_cycles + 1 : 0;
        if (master.all_stopped() || quiet_cycles >= 20 || t - phase_start > p_.stop_timeout ||
            bus_failed) {
          master.disable();
          phase = Phase::Disable;
          phase_start = t;
          phase_cycles = 0;
        }
        break;
      }
      case Phase::Disable:
        if (++phase_cycles >= 10) done = true;
        break;
    }
    if (phase == Phase::Approach || phase == Phase::Plan || phase == Phase::Hold ||
        phase == Phase::Ramp) {
      if (master.state() == Cia402MasterState::Running) master.set_targets(cmd.data(), n);
      for (int j = 0; j < n; ++j) history[(history_count % kHistory) * n + j] = cmd[j];
      ++history_count;
      for (int j = 0; j < n; ++j) {
        const double v = (cmd[j] - cmd_prev[j]) / dt;
        if (phase == Phase::Ramp)
          result.max_stop_deceleration =
              std::max(result.max_stop_deceleration, std::abs(v - vel[j]) / dt);
        vel[j] = v;
      }
      cmd_prev2 = cmd_prev;  // same size: no allocation
      cmd_prev = cmd;
    }

    // Send.
    master.update(t);
    const int count = master.poll_outgoing(out, 256);
    const TransportStatus ss =
        send_frames(*transport, out, count, candump ? &*candump : nullptr, t);
    if (ss != TransportStatus::Ok) {
      bus_failed = true;
      bus_off = bus_off || ss == TransportStatus::BusOff;
      trigger(StopReason::BusError, ss == TransportStatus::BusOff ? "bus-off" : "transport error",
              -1, 0);
    }

    // Simulated drives answer within the cycle (lock-step, see the header). Their step is the
    // plant, not the executor: timed apart, excluded from the overhead.
    double sim_step = 0.0;
    if (sim) {
      const double sim_begin = monotonic_time_s();
      if (t >= faults.bus_off_time && !bus->bus_off()) bus->set_bus_off(true);
      Frame in;
      while (drive_endpoint->receive(in, 0.0) == TransportStatus::Ok)
        for (auto& drive : drives) drive->on_frame(in);
      if (arm) {
        // The arm's gravity and velocity-product torques on the drives (see the header):
        // inverse dynamics at zero acceleration of the true simulated state.
        for (int j = 0; j < n; ++j) {
          aq[j] = drives[j]->position();
          aqd[j] = drives[j]->velocity();
        }
        aqdd.setZero();
        inverse_dynamics(*arm, *arm_data, aq, aqd, aqdd, atau);
        for (int j = 0; j < n; ++j) drives[j]->set_external_torque_input(-atau[j]);
      }
      for (auto& drive : drives) drive->step(t, dt, sink);
      if (t >= faults.malformed_from) {
        Frame bad;
        bad.id = canopen::kTpdo1Base + static_cast<std::uint32_t>(p_.node_ids[0]);
        bad.size = 3;
        drive_endpoint->send(bad);
      }
      sim_step = monotonic_time_s() - sim_begin;
      sim_step_sum += sim_step;
    }

    // Log row.
    if (static_cast<long>(log.size()) + cols > static_cast<long>(log.capacity())) {
      trigger(StopReason::LogFull, "log full", -1, 0);
      done = true;
    } else {
      log.push_back(t - t_begin);
      log.push_back(static_cast<double>(phase));
      for (int j = 0; j < n; ++j) {
        const Cia402JointFeedback& fb = master.joint(j);
        const bool has_history = history_count > p_.feedback_lag_cycles;
        log.push_back(cmd[j]);
        log.push_back(fb.position);
        log.push_back(fb.velocity);
        log.push_back(fb.statusword);
        log.push_back(static_cast<double>(fb.state));
        log.push_back(
            has_history && streaming
                ? fb.position -
                      history[((history_count - 1 - p_.feedback_lag_cycles) % kHistory) * n + j]
                : 0.0);
        log.push_back(observer_started ? observer->residual()[j] : 0.0);
        log.push_back(fb.current);
        log.push_back(fb.joint_torque);
      }
      log.push_back(pacer.lateness() * 1e6);
      // Host work so far (the row's own last push is not in it).
      log.push_back(std::max(0.0, monotonic_time_s() - woke - sim_step) * 1e6);
    }
    if (p_.cycle_hook) p_.cycle_hook(cycle);
    pacer.end_cycle(sim_step);
    ++cycle;
  }
  if (candump) candump->flush();
  const CycleTiming timing = pacer.timing();
  pacer_storage.reset();  // scheduling, affinity, memory lock and timer slack restored

  // --- result ---------------------------------------------------------------------------------
  result.reason = reason;
  result.cycles = cycle;
  result.master_state = cia402_master_state_name(master.state());
  result.drives_state_known = !bus_failed;
  result.final_state = !bus_failed ? result.master_state
                       : bus_off   ? std::string("unknown (bus off)")
                                   : std::string("unknown (transport error)");
  result.stop_joint = reason_joint;
  result.stop_value = reason_value;
  for (const auto& drive : drives)
    result.sim_drive_states.push_back(cia402::power_state_name(drive->power_state()));
  if (observer_started) {
    result.observer_torque = observer_measured_torque ? "measured" : "model";
    result.observer_note +=
        observer_measured_torque
            ? ", torque measured (TPDO2 torque actual 0x6077 x rated torque x gear ratio)"
            : ", torque estimated by inverse dynamics at the measured state and commanded "
              "acceleration (no torque feedback mapped)";
  } else if (result.observer_enabled) {
    result.observer_note += ", never started (no streaming)";
  }
  const std::string joint_name = reason_joint >= 0 ? p_.limits.joint_names[reason_joint] : "";
  switch (reason) {
    case StopReason::Finished:
      result.message =
          "finished: " + std::to_string(result.plan_samples_streamed) + " plan samples streamed";
      break;
    case StopReason::FollowingError:
      result.message = "following error on joint " + joint_name + ": " + fmt(reason_value) +
                       " rad exceeds " + fmt(p_.following_error_limit) + " rad";
      break;
    case StopReason::Collision:
      result.message = "collision observer (" + result.observer_torque + " torque) on joint " +
                       joint_name + ": residual " + fmt(reason_value) + " N m exceeds " +
                       fmt(threshold[reason_joint]) + " N m at t = " + fmt(result.stop_time) + " s";
      break;
    case StopReason::StartTooFar:
      result.message = std::string(reason_text) + ": joint " + joint_name + " (" +
                       fmt(reason_value) + " rad, tolerance " + fmt(p_.start_tolerance) + " rad)";
      break;
    case StopReason::DriveFault:
    case StopReason::FeedbackTimeout:
    case StopReason::HeartbeatLost:
    case StopReason::BringUpFailed:
      result.message =
          master.fault_reason().empty() ? std::string(reason_text) : master.fault_reason();
      break;
    case StopReason::BusError:
      result.message = std::string(reason_text) + " on " + transport->name() +
                       (transport->last_error().empty() ? "" : ": " + transport->last_error()) +
                       "; the stop commands could not be sent: the drives' state is unknown "
                       "(without SYNC they hold their last set-point; their own heartbeat / "
                       "timeout supervision applies)";
      break;
    default: result.message = reason_text ? reason_text : ""; break;
  }
  record_loop_timing(timing, cycle > 0 ? sim_step_sum / cycle * 1e6 : 0.0, result);
  result.frames_sent = transport->counters().frames_sent;
  result.frames_received = transport->counters().frames_received;
  result.malformed_received = master.counters().malformed;

  if (!result.log_csv.empty()) {
    std::string text;
    text.reserve(log.size() * 12 + 1024);
    text += "# trajcal execute log\n# stop_reason: " + std::string(stop_reason_name(reason)) +
            "\n# message: " + result.message + "\n# final_state: " + result.final_state +
            "\n# master_state: " + result.master_state + "\n# cycles: " + std::to_string(cycle) +
            "\n# " + result.observer_note + "\n# observer_torque: " +
            (result.observer_torque.empty() ? "none" : result.observer_torque) + "\n";
    if (reason == StopReason::Collision)
      text += "# collision: joint " + joint_name + ", residual " + fmt(reason_value) +
              " N m, threshold " + fmt(threshold[reason_joint]) +
              " N m, t = " + fmt(result.stop_time) + " s\n";
    text += "t,phase";
    for (const char* c :
         {"cmd", "pos", "vel", "statusword", "state", "ferr", "residual", "current", "torque"})
      for (const auto& name : p_.limits.joint_names) text += std::string(",") + c + "_" + name;
    text += ",late_us,work_us\n";
    char b[48];
    const long rows = static_cast<long>(log.size()) / cols;
    for (long r = 0; r < rows; ++r) {
      const double* row = &log[r * cols];
      std::snprintf(b, sizeof b, "%.6f,%s", row[0], phase_name(static_cast<int>(row[1])));
      text += b;
      for (int c = 0; c < kJointColumns; ++c)
        for (int j = 0; j < n; ++j) {
          const double v = row[2 + j * kJointColumns + c];
          if (c == 3)
            std::snprintf(b, sizeof b, ",0x%04X", static_cast<unsigned>(v));
          else if (c == 4)
            std::snprintf(b, sizeof b, ",%s",
                          cia402::power_state_name(static_cast<cia402::PowerState>(int(v))));
          else
            std::snprintf(b, sizeof b, ",%.9g", v);
          text += b;
        }
      std::snprintf(b, sizeof b, ",%.1f,%.1f\n", row[cols - 2], row[cols - 1]);
      text += b;
    }
    text += "# end: " + std::string(stop_reason_name(reason)) + "\n";
    write_file_atomically(result.log_csv, text);
  }
  return result;
}

}  // namespace trajcal::can
