// Collision-observer scenarios: YAML loader, the three-run job and the metrics (see the header).
#include "planners/observer_scenario.hpp"

#include <yaml-cpp/yaml.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <set>
#include <sstream>

#include "problems/error.hpp"
#include "problems/robot.hpp"
#include "problems/text_files.hpp"
#include "problems/waypoints_csv.hpp"
#include "problems/yaml_fields.hpp"
#include "problems/yaml_location.hpp"

namespace trajcal {

namespace fs = std::filesystem;

namespace {

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
constexpr double kInf = std::numeric_limits<double>::infinity();
constexpr double kBaselineWindow = 0.02;  // [s] before an onset: the residual's offset

std::string num(double v) {
  std::ostringstream os;
  os << v;
  return os.str();
}

std::string join(const std::vector<std::string>& items) {
  std::string out;
  for (const std::string& s : items) out += (out.empty() ? "" : ", ") + s;
  return out;
}

// ---- YAML helpers ---------------------------------------------------------------------------

using ScenarioFile = YamlInput;

double positive(const ScenarioFile& f, const YAML::Node& node, const std::string& what) {
  const double v = number(f, node, what);
  if (!(v > 0)) f.fail(node, what + " must be > 0 (got " + num(v) + ")");
  return v;
}

double nonnegative(const ScenarioFile& f, const YAML::Node& node, const std::string& what) {
  const double v = number(f, node, what);
  if (!(v >= 0)) f.fail(node, what + " must be >= 0 (got " + num(v) + ")");
  return v;
}

// A list of exactly n numbers, or (when scalar_ok) one number for every joint.
Eigen::VectorXd joint_vector(const ScenarioFile& f, const YAML::Node& node, const std::string& what,
                             int n, bool scalar_ok) {
  if (scalar_ok && node.IsScalar()) return Eigen::VectorXd::Constant(n, number(f, node, what));
  if (!node.IsSequence())
    f.fail(node, what + " must be a list of " + std::to_string(n) + " numbers (one per joint)" +
                     (scalar_ok ? " or one number" : ""));
  if (static_cast<int>(node.size()) != n)
    f.fail(node, what + " has " + std::to_string(node.size()) + " values, the chain has " +
                     std::to_string(n) + " joints");
  Eigen::VectorXd v(n);
  for (int i = 0; i < n; ++i) v[i] = number(f, node[i], what + "[" + std::to_string(i) + "]");
  return v;
}

Eigen::VectorXd nonnegative_vector(const ScenarioFile& f, const YAML::Node& node,
                                   const std::string& what, int n) {
  const Eigen::VectorXd v = joint_vector(f, node, what, n, true);
  for (int i = 0; i < n; ++i)
    if (!(v[i] >= 0)) f.fail(node, what + " must be >= 0 (entry " + std::to_string(i) + ")");
  return v;
}

Eigen::Vector3d vector3(const ScenarioFile& f, const YAML::Node& node, const std::string& what) {
  if (!node.IsSequence() || node.size() != 3) f.fail(node, what + " must be a list of 3 numbers");
  Eigen::Vector3d v;
  for (int i = 0; i < 3; ++i) v[i] = number(f, node[i], what + "[" + std::to_string(i) + "]");
  return v;
}

// 1-based joint number or a joint name of the chain.
int joint_index(const ScenarioFile& f, const YAML::Node& node, const std::string& what,
                const std::vector<std::string>& joints) {
  if (!node.IsScalar()) f.fail(node, what + " must be a joint number (1-based) or a joint name");
  const std::string value = node.as<std::string>();
  for (size_t i = 0; i < joints.size(); ++i)
    if (joints[i] == value) return static_cast<int>(i);
  long long k = 0;
  try {
    k = node.as<long long>();
  } catch (const YAML::Exception&) {
    f.fail(node, what + ": no joint '" + value + "' in the chain (joints: " + join(joints) + ")");
  }
  if (k < 1 || k > static_cast<long long>(joints.size()))
    f.fail(node, what + ": joint number " + value + " outside 1.." + std::to_string(joints.size()));
  return static_cast<int>(k - 1);
}

std::string resolve_file(const ScenarioFile& f, const YAML::Node& node, const std::string& what,
                         const std::string& value) {
  fs::path p(value);
  if (p.is_relative()) p = fs::path(f.path()).parent_path() / p;
  std::error_code ec;
  if (!fs::is_regular_file(p, ec)) f.fail(node, what + ": no such file '" + p.string() + "'");
  return p.string();
}

std::string resolve_robot(const ScenarioFile& f, const YAML::Node& node, const std::string& spec) {
  fs::path p(spec);
  if (p.is_relative()) p = fs::path(f.path()).parent_path() / p;
  std::error_code ec;
  if (fs::is_regular_file(p, ec)) return p.string();
  if (spec.find('/') != std::string::npos || fs::path(spec).has_extension())
    f.fail(node, "robot: no such file '" + p.string() + "'");
  try {
    return resolve_robot_path(spec);
  } catch (const Error& e) {
    f.fail(node, std::string("robot: ") + e.what());
  }
}

// ---- sections -------------------------------------------------------------------------------

std::vector<JointFriction> parse_friction(const ScenarioFile& f, const YAML::Node& node, int n) {
  std::vector<JointFriction> out(n);
  if (!node || node.IsNull()) return out;
  check_keys(f, node, "plant.friction",
             {"coulomb", "viscous", "stribeck", "stribeck_velocity", "smoothing_velocity"});
  auto field = [&](const char* key, double JointFriction::*member, bool strict) {
    if (!node[key]) return;
    const std::string what = std::string("plant.friction.") + key;
    const Eigen::VectorXd v = nonnegative_vector(f, node[key], what, n);
    for (int i = 0; i < n; ++i) {
      if (strict && !(v[i] > 0)) f.fail(node[key], what + " must be > 0");
      out[i].*member = v[i];
    }
  };
  field("coulomb", &JointFriction::coulomb, false);
  field("viscous", &JointFriction::viscous, false);
  field("stribeck", &JointFriction::stribeck, false);
  field("stribeck_velocity", &JointFriction::stribeck_velocity, true);
  field("smoothing_velocity", &JointFriction::smoothing_velocity, true);
  return out;
}

JointReference parse_reference(const ScenarioFile& f, const YAML::Node& node,
                               const std::vector<std::string>& joints) {
  const int n = static_cast<int>(joints.size());
  if (!node.IsMap()) f.fail(node, "reference must be a mapping with a type");
  const std::string type = text(f, require(f, node, "type", "reference.type"), "reference.type");
  JointReference r;
  if (type == "hold") {
    check_keys(f, node, "reference (hold)", {"type", "position"});
    r.kind = ReferenceKind::Hold;
    r.start = joint_vector(f, require(f, node, "position", "reference.position"),
                           "reference.position", n, false);
  } else if (type == "quintic") {
    check_keys(f, node, "reference (quintic)", {"type", "start", "goal", "start_time", "duration"});
    r.kind = ReferenceKind::Quintic;
    r.start =
        joint_vector(f, require(f, node, "start", "reference.start"), "reference.start", n, false);
    r.goal =
        joint_vector(f, require(f, node, "goal", "reference.goal"), "reference.goal", n, false);
    r.start_time =
        node["start_time"] ? nonnegative(f, node["start_time"], "reference.start_time") : 0.0;
    r.duration =
        positive(f, require(f, node, "duration", "reference.duration"), "reference.duration");
  } else if (type == "sinusoid") {
    check_keys(f, node, "reference (sinusoid)", {"type", "center", "terms"});
    r.kind = ReferenceKind::Sinusoid;
    r.start = joint_vector(f, require(f, node, "center", "reference.center"), "reference.center", n,
                           false);
    const YAML::Node terms = require(f, node, "terms", "reference.terms");
    if (!terms.IsSequence() || terms.size() == 0)
      f.fail(terms, "reference.terms must be a non-empty list of {amplitude, frequency, phase}");
    for (size_t k = 0; k < terms.size(); ++k) {
      const YAML::Node t = terms[k];
      const std::string what = "reference.terms[" + std::to_string(k) + "]";
      check_keys(f, t, what, {"amplitude", "frequency", "phase"});
      SinusoidTerm term;
      term.amplitude = joint_vector(f, require(f, t, "amplitude", what + ".amplitude"),
                                    what + ".amplitude", n, true);
      term.frequency = nonnegative_vector(f, require(f, t, "frequency", what + ".frequency"),
                                          what + ".frequency", n);
      term.phase = t["phase"] ? joint_vector(f, t["phase"], what + ".phase", n, true)
                              : Eigen::VectorXd::Zero(n);
      r.terms.push_back(term);
    }
  } else if (type == "csv") {
    check_keys(f, node, "reference (csv)", {"type", "file", "columns"});
    const YAML::Node file_node = require(f, node, "file", "reference.file");
    const std::string file =
        resolve_file(f, file_node, "reference.file", text(f, file_node, "reference.file"));
    std::vector<std::string> columns = joints;
    if (node["columns"]) {
      const YAML::Node c = node["columns"];
      if (!c.IsSequence() || static_cast<int>(c.size()) != n)
        f.fail(c, "reference.columns must list " + std::to_string(n) + " column names");
      for (int i = 0; i < n; ++i)
        columns[i] = text(f, c[i], "reference.columns[" + std::to_string(i) + "]");
    }
    WaypointTable table;
    try {
      table = load_waypoints_csv(file);
    } catch (const Error& e) {
      f.fail(file_node, std::string("reference.file: ") + e.what());
    }
    auto column = [&](const std::string& name) -> int {
      for (size_t i = 0; i < table.axis_names.size(); ++i)
        if (table.axis_names[i] == name) return static_cast<int>(i);
      return -1;
    };
    const int tc = column("t");
    if (tc < 0) f.fail(file_node, "reference.file: " + file + " has no column 't' (seconds)");
    r.kind = ReferenceKind::Samples;
    const int N = static_cast<int>(table.points.cols());
    r.times.resize(N);
    for (int k = 0; k < N; ++k) r.times[k] = table.points(tc, k);
    r.positions.resize(n, N);
    Eigen::MatrixXd vel(n, N), acc(n, N);
    bool have_vel = true, have_acc = true;
    for (int i = 0; i < n; ++i) {
      const int c = column(columns[i]);
      if (c < 0)
        f.fail(file_node, "reference.file: " + file + " has no column '" + columns[i] +
                              "' (columns: " + join(table.axis_names) + ")");
      r.positions.row(i) = table.points.row(c);
      const int cv = column("d_" + columns[i]), ca = column("dd_" + columns[i]);
      if (cv >= 0)
        vel.row(i) = table.points.row(cv);
      else
        have_vel = false;
      if (ca >= 0)
        acc.row(i) = table.points.row(ca);
      else
        have_acc = false;
    }
    if (have_vel) r.velocities = vel;
    if (have_vel && have_acc) r.accelerations = acc;
    try {
      r.validate(n);
    } catch (const Error& e) {
      f.fail(file_node, std::string("reference.file: ") + e.what());
    }
  } else {
    f.fail(node["type"],
           "reference.type: unknown '" + type + "' (expected hold, quintic, sinusoid or csv)");
  }
  return r;
}

ControllerParameters parse_controller(const ScenarioFile& f, const YAML::Node& node, int n) {
  check_keys(f, node, "controller",
             {"type", "timing", "kp", "kd", "torque_limit", "friction_feedforward"});
  ControllerParameters c;
  const YAML::Node type = require(f, node, "type", "controller.type");
  try {
    c.kind = parse_controller_kind(text(f, type, "controller.type"));
  } catch (const Error& e) {
    f.fail(type, std::string("controller.type: ") + e.what());
  }
  if (node["timing"]) {
    try {
      c.timing = parse_controller_timing(text(f, node["timing"], "controller.timing"));
    } catch (const Error& e) {
      f.fail(node["timing"], std::string("controller.timing: ") + e.what());
    }
  }
  if (c.kind != ControllerKind::None) {
    c.kp = nonnegative_vector(f, require(f, node, "kp", "controller.kp"), "controller.kp", n);
    c.kd = nonnegative_vector(f, require(f, node, "kd", "controller.kd"), "controller.kd", n);
  }
  if (node["torque_limit"]) {
    c.torque_limit = joint_vector(f, node["torque_limit"], "controller.torque_limit", n, true);
    for (int i = 0; i < n; ++i)
      if (!(c.torque_limit[i] > 0))
        f.fail(node["torque_limit"], "controller.torque_limit must be > 0");
  }
  if (node["friction_feedforward"])
    c.friction_feedforward =
        boolean(f, node["friction_feedforward"], "controller.friction_feedforward");
  return c;
}

void parse_events(const ScenarioFile& f, const YAML::Node& node, const ObserverScenario& s,
                  double duration, ObserverSimulationParameters& p,
                  std::vector<ObserverScenarioEvent>& events) {
  if (!node.IsSequence()) f.fail(node, "events must be a list");
  const std::vector<std::string>& joints = s.joint_names;
  for (size_t k = 0; k < node.size(); ++k) {
    const YAML::Node e = node[k];
    const std::string what = "events[" + std::to_string(k) + "]";
    if (!e.IsMap()) f.fail(e, what + " must be a mapping with a type");
    const std::string type = text(f, require(f, e, "type", what + ".type"), what + ".type");
    ObserverScenarioEvent ev;
    char buffer[256];
    if (type == "torque") {
      check_keys(f, e, what + " (torque)", {"type", "joint", "start", "duration", "torque"});
      TorqueEvent t;
      t.joint = joint_index(f, require(f, e, "joint", what + ".joint"), what + ".joint", joints);
      t.start = nonnegative(f, require(f, e, "start", what + ".start"), what + ".start");
      if (e["duration"]) t.duration = positive(f, e["duration"], what + ".duration");
      t.torque = number(f, require(f, e, "torque", what + ".torque"), what + ".torque");
      if (t.torque == 0) f.fail(e["torque"], what + ".torque must not be 0");
      if (t.start >= duration)
        f.fail(e["start"], what + ".start = " + num(t.start) +
                               " s is not before the end of the run (" + num(duration) + " s)");
      std::snprintf(buffer, sizeof buffer, "torque %g N m on %s at %g s", t.torque,
                    joints[t.joint].c_str(), t.start);
      ev.description = buffer;
      if (std::isfinite(t.duration)) ev.description += " for " + num(t.duration) + " s";
      ev.contact = false;
      ev.index = static_cast<int>(p.torque_events.size());
      ev.start = t.start;
      ev.end = t.start + t.duration;
      p.torque_events.push_back(t);
    } else if (type == "joint-contact" || type == "plane-contact") {
      const bool joint = type == "joint-contact";
      ContactEvent c;
      if (joint) {
        check_keys(f, e, what + " (joint-contact)",
                   {"type", "joint", "position", "side", "stiffness", "damping", "start", "end"});
        c.kind = ContactKind::Joint;
        c.joint = joint_index(f, require(f, e, "joint", what + ".joint"), what + ".joint", joints);
        c.position = number(f, require(f, e, "position", what + ".position"), what + ".position");
        const std::string side = text(f, require(f, e, "side", what + ".side"), what + ".side");
        if (side == "upper")
          c.side = 1.0;
        else if (side == "lower")
          c.side = -1.0;
        else
          f.fail(e["side"], what + ".side must be upper (blocks q > position) or lower");
        std::snprintf(buffer, sizeof buffer, "joint wall on %s at %g rad (%s)",
                      joints[c.joint].c_str(), c.position, side.c_str());
      } else {
        check_keys(
            f, e, what + " (plane-contact)",
            {"type", "point", "normal", "tip_offset", "stiffness", "damping", "start", "end"});
        c.kind = ContactKind::Cartesian;
        c.point = vector3(f, require(f, e, "point", what + ".point"), what + ".point");
        c.normal = vector3(f, require(f, e, "normal", what + ".normal"), what + ".normal");
        if (!(c.normal.norm() > 1e-12)) f.fail(e["normal"], what + ".normal must not be zero");
        c.normal.normalize();
        if (e["tip_offset"]) c.tip_offset = vector3(f, e["tip_offset"], what + ".tip_offset");
        std::snprintf(buffer, sizeof buffer, "plane through (%g, %g, %g) m, normal (%g, %g, %g)",
                      c.point.x(), c.point.y(), c.point.z(), c.normal.x(), c.normal.y(),
                      c.normal.z());
      }
      c.stiffness =
          positive(f, require(f, e, "stiffness", what + ".stiffness"), what + ".stiffness");
      c.damping = e["damping"] ? nonnegative(f, e["damping"], what + ".damping") : 0.0;
      c.start = e["start"] ? nonnegative(f, e["start"], what + ".start") : 0.0;
      if (e["end"]) {
        c.end = number(f, e["end"], what + ".end");
        if (!(c.end > c.start)) f.fail(e["end"], what + ".end must be after its start");
      }
      if (c.start >= duration) f.fail(e["start"], what + ".start is not before the end of the run");
      ev.description = buffer;
      ev.contact = true;
      ev.index = static_cast<int>(p.contacts.size());
      ev.start = c.start;
      ev.end = c.end;
      p.contacts.push_back(c);
    } else {
      f.fail(e["type"], what + ".type: unknown '" + type +
                            "' (expected torque, joint-contact or plane-contact)");
    }
    events.push_back(ev);
  }
  std::stable_sort(events.begin(), events.end(),
                   [](const ObserverScenarioEvent& a, const ObserverScenarioEvent& b) {
                     return a.start < b.start;
                   });
}

void parse_observers(const ScenarioFile& f, const YAML::Node& node, ObserverScenario& s) {
  if (!node.IsSequence() || node.size() == 0)
    f.fail(node, "observers must be a non-empty list of {kind, ...}");
  const int n = static_cast<int>(s.joint_names.size());
  std::set<std::string> labels;
  for (size_t k = 0; k < node.size(); ++k) {
    const YAML::Node o = node[k];
    const std::string what = "observers[" + std::to_string(k) + "]";
    check_keys(f, o, what,
               {"kind", "name", "gain_k", "k1", "k2", "variable_damping", "k2_min", "k2_max",
                "damping_threshold", "friction_compensation"});
    const YAML::Node kind_node = require(f, o, "kind", what + ".kind");
    MomentumObserverKind kind;
    try {
      kind = parse_momentum_observer_kind(text(f, kind_node, what + ".kind"));
    } catch (const Error& e) {
      f.fail(kind_node, what + ".kind: " + e.what());
    }
    MomentumObserverParameters p = default_momentum_observer_parameters(kind);
    auto gains = [&](const char* key, Eigen::VectorXd& out) {
      if (o[key]) out = joint_vector(f, o[key], what + "." + key, n, true);
    };
    gains("gain_k", p.gain_k);
    gains("k1", p.k1);
    gains("k2", p.k2);
    gains("k2_min", p.k2_min);
    gains("k2_max", p.k2_max);
    gains("damping_threshold", p.damping_threshold);
    if (o["variable_damping"]) {
      p.variable_damping = boolean(f, o["variable_damping"], what + ".variable_damping");
      if (p.variable_damping && kind != MomentumObserverKind::Improved)
        f.fail(o["variable_damping"], what + ".variable_damping is for the improved observer only");
    }
    if (o["friction_compensation"])
      p.friction_compensation =
          boolean(f, o["friction_compensation"], what + ".friction_compensation");
    const std::string label =
        o["name"] ? text(f, o["name"], what + ".name") : momentum_observer_kind_name(kind);
    if (label.empty() || label.find_first_of(", \t\"") != std::string::npos)
      f.fail(o["name"] ? o["name"] : o,
             what + ".name '" + label + "' must be non-empty without spaces, commas or quotes");
    if (!labels.insert(label).second)
      f.fail(o["name"] ? o["name"] : o,
             what + ": a second observer named '" + label + "' (give each a distinct name)");
    try {
      MomentumObserver check(*s.nominal, p);
    } catch (const Error& e) {
      f.fail(o, what + ": " + e.what());
    }
    s.simulation.observers.push_back(p);
    s.observer_labels.push_back(label);
  }
}

}  // namespace

// ---- loader ---------------------------------------------------------------------------------

ObserverScenario load_observer_scenario(const std::string& path) {
  ScenarioFile f(path);
  std::error_code ec;
  if (!fs::exists(path, ec)) throw Error(path + ": no such scenario file");
  if (!fs::is_regular_file(path, ec)) throw Error(path + ": not a regular file");
  YAML::Node root;
  try {
    root = YAML::LoadFile(path);
  } catch (const YAML::BadFile&) {
    throw Error(path + ": cannot open scenario file");
  } catch (const YAML::Exception& e) {
    throw Error(path + ":" + std::to_string(e.mark.line + 1) + ": invalid YAML: " + e.msg);
  }
  if (!root.IsMap()) f.fail(root, "a scenario must be a YAML mapping");
  check_keys(f, root, "the scenario",
             {"name", "description", "robot", "chain", "gravity", "duration", "sample_period",
              "integrator", "initial", "reference", "controller", "plant", "model_error", "sensors",
              "events", "observers", "detection", "false_alarm"});

  ObserverScenario s;
  s.source = path;
  s.name = root["name"] ? text(f, root["name"], "name") : fs::path(path).stem().string();
  if (root["description"]) s.description = text(f, root["description"], "description");

  // Robot, chain, dynamics.
  const YAML::Node robot_node = require(f, root, "robot", "robot");
  s.robot = text(f, robot_node, "robot");
  Robot robot;
  try {
    robot = load_robot(resolve_robot(f, robot_node, s.robot));
  } catch (const Error& e) {
    f.fail(robot_node, std::string("robot: ") + e.what());
  }
  Chain chain;
  const YAML::Node chain_node = root["chain"];
  if (chain_node) {
    s.chain = text(f, chain_node, "chain");
  } else if (robot.chains.size() == 1) {
    s.chain = robot.chains.front().name;
  } else {
    f.fail(root, "chain is missing (robot '" + robot.name + "' has several chains)");
  }
  try {
    chain = robot.resolve_chain(s.chain);
  } catch (const Error& e) {
    f.fail(chain_node ? chain_node : root, std::string("chain: ") + e.what());
  }
  const Eigen::Vector3d gravity =
      root["gravity"] ? vector3(f, root["gravity"], "gravity") : Eigen::Vector3d(0, 0, -9.81);
  std::shared_ptr<RigidBodyModel> base;
  try {
    base = std::make_shared<RigidBodyModel>(*robot.model, chain.base_frame(), chain.tip_frame(),
                                            gravity);
  } catch (const Error& e) {
    f.fail(chain_node ? chain_node : root, std::string("chain: ") + e.what());
  }
  const int n = base->dof();
  s.joint_names = base->chain().joint_names();
  for (const std::string& j : s.joint_names) {
    const int index = robot.model->find_joint(j);
    const int link = index >= 0 ? robot.model->joints()[index].child_link : -1;
    s.link_names.push_back(link >= 0 ? robot.model->links()[link].name : j);
  }

  // Plant friction and the model error.
  if (root["plant"]) check_keys(f, root["plant"], "plant", {"friction"});
  const std::vector<JointFriction> friction =
      parse_friction(f, root["plant"] ? root["plant"]["friction"] : YAML::Node(), n);
  if (root["model_error"]) {
    const YAML::Node m = root["model_error"];
    check_keys(f, m, "model_error", {"mass_scale", "friction_scale"});
    if (m["mass_scale"]) s.mass_scale = positive(f, m["mass_scale"], "model_error.mass_scale");
    if (m["friction_scale"])
      s.friction_scale = nonnegative(f, m["friction_scale"], "model_error.friction_scale");
  }
  std::vector<JointFriction> model_friction = friction;
  for (JointFriction& jf : model_friction) {
    jf.coulomb *= s.friction_scale;
    jf.viscous *= s.friction_scale;
    jf.stribeck *= s.friction_scale;
  }
  s.plant = std::make_shared<const RigidBodyModel>(base->with_friction(friction));
  s.nominal = std::make_shared<const RigidBodyModel>(
      base->with_scaled_masses(s.mass_scale).with_friction(model_friction));

  // Timing and integration.
  ObserverSimulationParameters& p = s.simulation;
  p.duration = positive(f, require(f, root, "duration", "duration"), "duration");
  if (root["sample_period"]) p.sample_period = positive(f, root["sample_period"], "sample_period");
  if (p.sample_period > p.duration)
    f.fail(root["sample_period"], "sample_period is longer than the duration");
  if (root["integrator"]) {
    const YAML::Node i = root["integrator"];
    check_keys(f, i, "integrator",
               {"rel_tol", "abs_tol", "max_steps_per_sample", "jacobian_reuse_samples",
                "continuous_observers"});
    if (i["rel_tol"]) p.rel_tol = positive(f, i["rel_tol"], "integrator.rel_tol");
    if (i["abs_tol"]) p.abs_tol = positive(f, i["abs_tol"], "integrator.abs_tol");
    if (i["max_steps_per_sample"]) {
      p.max_steps_per_sample =
          integer(f, i["max_steps_per_sample"], "integrator.max_steps_per_sample");
      if (p.max_steps_per_sample < 1)
        f.fail(i["max_steps_per_sample"], "integrator.max_steps_per_sample must be >= 1");
    }
    if (i["jacobian_reuse_samples"]) {
      const long long k =
          integer(f, i["jacobian_reuse_samples"], "integrator.jacobian_reuse_samples");
      if (k < 0 || k > 1000000)
        f.fail(i["jacobian_reuse_samples"], "integrator.jacobian_reuse_samples must be 0..1000000");
      p.jacobian_reuse_samples = static_cast<int>(k);
    }
    if (i["continuous_observers"])
      p.continuous_observers =
          boolean(f, i["continuous_observers"], "integrator.continuous_observers");
  }
  if (root["initial"]) {
    const YAML::Node i = root["initial"];
    check_keys(f, i, "initial", {"q", "qd"});
    if (i["q"]) p.initial_q = joint_vector(f, i["q"], "initial.q", n, false);
    if (i["qd"]) p.initial_qd = joint_vector(f, i["qd"], "initial.qd", n, false);
  }
  p.reference = parse_reference(f, require(f, root, "reference", "reference"), s.joint_names);
  p.controller = parse_controller(f, require(f, root, "controller", "controller"), n);

  if (root["sensors"]) {
    const YAML::Node m = root["sensors"];
    check_keys(f, m, "sensors",
               {"encoder_counts_per_rev", "gear_ratio", "velocity", "velocity_filter_hz",
                "torque_noise", "seed"});
    double counts = 0, ratio = 1;
    if (m["encoder_counts_per_rev"])
      counts = nonnegative(f, m["encoder_counts_per_rev"], "sensors.encoder_counts_per_rev");
    if (m["gear_ratio"]) ratio = positive(f, m["gear_ratio"], "sensors.gear_ratio");
    p.sensors.counts_per_rev = counts * ratio;
    if (m["velocity"]) {
      const std::string v = text(f, m["velocity"], "sensors.velocity");
      if (v == "exact")
        p.sensors.velocity = VelocityMeasurement::Exact;
      else if (v == "difference")
        p.sensors.velocity = VelocityMeasurement::Difference;
      else
        f.fail(m["velocity"], "sensors.velocity must be exact or difference (got '" + v + "')");
    }
    if (m["velocity_filter_hz"])
      p.sensors.velocity_filter_hz =
          nonnegative(f, m["velocity_filter_hz"], "sensors.velocity_filter_hz");
    if (m["torque_noise"])
      p.sensors.torque_noise = nonnegative_vector(f, m["torque_noise"], "sensors.torque_noise", n);
    if (m["seed"]) {
      const long long seed = integer(f, m["seed"], "sensors.seed");
      if (seed < 0) f.fail(m["seed"], "sensors.seed must be >= 0");
      p.sensors.seed = static_cast<std::uint64_t>(seed);
    }
  } else {
    p.sensors.velocity = VelocityMeasurement::Exact;
  }

  if (root["events"]) parse_events(f, root["events"], s, p.duration, p, s.events);
  parse_observers(f, require(f, root, "observers", "observers"), s);

  if (root["detection"]) {
    const YAML::Node d = root["detection"];
    check_keys(f, d, "detection",
               {"signal", "threshold", "sigma_factor", "min_threshold", "settling_band"});
    if (d["signal"]) {
      const std::string v = text(f, d["signal"], "detection.signal");
      if (v == "continuous")
        s.detection.continuous = true;
      else if (v != "discrete")
        f.fail(d["signal"], "detection.signal must be discrete or continuous (got '" + v + "')");
    }
    if (d["threshold"]) {
      s.detection.fixed_threshold = joint_vector(f, d["threshold"], "detection.threshold", n, true);
      for (int i = 0; i < n; ++i)
        if (!(s.detection.fixed_threshold[i] > 0))
          f.fail(d["threshold"], "detection.threshold must be > 0");
    }
    if (d["sigma_factor"])
      s.detection.sigma_factor = positive(f, d["sigma_factor"], "detection.sigma_factor");
    if (d["min_threshold"])
      s.detection.min_threshold = nonnegative(f, d["min_threshold"], "detection.min_threshold");
    if (d["settling_band"]) {
      s.detection.settling_band = positive(f, d["settling_band"], "detection.settling_band");
      if (s.detection.settling_band >= 1)
        f.fail(d["settling_band"], "detection.settling_band is a fraction, below 1");
    }
    if (s.detection.continuous && !p.continuous_observers)
      f.fail(d["signal"], "detection.signal: continuous needs integrator.continuous_observers");
  }
  if (root["false_alarm"]) {
    const YAML::Node a = root["false_alarm"];
    check_keys(f, a, "false_alarm", {"duration", "integrator", "rk4_substeps"});
    if (a["duration"])
      s.false_alarm.duration = nonnegative(f, a["duration"], "false_alarm.duration");
    if (a["integrator"]) {
      const std::string v = text(f, a["integrator"], "false_alarm.integrator");
      if (v == "cvode")
        s.false_alarm.integrator = PlantIntegrator::Cvode;
      else if (v != "rk4")
        f.fail(a["integrator"], "false_alarm.integrator must be rk4 or cvode (got '" + v + "')");
    }
    if (a["rk4_substeps"]) {
      const long long k = integer(f, a["rk4_substeps"], "false_alarm.rk4_substeps");
      if (k < 1 || k > 1000) f.fail(a["rk4_substeps"], "false_alarm.rk4_substeps must be 1..1000");
      s.false_alarm.rk4_substeps = static_cast<int>(k);
    }
    if (s.detection.continuous && s.false_alarm.integrator == PlantIntegrator::Rk4 &&
        s.false_alarm.duration > 0)
      f.fail(a,
             "false_alarm: continuous detection needs integrator: cvode (the RK4 plant runs "
             "the discrete observers only)");
  }
  return s;
}

// ---- metrics --------------------------------------------------------------------------------

namespace {

const Eigen::MatrixXd& signal_of(const ObserverScenario& s, const ObserverSimulationResult& run,
                                 size_t o) {
  return s.detection.continuous ? run.r_continuous[o] : run.r_discrete[o];
}

bool alarm(const Eigen::Ref<const Eigen::VectorXd>& r, const Eigen::VectorXd& threshold) {
  for (int j = 0; j < r.size(); ++j)
    if (std::abs(r[j]) > threshold[j]) return true;
  return false;
}

}  // namespace

std::vector<ObserverMetrics> observer_event_metrics(
    const ObserverScenario& s, const ObserverSimulationResult& run,
    const std::vector<Eigen::VectorXd>& thresholds) {
  const long N = run.t.size();
  const int n = static_cast<int>(s.joint_names.size());
  const double T = s.simulation.sample_period;
  const double t_end = N > 0 ? run.t[N - 1] + T : 0.0;
  auto first_sample_at = [&](double t) {
    long k = static_cast<long>(std::ceil(t / T - 1e-6));
    return std::clamp(k, 0L, N);
  };

  // Onset and end of each event in the run.
  struct Window {
    double onset = kNaN, end = kNaN;
    long k_on = 0, k_end = 0;  // samples [k_on, k_end)
    int joint = -1;
  };
  std::vector<Window> windows(s.events.size());
  for (size_t e = 0; e < s.events.size(); ++e) {
    const ObserverScenarioEvent& ev = s.events[e];
    Window& w = windows[e];
    if (!ev.contact) {
      w.onset = ev.start;
      w.end = std::min(ev.end, t_end);
      w.joint = s.simulation.torque_events[ev.index].joint;
    } else {
      // First sample at or after the obstacle's start with a non-zero external torque.
      long k = first_sample_at(ev.start);
      while (k < N && run.tau_ext.col(k).cwiseAbs().maxCoeff() == 0.0 && run.t[k] < ev.end) ++k;
      if (k >= N || run.t[k] >= ev.end) continue;  // never reached
      w.onset = run.t[k];
      for (double d : run.discontinuities)  // refine to the CVODE stop (root / appearance)
        if (d >= ev.start && d > run.t[k] - T && d <= run.t[k]) {
          w.onset = d;
          break;
        }
      long release = k;
      while (release < N && run.tau_ext.col(release).cwiseAbs().maxCoeff() != 0.0) ++release;
      w.end = std::min({ev.end, release < N ? run.t[release] : t_end, t_end});
    }
  }
  for (size_t e = 0; e < windows.size(); ++e) {
    Window& w = windows[e];
    if (std::isnan(w.onset)) continue;
    for (size_t later = e + 1; later < windows.size(); ++later)
      if (!std::isnan(windows[later].onset) && windows[later].onset > w.onset) {
        w.end = std::min(w.end, windows[later].onset);
        break;
      }
    w.k_on = first_sample_at(w.onset);
    w.k_end = std::max(w.k_on, first_sample_at(w.end));
    if (w.joint < 0) {  // contact: the joint with the largest |tau_ext|
      double best = -1;
      for (int j = 0; j < n; ++j) {
        const double m =
            w.k_end > w.k_on
                ? run.tau_ext.row(j).segment(w.k_on, w.k_end - w.k_on).cwiseAbs().maxCoeff()
                : 0.0;
        if (m > best) best = m, w.joint = j;
      }
    }
  }
  double first_onset = kInf;
  for (const Window& w : windows)
    if (!std::isnan(w.onset)) first_onset = std::min(first_onset, w.onset);

  std::vector<ObserverMetrics> out;
  for (size_t o = 0; o < s.simulation.observers.size(); ++o) {
    ObserverMetrics m;
    m.label = s.observer_labels[o];
    m.kind = s.simulation.observers[o].kind;
    m.threshold = thresholds[o];
    const Eigen::MatrixXd& r = signal_of(s, run, o);
    const Eigen::VectorXd& thr = thresholds[o];
    // Alarm episodes before the first event.
    bool on = false;
    for (long k = 0; k < N && run.t[k] < first_onset; ++k) {
      const bool now = alarm(r.col(k), thr);
      if (now && !on) ++m.alarms_before_first_event;
      on = now;
    }
    for (size_t e = 0; e < s.events.size(); ++e) {
      const Window& w = windows[e];
      ObserverEventMetrics em;
      em.event = s.events[e].description;
      if (std::isnan(w.onset) || w.k_end <= w.k_on) {
        m.events.push_back(em);
        continue;
      }
      em.onset = w.onset;
      em.joint = w.joint;
      const int j = w.joint;
      const long len = w.k_end - w.k_on;
      const long tail = std::max(1L, len / 10);
      // A torque event: its final value; a contact (its torque varies): the peak.
      em.reference_torque = run.tau_ext.row(j).segment(w.k_end - tail, tail).mean();
      if (s.events[e].contact || std::abs(em.reference_torque) < 1e-12) {
        Eigen::Index at = 0;
        run.tau_ext.row(j).segment(w.k_on, len).cwiseAbs().maxCoeff(&at);
        em.reference_torque = run.tau_ext(j, w.k_on + at);
      }
      const double A = em.reference_torque;
      const double sign = A >= 0 ? 1.0 : -1.0;
      // Detection: until the next event's onset (or the end of the run).
      long k_search_end = N;
      for (size_t later = e + 1; later < windows.size(); ++later)
        if (!std::isnan(windows[later].onset) && windows[later].onset > w.onset) {
          k_search_end = first_sample_at(windows[later].onset);
          break;
        }
      for (long k = w.k_on; k < k_search_end; ++k) {
        if (!alarm(r.col(k), thr)) continue;
        em.detected = true;
        em.detection_delay = run.t[k] - w.onset;
        double best = -1;
        for (int i = 0; i < n; ++i) {
          const double ratio = std::abs(r(i, k)) / thr[i];
          if (ratio > best) best = ratio, em.isolated_joint = i;
        }
        em.isolated_joint_name = s.joint_names[em.isolated_joint];
        em.isolated_link = s.link_names[em.isolated_joint];
        break;
      }
      if (std::abs(A) > 0) {
        // The residual's offset just before the onset (model error, friction mismatch: it
        // drifts slowly with the motion) is not the observer's transient: overshoot and
        // settling are measured from it; the steady-state error is not.
        const long k_base = std::max(0L, w.k_on - std::max(1L, std::lround(kBaselineWindow / T)));
        double bias = 0.0;
        if (w.k_on > k_base)
          bias = (r.row(j).segment(k_base, w.k_on - k_base) -
                  run.tau_ext.row(j).segment(k_base, w.k_on - k_base))
                     .mean();
        em.residual_offset = bias;
        double peak_over = 0.0, peak = -kInf;
        long last_out = -1;
        for (long k = w.k_on; k < w.k_end; ++k) {
          const double err = r(j, k) - run.tau_ext(j, k) - bias;
          peak_over = std::max(peak_over, sign * err);
          peak = std::max(peak, sign * r(j, k));
          if (std::abs(err) > s.detection.settling_band * std::abs(A)) last_out = k;
        }
        em.peak_overshoot = 100.0 * peak_over / std::abs(A);
        em.peak_residual = sign * peak;
        if (last_out < w.k_end - 1)
          em.settling_time = (last_out < 0 ? run.t[w.k_on] : run.t[last_out + 1]) - w.onset;
        double sum = 0.0;
        for (long k = w.k_end - tail; k < w.k_end; ++k) sum += r(j, k) - run.tau_ext(j, k);
        em.steady_state_error = sum / static_cast<double>(tail);
      }
      m.events.push_back(em);
    }
    out.push_back(std::move(m));
  }
  return out;
}

// ---- the job --------------------------------------------------------------------------------

namespace {

ObserverRunSummary summary_of(const ObserverSimulationResult& r, PlantIntegrator integrator) {
  ObserverRunSummary s;
  s.ran = true;
  s.duration = r.simulated_time_s;
  s.wall_time_s = r.wall_time_s;
  s.real_time_factor = r.real_time_factor;
  s.integrator = integrator;
  s.counts = r.counts;
  return s;
}

ObserverSimulationParameters without_events(const ObserverSimulationParameters& p) {
  ObserverSimulationParameters q = p;
  q.torque_events.clear();
  q.contacts.clear();
  q.record = false;
  return q;
}

}  // namespace

ObserverScenarioResult run_observer_scenario(const ObserverScenario& s) {
  const auto wall0 = std::chrono::steady_clock::now();
  const int n = static_cast<int>(s.joint_names.size());
  const size_t m = s.simulation.observers.size();
  ObserverScenarioResult result;
  const bool continuous = s.detection.continuous;
  auto signal = [&](const ObserverSampleView& v, size_t o) -> const Eigen::VectorXd& {
    return continuous ? (*v.r_continuous)[o] : (*v.r_discrete)[o];
  };

  // 1. thresholds
  std::vector<Eigen::VectorXd> thresholds(m), means(m), sigmas(m);
  if (s.detection.fixed_threshold.size()) {
    for (size_t o = 0; o < m; ++o)
      thresholds[o] = s.detection.fixed_threshold.size() == 1
                          ? Eigen::VectorXd::Constant(n, s.detection.fixed_threshold[0])
                          : s.detection.fixed_threshold;
  } else {
    ObserverSimulationParameters p = without_events(s.simulation);
    p.sensors.seed = s.simulation.sensors.seed + 1;
    std::vector<Eigen::VectorXd> sum(m, Eigen::VectorXd::Zero(n)),
        sum2(m, Eigen::VectorXd::Zero(n));
    long count = 0;
    const ObserverSimulationResult cal =
        simulate_observers(*s.plant, *s.nominal, p, [&](const ObserverSampleView& v) {
          ++count;
          for (size_t o = 0; o < m; ++o) {
            const Eigen::VectorXd& r = signal(v, o);
            sum[o] += r;
            sum2[o] += r.cwiseProduct(r);
          }
        });
    if (!cal.ok) throw Error(s.source + ": calibration run (no events) failed " + cal.message);
    result.calibration = summary_of(cal, p.integrator);
    for (size_t o = 0; o < m; ++o) {
      means[o] = sum[o] / static_cast<double>(count);
      sigmas[o] = (sum2[o] / static_cast<double>(count) - means[o].cwiseProduct(means[o]))
                      .cwiseMax(0.0)
                      .cwiseSqrt();
      thresholds[o] = (means[o].cwiseAbs() + s.detection.sigma_factor * sigmas[o])
                          .cwiseMax(s.detection.min_threshold);
      for (int j = 0; j < n; ++j)
        if (!(thresholds[o][j] > 0)) thresholds[o][j] = std::max(s.detection.min_threshold, 1e-9);
    }
  }

  // 2. the collision run
  ObserverSimulationParameters p = s.simulation;
  p.record = true;
  result.run = simulate_observers(*s.plant, *s.nominal, p);
  if (!result.run.ok) throw Error(s.source + ": simulation failed " + result.run.message);
  result.observers = observer_event_metrics(s, result.run, thresholds);
  for (size_t o = 0; o < m; ++o) {
    result.observers[o].calibration_mean = means[o];
    result.observers[o].calibration_sigma = sigmas[o];
  }

  // 3. false alarms
  if (s.false_alarm.duration > 0) {
    ObserverSimulationParameters q = without_events(s.simulation);
    q.duration = s.false_alarm.duration;
    q.sensors.seed = s.simulation.sensors.seed + 2;
    q.reference.ping_pong = true;
    q.integrator = s.false_alarm.integrator;
    q.rk4_substeps = s.false_alarm.rk4_substeps;
    q.continuous_observers = continuous;
    std::vector<char> on(m, 0);
    std::vector<long> episodes(m, 0);
    std::vector<double> peak(m, 0.0);
    const ObserverSimulationResult fa =
        simulate_observers(*s.plant, *s.nominal, q, [&](const ObserverSampleView& v) {
          for (size_t o = 0; o < m; ++o) {
            const Eigen::VectorXd& r = signal(v, o);
            const bool now = alarm(r, thresholds[o]);
            if (now && !on[o]) ++episodes[o];
            on[o] = now;
            peak[o] = std::max(peak[o], r.cwiseAbs().cwiseQuotient(thresholds[o]).maxCoeff());
          }
        });
    if (!fa.ok) throw Error(s.source + ": false-alarm run (no events) failed " + fa.message);
    result.false_alarm = summary_of(fa, q.integrator);
    for (size_t o = 0; o < m; ++o) {
      result.observers[o].false_alarms = episodes[o];
      result.observers[o].false_alarms_per_hour =
          static_cast<double>(episodes[o]) * 3600.0 / fa.simulated_time_s;
      result.observers[o].false_alarm_peak_ratio = peak[o];
    }
  }
  result.wall_time_s =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - wall0).count();
  return result;
}

// ---- output ---------------------------------------------------------------------------------

namespace {

nlohmann::json number_or_null(double v) {
  return std::isfinite(v) ? nlohmann::json(v) : nlohmann::json(nullptr);
}

nlohmann::json vector_json(const Eigen::VectorXd& v) {
  nlohmann::json a = nlohmann::json::array();
  for (int i = 0; i < v.size(); ++i) a.push_back(number_or_null(v[i]));
  return a;
}

const char* integrator_name(PlantIntegrator i) {
  return i == PlantIntegrator::Cvode ? "cvode" : "rk4";
}

nlohmann::json counts_json(const ObserverSimulationCounts& c) {
  return {{"samples", c.samples},
          {"steps", c.steps},
          {"rhs_evaluations", c.rhs_evaluations},
          {"jacobian_evaluations", c.jacobian_evaluations},
          {"error_test_failures", c.error_test_failures},
          {"nonlinear_failures", c.nonlinear_failures},
          {"reinitialisations", c.reinitialisations},
          {"roots", c.roots}};
}

nlohmann::json run_json(const ObserverRunSummary& r) {
  if (!r.ran) return nullptr;
  return {{"integrator", integrator_name(r.integrator)},
          {"duration_s", r.duration},
          {"wall_time_s", r.wall_time_s},
          {"real_time_factor", r.real_time_factor},
          {"counts", counts_json(r.counts)}};
}

}  // namespace

nlohmann::json observer_scenario_json(const ObserverScenario& s, const ObserverScenarioResult& r) {
  const ObserverSimulationResult& run = r.run;
  nlohmann::json observers = nlohmann::json::array();
  for (const ObserverMetrics& m : r.observers) {
    nlohmann::json events = nlohmann::json::array();
    for (const ObserverEventMetrics& e : m.events) {
      nlohmann::json j = {
          {"event", e.event},
          {"onset_s", number_or_null(e.onset)},
          {"joint", e.joint >= 0 ? nlohmann::json(s.joint_names[e.joint]) : nullptr},
          {"reference_torque_Nm", e.reference_torque},
          {"detected", e.detected},
          {"detection_delay_s", number_or_null(e.detection_delay)},
          {"isolated_joint",
           e.isolated_joint >= 0 ? nlohmann::json(e.isolated_joint_name) : nullptr},
          {"isolated_link", e.isolated_joint >= 0 ? nlohmann::json(e.isolated_link) : nullptr},
          {"peak_overshoot_percent", number_or_null(e.peak_overshoot)},
          {"peak_residual_Nm", number_or_null(e.peak_residual)},
          {"residual_offset_Nm", e.residual_offset},
          {"settling_time_s", number_or_null(e.settling_time)},
          {"steady_state_error_Nm", number_or_null(e.steady_state_error)}};
      events.push_back(j);
    }
    observers.push_back({{"name", m.label},
                         {"kind", momentum_observer_kind_name(m.kind)},
                         {"threshold_Nm", vector_json(m.threshold)},
                         {"calibration_mean_Nm", vector_json(m.calibration_mean)},
                         {"calibration_sigma_Nm", vector_json(m.calibration_sigma)},
                         {"alarms_before_first_event", m.alarms_before_first_event},
                         {"false_alarms", m.false_alarms},
                         {"false_alarms_per_hour", number_or_null(m.false_alarms_per_hour)},
                         {"false_alarm_peak_ratio", number_or_null(m.false_alarm_peak_ratio)},
                         {"events", events}});
  }
  return {{"scenario", s.name},
          {"source", s.source},
          {"robot", s.robot},
          {"chain", s.chain},
          {"joints", s.joint_names},
          {"links", s.link_names},
          {"duration_s", run.simulated_time_s},
          {"sample_period_s", s.simulation.sample_period},
          {"signal", s.detection.continuous ? "continuous" : "discrete"},
          {"simulation",
           {{"integrator", "cvode"},
            {"wall_time_s", run.wall_time_s},
            {"real_time_factor", run.real_time_factor},
            {"observer_update_ns", run.observer_update_ns},
            {"discontinuities_s", run.discontinuities},
            {"counts", counts_json(run.counts)}}},
          {"calibration", run_json(r.calibration)},
          {"false_alarm_run", run_json(r.false_alarm)},
          {"wall_time_s", r.wall_time_s},
          {"observers", observers}};
}

void write_observer_residual_csv(const ObserverScenario& s, const ObserverScenarioResult& r,
                                 const std::string& path) {
  const ObserverSimulationResult& run = r.run;
  {
    std::ostringstream out;
    out << "t";
    for (const char* prefix : {"q_", "qd_", "tau_", "tau_ext_"})
      for (const std::string& j : s.joint_names) out << "," << prefix << j;
    for (size_t o = 0; o < run.r_discrete.size(); ++o)
      for (const std::string& j : s.joint_names) out << ",r_" << s.observer_labels[o] << "_" << j;
    for (size_t o = 0; o < run.r_continuous.size(); ++o)
      for (const std::string& j : s.joint_names) out << ",rc_" << s.observer_labels[o] << "_" << j;
    out << "\n";
    char buffer[32];
    const int n = static_cast<int>(s.joint_names.size());
    for (long k = 0; k < run.t.size(); ++k) {
      std::snprintf(buffer, sizeof buffer, "%.6f", run.t[k]);
      out << buffer;
      auto put = [&](const Eigen::MatrixXd& m) {
        for (int j = 0; j < n; ++j) {
          std::snprintf(buffer, sizeof buffer, ",%.9g", m(j, k));
          out << buffer;
        }
      };
      for (const Eigen::MatrixXd* m : {&run.q, &run.qd, &run.tau, &run.tau_ext}) put(*m);
      for (const Eigen::MatrixXd& m : run.r_discrete) put(m);
      for (const Eigen::MatrixXd& m : run.r_continuous) put(m);
      out << "\n";
    }
    write_file_atomically(path, out.str());
  }
}

}  // namespace trajcal
