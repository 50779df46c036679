#include "planners/plan_job.hpp"

#include <yaml-cpp/yaml.h>

#include <unistd.h>
#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <limits>
#include <map>
#include <random>
#include <set>
#include <sstream>

#include "planners/feedrate.hpp"
#include "planners/nurbs.hpp"
#include "problems/error.hpp"
#include "problems/ik_problem.hpp"
#include "problems/pose_text.hpp"
#include "problems/text_files.hpp"
#include "problems/yaml_fields.hpp"
#include "problems/yaml_location.hpp"
#include "solvers/ik_solver.hpp"

namespace fs = std::filesystem;

namespace trajcal {

namespace {

using Clock = std::chrono::steady_clock;

double seconds_since(Clock::time_point t0) {
  return std::chrono::duration<double>(Clock::now() - t0).count();
}

std::string join(const std::vector<std::string>& items, const std::string& sep = ", ") {
  std::string out;
  for (const auto& s : items) out += (out.empty() ? "" : sep) + s;
  return out;
}

// --- YAML helpers ----------------------------------------------------------------------------

using JobFile = YamlInput;

std::vector<double> numbers(const JobFile& f, const YAML::Node& node, const std::string& what,
                            size_t count) {
  if (!node.IsSequence() || node.size() != count)
    f.fail(node, what + " must be a list of " + std::to_string(count) + " numbers");
  std::vector<double> out;
  for (size_t i = 0; i < count; ++i)
    out.push_back(number(f, node[i], what + "[" + std::to_string(i) + "]"));
  return out;
}

Eigen::Isometry3d parse_pose_node(const JobFile& f, const YAML::Node& node,
                                  const std::string& what) {
  if (!node.IsDefined() || node.IsNull()) f.fail(node, what + " is missing");
  if (node.IsScalar()) {
    try {
      return parse_pose(node.as<std::string>(), what);
    } catch (const Error& e) {
      f.fail(node, e.what());
    }
  }
  if (!node.IsMap())
    f.fail(
        node,
        what + " must be \"x y z qw qx qy qz\" or {xyz: [...], rpy: [...] | quat: [w, x, y, z]}");
  check_keys(f, node, what, {"xyz", "rpy", "rpy_deg", "quat"});
  Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
  if (node["xyz"]) {
    const auto p = numbers(f, node["xyz"], what + ".xyz", 3);
    T.translation() = Eigen::Vector3d(p[0], p[1], p[2]);
  } else {
    f.fail(node, what + ".xyz is missing");
  }
  const int rotations = (node["rpy"] ? 1 : 0) + (node["rpy_deg"] ? 1 : 0) + (node["quat"] ? 1 : 0);
  if (rotations > 1) f.fail(node, what + ": give one of rpy, rpy_deg, quat");
  if (node["rpy"]) {
    const auto r = numbers(f, node["rpy"], what + ".rpy", 3);
    T.linear() = rpy_to_matrix(Eigen::Vector3d(r[0], r[1], r[2]));
  } else if (node["rpy_deg"]) {
    const auto r = numbers(f, node["rpy_deg"], what + ".rpy_deg", 3);
    T.linear() = rpy_to_matrix(Eigen::Vector3d(r[0], r[1], r[2]) * M_PI / 180.0);
  } else if (node["quat"]) {
    const auto q = numbers(f, node["quat"], what + ".quat", 4);
    Eigen::Quaterniond quat(q[0], q[1], q[2], q[3]);
    if (std::abs(quat.norm() - 1.0) > 1e-3)
      f.fail(node["quat"], what + ".quat must be a unit quaternion [w, x, y, z] (norm " +
                               std::to_string(quat.norm()) + ")");
    T.linear() = quat.normalized().toRotationMatrix();
  }
  return T;
}

// A required pose field of a mapping: a missing one is reported at the mapping's line.
Eigen::Isometry3d pose_field(const JobFile& f, const YAML::Node& map, const char* key,
                             const std::string& what) {
  const YAML::Node node = map[key];
  if (!node.IsDefined() || node.IsNull()) f.fail(map, what + "." + key + " is missing");
  return parse_pose_node(f, node, what + "." + key);
}

bool file_safe_name(const std::string& name) {
  if (name.empty() || name.size() > 128 || name[0] == '.') return false;
  for (char c : name)
    if (!(std::isalnum(static_cast<unsigned char>(c)) || c == '.' || c == '_' || c == '-'))
      return false;
  return true;
}

// --- planner / smoothing fields (job YAML and manifest defaults) -------------------------------

enum class FieldType { Number, Integer, Bool, String };
struct FieldSpec {
  const char* key;
  FieldType type;
};

const std::vector<FieldSpec>& planner_fields() {
  static const std::vector<FieldSpec> f = {{"name", FieldType::String},
                                           {"time_limit", FieldType::Number},
                                           {"range", FieldType::Number},
                                           {"resolution", FieldType::Number},
                                           {"seed", FieldType::Integer},
                                           {"restart_after", FieldType::Number},
                                           {"optimize", FieldType::Bool},
                                           {"exact_neighbors", FieldType::Bool},
                                           {"decompose", FieldType::Bool},
                                           {"decompose_time_fraction", FieldType::Number},
                                           {"shortcut_iterations", FieldType::Integer},
                                           {"simplify_time_limit", FieldType::Number},
                                           {"verify_clearance", FieldType::Number},
                                           {"max_replans", FieldType::Integer}};
  return f;
}

const std::vector<FieldSpec>& smoothing_fields() {
  static const std::vector<FieldSpec> f = {
      {"enabled", FieldType::Bool},         {"velocity_scale", FieldType::Number},
      {"acceleration", FieldType::Number},  {"jerk", FieldType::Number},
      {"sample_period", FieldType::Number}, {"chord_tolerance", FieldType::Number},
      {"max_densify", FieldType::Integer},  {"verify", FieldType::String}};
  return f;
}

std::vector<std::string> keys_of(const std::vector<FieldSpec>& fields) {
  std::vector<std::string> out;
  for (const auto& f : fields) out.push_back(f.key);
  return out;
}

const FieldSpec* find_field(const std::vector<FieldSpec>& fields, const std::string& key) {
  for (const auto& f : fields)
    if (key == f.key) return &f;
  return nullptr;
}

struct FieldValue {
  double number = 0.0;
  bool flag = false;
  std::string text;
};

// Returns "" or what is wrong with the value.
std::string set_planner_field(PlannerParams& p, const std::string& key, const FieldValue& v) {
  const double x = v.number;
  if (key == "name") {
    // The spellings MotionPlanner accepts: OMPL names in any case, a "kConfigDefault" suffix
    // (MoveIt), '*' for "star".
    const auto lower = [](std::string t) {
      for (char& ch : t) ch = static_cast<char>(std::tolower(static_cast<unsigned char>(ch)));
      return t;
    };
    std::string in = lower(v.text);
    const std::string suffix = "kconfigdefault";
    if (in.size() > suffix.size() &&
        in.compare(in.size() - suffix.size(), suffix.size(), suffix) == 0)
      in.erase(in.size() - suffix.size());
    std::string starred;
    for (char ch : in) starred += ch == '*' ? std::string("star") : std::string(1, ch);
    bool ok = false;
    for (const auto& known : planner_names()) ok = ok || lower(known) == starred;
    if (!ok) return "unknown planner '" + v.text + "' (known: " + join(planner_names()) + ")";
    p.planner = v.text;
  } else if (key == "time_limit") {
    if (!(x > 0)) return "must be > 0";
    p.time_limit = x;
  } else if (key == "range") {
    if (x < 0) return "must be >= 0";
    p.range = x;
  } else if (key == "resolution") {
    if (!(x > 0)) return "must be > 0";
    p.resolution = x;
  } else if (key == "seed") {
    if (x < 0) return "must be >= 0";
    p.seed = static_cast<unsigned long>(x);
  } else if (key == "restart_after") {
    if (x < 0) return "must be >= 0";
    p.restart_after = x;
  } else if (key == "optimize") {
    p.optimize = v.flag;
  } else if (key == "exact_neighbors") {
    p.exact_neighbors = v.flag;
  } else if (key == "decompose") {
    p.decompose = v.flag;
  } else if (key == "decompose_time_fraction") {
    if (!(x >= 0 && x <= 1)) return "must be in 0..1";
    p.decompose_time_fraction = x;
  } else if (key == "shortcut_iterations") {
    if (x < 0) return "must be >= 0";
    p.shortcut_iterations = static_cast<int>(x);
  } else if (key == "simplify_time_limit") {
    if (x < 0) return "must be >= 0";
    p.simplify_time_limit = x;
  } else if (key == "verify_clearance") {
    if (!(x > 0)) return "must be > 0";
    p.verify_clearance = x;
  } else if (key == "max_replans") {
    if (x < 0) return "must be >= 0";
    p.max_replans = static_cast<int>(x);
  }
  return "";
}

std::string set_smoothing_field(SmoothingParams& s, const std::string& key, const FieldValue& v) {
  const double x = v.number;
  if (key == "enabled") {
    s.enabled = v.flag;
    return "";
  }
  if (key == "verify") {
    if (v.text != "blocks" && v.text != "pairs") return "must be blocks or pairs";
    s.verify_blocks = v.text == "blocks";
    return "";
  }
  if (key == "max_densify") {
    if (x < 0 || x > 10) return "must be in 0..10";
    s.max_densify = static_cast<int>(x);
    return "";
  }
  if (!(x > 0)) return "must be > 0";
  if (key == "velocity_scale") s.velocity_scale = x;
  if (key == "acceleration") s.acceleration = x;
  if (key == "jerk") s.jerk = x;
  if (key == "sample_period") s.sample_period = x;
  if (key == "chord_tolerance") s.chord_tolerance = x;
  return "";
}

template <class Params, class Setter>
void apply_yaml_fields(const JobFile& f, const YAML::Node& map, const std::string& what,
                       const std::vector<FieldSpec>& fields, Params& params, Setter set) {
  check_keys(f, map, what, keys_of(fields));
  for (const auto& kv : map) {
    const std::string key = kv.first.as<std::string>();
    const FieldSpec* spec = find_field(fields, key);
    const std::string field = what + "." + key;
    FieldValue v;
    switch (spec->type) {
      case FieldType::Number: v.number = number(f, kv.second, field); break;
      case FieldType::Integer: v.number = static_cast<double>(integer(f, kv.second, field)); break;
      case FieldType::Bool: v.flag = boolean(f, kv.second, field); break;
      case FieldType::String: v.text = text(f, kv.second, field); break;
    }
    const std::string problem = set(params, key, v);
    if (!problem.empty()) f.fail(kv.second, field + " " + problem);
  }
}

template <class Params, class Setter>
void apply_json_fields(const nlohmann::json& map, const std::string& what,
                       const std::vector<FieldSpec>& fields, Params& params, Setter set) {
  if (!map.is_object()) throw Error(what + " must be a mapping");
  for (const auto& [key, value] : map.items()) {
    const FieldSpec* spec = find_field(fields, key);
    const std::string field = what + "." + key;
    if (!spec)
      throw Error(what + ": unknown key '" + key + "' (expected " + join(keys_of(fields)) + ")");
    FieldValue v;
    switch (spec->type) {
      case FieldType::Number:
      case FieldType::Integer:
        if (!value.is_number()) throw Error(field + " must be a number");
        v.number = value.template get<double>();
        if (!std::isfinite(v.number)) throw Error(field + " is not finite");
        if (spec->type == FieldType::Integer && v.number != std::floor(v.number))
          throw Error(field + " must be an integer");
        break;
      case FieldType::Bool:
        if (!value.is_boolean()) throw Error(field + " must be true or false");
        v.flag = value.template get<bool>();
        break;
      case FieldType::String:
        if (!value.is_string()) throw Error(field + " must be a string");
        v.text = value.template get<std::string>();
        break;
    }
    const std::string problem = set(params, key, v);
    if (!problem.empty()) throw Error(field + " " + problem);
  }
}

void apply_defaults(const nlohmann::json& defaults, const std::string& what, PlannerParams* planner,
                    SmoothingParams* smoothing) {
  if (defaults.is_null()) return;
  if (!defaults.is_object()) throw Error(what + " must be a mapping");
  PlannerParams p_dummy;
  SmoothingParams s_dummy;
  for (const auto& [key, value] : defaults.items()) {
    if (key == "planner")
      apply_json_fields(value, what + ".planner", planner_fields(), planner ? *planner : p_dummy,
                        set_planner_field);
    else if (key == "smoothing")
      apply_json_fields(value, what + ".smoothing", smoothing_fields(),
                        smoothing ? *smoothing : s_dummy, set_smoothing_field);
    else
      throw Error(what + ": unknown key '" + key + "' (expected planner, smoothing)");
  }
}

// --- robot, group, joint values -----------------------------------------------------------------

std::string canonical_path(const fs::path& p) {
  std::error_code ec;
  const fs::path c = fs::weakly_canonical(p, ec);
  return ec ? p.string() : c.string();
}

std::string resolve_relative(const JobFile& f, const YAML::Node& node, const std::string& field,
                             const std::string& value) {
  fs::path p(value);
  if (p.is_relative()) p = fs::path(f.path()).parent_path() / p;
  std::error_code ec;
  if (!fs::exists(p, ec)) f.fail(node, field + ": no such file '" + p.string() + "'");
  if (!fs::is_regular_file(p, ec))
    f.fail(node, field + ": not a regular file '" + p.string() + "'");
  return canonical_path(p);
}

std::string resolve_robot(const JobFile& f, const YAML::Node& node, const std::string& spec) {
  fs::path p(spec);
  if (p.is_relative()) p = fs::path(f.path()).parent_path() / p;
  std::error_code ec;
  if (fs::is_regular_file(p, ec)) return canonical_path(p);
  const bool looks_like_path =
      spec.find('/') != std::string::npos || fs::path(spec).has_extension();
  if (looks_like_path) f.fail(node, "robot: no such file '" + p.string() + "'");
  try {
    return canonical_path(resolve_robot_path(spec));
  } catch (const Error& e) {
    f.fail(node, std::string("robot: ") + e.what());
  }
}

void add_joint(const Model& model, const std::string& name, std::vector<std::string>& out) {
  const int j = model.find_joint(name);
  if (j < 0 || !model.joints()[j].is_independent()) return;
  if (std::find(out.begin(), out.end(), name) == out.end()) out.push_back(name);
}

void srdf_group_joints(const JobFile& f, const YAML::Node& node, const Robot& robot,
                       const Srdf& srdf, const SrdfGroup& group, std::set<std::string>& visiting,
                       std::vector<std::string>& out) {
  if (!visiting.insert(group.name).second)
    f.fail(node, "group: SRDF group '" + group.name + "' contains itself");
  const Model& model = *robot.model;
  for (const auto& [base, tip] : group.chains) {
    try {
      const Chain chain(model, base, tip);
      for (const auto& j : chain.joint_names()) add_joint(model, j, out);
    } catch (const Error& e) {
      f.fail(node, "group: SRDF group '" + group.name + "': " + e.what());
    }
  }
  for (const auto& j : group.joints) {
    if (model.find_joint(j) < 0)
      f.fail(node, "group: SRDF group '" + group.name + "' names unknown joint '" + j + "'");
    add_joint(model, j, out);
  }
  for (const auto& l : group.links) {
    const int link = model.find_link(l);
    if (link < 0)
      f.fail(node, "group: SRDF group '" + group.name + "' names unknown link '" + l + "'");
    const int pj = model.links()[link].parent_joint;
    if (pj >= 0) add_joint(model, model.joints()[pj].name, out);
  }
  for (const auto& sub : group.subgroups) {
    const SrdfGroup* g = srdf.find_group(sub);
    if (!g)
      f.fail(node, "group: SRDF group '" + group.name + "' names unknown subgroup '" + sub + "'");
    srdf_group_joints(f, node, robot, srdf, *g, visiting, out);
  }
  visiting.erase(group.name);
}

std::vector<std::string> default_group(const Robot& robot) {
  std::vector<std::string> joints;
  const Model& model = *robot.model;
  if (robot.dual_arm) {
    std::set<int> q;
    q.insert(robot.dual_arm->left().q_indices().begin(), robot.dual_arm->left().q_indices().end());
    q.insert(robot.dual_arm->right().q_indices().begin(),
             robot.dual_arm->right().q_indices().end());
    for (int i : q) add_joint(model, model.q_names()[i], joints);
  } else {
    for (const auto& n : model.q_names()) add_joint(model, n, joints);
  }
  return joints;
}

struct GroupInfo {
  std::string name;
  std::vector<std::string> joints;
  PlanningGroup group;
};

GroupInfo resolve_group(const JobFile& f, const YAML::Node& node, const Robot& robot,
                        const Srdf* srdf) {
  GroupInfo g;
  const Model& model = *robot.model;
  if (!node.IsDefined() || node.IsNull()) {
    g.name = robot.dual_arm ? "dual_arm" : "all";
    g.joints = default_group(robot);
  } else if (node.IsScalar()) {
    g.name = node.as<std::string>();
    if (const SrdfGroup* sg = srdf ? srdf->find_group(g.name) : nullptr) {
      std::set<std::string> visiting;
      srdf_group_joints(f, node, robot, *srdf, *sg, visiting, g.joints);
    } else if (const NamedChain* c = robot.find_chain(g.name)) {
      for (const auto& j : c->chain.joint_names()) add_joint(model, j, g.joints);
    } else {
      std::vector<std::string> known;
      if (srdf)
        for (const auto& sg2 : srdf->groups) known.push_back(sg2.name);
      for (const auto& c2 : robot.chains) known.push_back(c2.name);
      f.fail(node, "group: unknown group or chain '" + g.name + "' (SRDF groups and chains: " +
                       (known.empty() ? std::string("none") : join(known)) + ")");
    }
  } else if (node.IsSequence()) {
    g.name = "joints";
    for (size_t i = 0; i < node.size(); ++i) {
      const std::string j = text(f, node[i], "group[" + std::to_string(i) + "]");
      const int index = model.find_joint(j);
      if (index < 0)
        f.fail(node[i], "group: unknown joint '" + j + "' (joints: " + join(model.q_names()) + ")");
      if (!model.joints()[index].is_independent())
        f.fail(node[i], "group: joint '" + j + "' is fixed or a mimic joint");
      if (std::find(g.joints.begin(), g.joints.end(), j) != g.joints.end())
        f.fail(node[i], "group: joint '" + j + "' listed twice");
      g.joints.push_back(j);
    }
  } else {
    f.fail(node, "group must be an SRDF group name, a chain name or a list of joint names");
  }
  if (g.joints.empty()) f.fail(node, "group '" + g.name + "' has no movable joints");
  try {
    g.group = make_group(model, g.name, g.joints);
  } catch (const Error& e) {
    f.fail(node, std::string("group: ") + e.what());
  }
  return g;
}

const SrdfGroupState* find_state(const Srdf* srdf, const std::string& name) {
  if (!srdf) return nullptr;
  for (const auto& s : srdf->group_states)
    if (s.name == name) return &s;
  return nullptr;
}

bool is_pose_goal(const YAML::Node& node) {
  return node.IsMap() && (node["pose"] || node["left"] || node["right"] || node["object"] ||
                          node["grasp_left"] || node["grasp_right"] || node["chain"]);
}

// Applies a joint-space specification (state name, list in group order, {joint: value}) to
// `full`. For goals, a map may only name group joints and a group state only sets group joints.
void apply_joint_spec(const JobFile& f, const YAML::Node& node, const std::string& what,
                      const Robot& robot, const Srdf* srdf, const GroupInfo& g, bool goal,
                      Eigen::VectorXd& full) {
  const Model& model = *robot.model;
  const auto in_group = [&](int q) {
    return std::find(g.group.q_indices.begin(), g.group.q_indices.end(), q) !=
           g.group.q_indices.end();
  };
  if (!node.IsDefined() || node.IsNull()) f.fail(node, what + " is missing");
  if (node.IsScalar()) {
    const std::string name = node.as<std::string>();
    const SrdfGroupState* state = find_state(srdf, name);
    if (!state) {
      std::vector<std::string> known;
      if (srdf)
        for (const auto& s : srdf->group_states) known.push_back(s.name);
      f.fail(node, what + ": unknown group state '" + name + "' (SRDF group states: " +
                       (known.empty() ? std::string("none") : join(known)) +
                       "); give a list of joint values or a {joint: value} map");
    }
    bool any = false;
    for (const auto& [joint, value] : state->joint_values) {
      const int j = model.find_joint(joint);
      if (j < 0 || !model.joints()[j].is_independent()) continue;
      const int q = model.joints()[j].q_index;
      if (goal && !in_group(q)) continue;
      full[q] = value;
      any = any || in_group(q);
    }
    if (goal && !any)
      f.fail(node, what + ": group state '" + name + "' sets none of the joints of group '" +
                       g.name + "'");
    return;
  }
  if (node.IsSequence()) {
    if (static_cast<int>(node.size()) != g.group.size())
      f.fail(node, what + " has " + std::to_string(node.size()) + " values, group '" + g.name +
                       "' has " + std::to_string(g.group.size()) + " joints (" +
                       join(g.joints, " ") + ")");
    for (int i = 0; i < g.group.size(); ++i)
      full[g.group.q_indices[i]] =
          number(f, node[i], what + "[" + std::to_string(i) + "] (" + g.joints[i] + ")");
    return;
  }
  if (node.IsMap()) {
    for (const auto& kv : node) {
      const std::string joint = kv.first.as<std::string>();
      const int j = model.find_joint(joint);
      if (j < 0)
        f.fail(kv.first,
               what + ": unknown joint '" + joint + "' (joints: " + join(model.q_names()) + ")");
      if (!model.joints()[j].is_independent())
        f.fail(kv.first, what + ": joint '" + joint + "' is fixed or a mimic joint");
      const int q = model.joints()[j].q_index;
      if (goal && !in_group(q))
        f.fail(kv.first, what + ": joint '" + joint + "' is not in group '" + g.name + "' (" +
                             join(g.joints, " ") + ")");
      full[q] = number(f, kv.second, what + "." + joint);
    }
    return;
  }
  f.fail(node,
         what + " must be a group state name, a list of joint values or a {joint: value} map");
}

PlanGoal parse_goal(const JobFile& f, const YAML::Node& node, const std::string& what,
                    const Robot& robot, const Srdf* srdf, const GroupInfo& g,
                    const Eigen::VectorXd& base) {
  PlanGoal goal;
  goal.where = f.at(node);
  if (!is_pose_goal(node)) {
    Eigen::VectorXd full = base;
    apply_joint_spec(f, node, what, robot, srdf, g, true, full);
    goal.kind = PlanGoalKind::Joints;
    goal.q = g.group.extract(full);
    return goal;
  }
  const auto ik_options = [&] {
    if (node["ik_solutions"]) {
      const long long n = integer(f, node["ik_solutions"], what + ".ik_solutions");
      if (n < 1 || n > 100) f.fail(node["ik_solutions"], what + ".ik_solutions must be in 1..100");
      goal.ik_solutions = static_cast<int>(n);
    }
    if (node["ik_timeout_ms"]) {
      goal.ik_timeout_ms = number(f, node["ik_timeout_ms"], what + ".ik_timeout_ms");
      if (!(goal.ik_timeout_ms > 0))
        f.fail(node["ik_timeout_ms"], what + ".ik_timeout_ms must be > 0");
    }
  };
  const auto group_has_any = [&](const std::vector<int>& q_indices, const std::string& label) {
    for (int q : q_indices)
      if (std::find(g.group.q_indices.begin(), g.group.q_indices.end(), q) !=
          g.group.q_indices.end())
        return;
    f.fail(node, what + ": " + label + " has no joint in group '" + g.name + "'");
  };
  if (node["pose"] || node["chain"]) {
    check_keys(f, node, what, {"pose", "chain", "ik_solutions", "ik_timeout_ms"});
    goal.kind = PlanGoalKind::Pose;
    goal.pose = pose_field(f, node, "pose", what);
    if (node["chain"]) {
      goal.chain = text(f, node["chain"], what + ".chain");
    } else if (robot.chains.size() == 1) {
      goal.chain = robot.chains[0].name;
    } else {
      std::vector<std::string> names;
      for (const auto& c : robot.chains) names.push_back(c.name);
      f.fail(node, what + ".chain is missing (chains: " + join(names) + ", or BASE:TIP)");
    }
    Chain chain;
    try {
      chain = robot.resolve_chain(goal.chain);
    } catch (const Error& e) {
      f.fail(node["chain"] ? node["chain"] : node, what + ".chain: " + e.what());
    }
    group_has_any(chain.q_indices(), "chain '" + goal.chain + "'");
    ik_options();
    return goal;
  }
  if (!robot.dual_arm)
    f.fail(node,
           what + ": robot '" + robot.name + "' is not a dual-arm robot (no dual_arm pairing)");
  std::vector<int> both = robot.dual_arm->left().q_indices();
  both.insert(both.end(), robot.dual_arm->right().q_indices().begin(),
              robot.dual_arm->right().q_indices().end());
  if (node["object"] || node["grasp_left"] || node["grasp_right"]) {
    check_keys(f, node, what,
               {"object", "grasp_left", "grasp_right", "ik_solutions", "ik_timeout_ms"});
    goal.kind = PlanGoalKind::HeldObject;
    goal.object = pose_field(f, node, "object", what);
    goal.grasp_left = pose_field(f, node, "grasp_left", what);
    goal.grasp_right = pose_field(f, node, "grasp_right", what);
  } else {
    check_keys(f, node, what, {"left", "right", "ik_solutions", "ik_timeout_ms"});
    goal.kind = PlanGoalKind::DualPose;
    goal.left = pose_field(f, node, "left", what);
    goal.right = pose_field(f, node, "right", what);
  }
  group_has_any(both, "the dual arm");
  ik_options();
  return goal;
}

CoordinatedMove parse_coordinated(const JobFile& f, const YAML::Node& node, const Robot& robot,
                                  const GroupInfo& g) {
  const std::string what = "coordinated";
  check_keys(f, node, what,
             {"object_from", "object_to", "grasp_left", "grasp_right", "steps", "ik_timeout_ms",
              "max_joint_step"});
  if (!robot.dual_arm)
    f.fail(node,
           what + ": robot '" + robot.name + "' is not a dual-arm robot (no dual_arm pairing)");
  CoordinatedMove c;
  c.object_from = pose_field(f, node, "object_from", what);
  c.object_to = pose_field(f, node, "object_to", what);
  c.grasp_left = pose_field(f, node, "grasp_left", what);
  c.grasp_right = pose_field(f, node, "grasp_right", what);
  if (node["steps"]) {
    const long long s = integer(f, node["steps"], what + ".steps");
    if (s < 1 || s > 10000) f.fail(node["steps"], what + ".steps must be in 1..10000");
    c.steps = static_cast<int>(s);
  }
  if (node["ik_timeout_ms"]) {
    c.ik_timeout_ms = number(f, node["ik_timeout_ms"], what + ".ik_timeout_ms");
    if (!(c.ik_timeout_ms > 0)) f.fail(node["ik_timeout_ms"], what + ".ik_timeout_ms must be > 0");
  }
  if (node["max_joint_step"]) {
    c.max_joint_step = number(f, node["max_joint_step"], what + ".max_joint_step");
    if (!(c.max_joint_step > 0))
      f.fail(node["max_joint_step"], what + ".max_joint_step must be > 0");
  }
  std::vector<int> both = robot.dual_arm->left().q_indices();
  both.insert(both.end(), robot.dual_arm->right().q_indices().begin(),
              robot.dual_arm->right().q_indices().end());
  bool any = false;
  for (int q : both)
    any = any || std::find(g.group.q_indices.begin(), g.group.q_indices.end(), q) !=
                     g.group.q_indices.end();
  if (!any) f.fail(node, what + ": group '" + g.name + "' has no joint of the dual arm");
  return c;
}

}  // namespace

// --- cache --------------------------------------------------------------------------------------

struct PlanJobCache::Impl {
  std::map<std::string, std::shared_ptr<const Robot>> robots;
  std::map<std::string, std::shared_ptr<const Srdf>> srdfs, generated;
  std::map<std::string, std::shared_ptr<const Scene>> scenes;
  std::map<std::string, std::shared_ptr<const CollisionModel>> models;
  std::map<std::string, std::unique_ptr<MotionPlanner>> planners;
  Stats stats;
};

PlanJobCache::PlanJobCache() : impl_(std::make_unique<Impl>()) {}
PlanJobCache::~PlanJobCache() = default;
const PlanJobCache::Stats& PlanJobCache::stats() const {
  return impl_->stats;
}

std::shared_ptr<const Robot> PlanJobCache::robot(const std::string& path) {
  auto it = impl_->robots.find(path);
  if (it != impl_->robots.end()) {
    ++impl_->stats.hits;
    return it->second;
  }
  auto r = std::make_shared<const Robot>(load_robot(path));
  ++impl_->stats.robots;
  impl_->robots[path] = r;
  return r;
}

std::shared_ptr<const Srdf> PlanJobCache::srdf_file(const std::string& path) {
  auto it = impl_->srdfs.find(path);
  if (it != impl_->srdfs.end()) {
    ++impl_->stats.hits;
    return it->second;
  }
  auto s = std::make_shared<const Srdf>(load_srdf_file(path));
  ++impl_->stats.srdfs;
  impl_->srdfs[path] = s;
  return s;
}

std::shared_ptr<const Srdf> PlanJobCache::generated_srdf(
    const std::string& robot_path, const std::shared_ptr<const Robot>& robot) {
  auto it = impl_->generated.find(robot_path);
  if (it != impl_->generated.end()) {
    ++impl_->stats.hits;
    return it->second;
  }
  auto s = std::make_shared<const Srdf>(generate_disabled_collisions(robot->model));
  ++impl_->stats.srdfs;
  impl_->generated[robot_path] = s;
  return s;
}

std::shared_ptr<const Scene> PlanJobCache::scene(const std::string& path) {
  auto it = impl_->scenes.find(path);
  if (it != impl_->scenes.end()) {
    ++impl_->stats.hits;
    return it->second;
  }
  auto s = std::make_shared<const Scene>(load_scene_file(path));
  ++impl_->stats.scenes;
  impl_->scenes[path] = s;
  return s;
}

namespace {
std::string model_key(const PlanJob& job) {
  const std::string srdf = !job.srdf_path.empty()         ? job.srdf_path
                           : job.robot && job.robot->srdf ? std::string("<robot>")
                                                          : std::string("<generated>");
  return job.robot_path + "\n" + srdf + "\n" + job.scene_path;
}
}  // namespace

std::shared_ptr<const CollisionModel> PlanJobCache::collision_model(const PlanJob& job) {
  const std::string key = model_key(job);
  auto it = impl_->models.find(key);
  if (it != impl_->models.end()) {
    ++impl_->stats.hits;
    return it->second;
  }
  const Scene empty;
  auto cm = std::make_shared<const CollisionModel>(job.robot->model, job.srdf.get(),
                                                   job.scene ? *job.scene : empty);
  ++impl_->stats.collision_models;
  impl_->models[key] = cm;
  return cm;
}

MotionPlanner& PlanJobCache::planner(const PlanJob& job) {
  const std::string key = model_key(job) + "\n" + join(job.group_joints, " ");
  auto it = impl_->planners.find(key);
  if (it != impl_->planners.end()) {
    ++impl_->stats.hits;
    it->second->set_base(job.base);
    return *it->second;
  }
  auto cm = collision_model(job);
  auto p = std::make_unique<MotionPlanner>(
      cm, make_group(*job.robot->model, job.group_name, job.group_joints), job.base);
  ++impl_->stats.planners;
  MotionPlanner& ref = *p;
  impl_->planners[key] = std::move(p);
  return ref;
}

// --- loading ------------------------------------------------------------------------------------

void check_plan_job_defaults(const nlohmann::json& defaults, const std::string& what) {
  PlannerParams p;
  SmoothingParams s;
  apply_defaults(defaults, what, &p, &s);
}

PlanJob load_plan_job(const std::string& path, const nlohmann::json& defaults,
                      PlanJobCache* cache) {
  PlanJobCache local;
  PlanJobCache& c = cache ? *cache : local;
  JobFile f(path);
  std::error_code ec;
  if (!fs::exists(path, ec)) throw Error(path + ": no such job file");
  if (!fs::is_regular_file(path, ec)) throw Error(path + ": not a regular file");
  YAML::Node root;
  try {
    root = YAML::LoadFile(path);
  } catch (const YAML::BadFile&) {
    throw Error(path + ": cannot open job file");
  } catch (const YAML::Exception& e) {
    throw Error(path + ":" + std::to_string(e.mark.line + 1) + ": invalid YAML: " + e.msg);
  }
  if (!root.IsMap()) f.fail(root, "a plan job must be a YAML mapping");
  check_keys(f, root, "the job",
             {"name", "description", "robot", "srdf", "scene", "group", "start", "goal", "goals",
              "coordinated", "planner", "smoothing"});

  PlanJob job;
  job.source = path;
  job.name = root["name"] ? text(f, root["name"], "name") : fs::path(path).stem().string();
  if (!file_safe_name(job.name))
    f.fail(root["name"] ? root["name"] : root,
           "name '" + job.name +
               "' must be letters, digits, '.', '_' or '-' (not starting with '.', at most 128)");
  if (root["description"] && !root["description"].IsScalar())
    f.fail(root["description"], "description must be a string");

  // Robot, SRDF, scene.
  const YAML::Node robot_node = root["robot"];
  const std::string robot_spec = robot_node ? text(f, robot_node, "robot") : "medarm";
  job.robot_path = resolve_robot(f, robot_node, robot_spec);
  try {
    job.robot = c.robot(job.robot_path);
  } catch (const Error& e) {
    f.fail(robot_node, std::string("robot: ") + e.what());
  }
  if (root["srdf"]) {
    job.srdf_path = resolve_relative(f, root["srdf"], "srdf", text(f, root["srdf"], "srdf"));
    try {
      job.srdf = c.srdf_file(job.srdf_path);
    } catch (const Error& e) {
      f.fail(root["srdf"], std::string("srdf: ") + e.what());
    }
  } else if (job.robot->srdf) {
    job.srdf = std::make_shared<const Srdf>(*job.robot->srdf);
  }
  if (root["scene"]) {
    job.scene_path = resolve_relative(f, root["scene"], "scene", text(f, root["scene"], "scene"));
    try {
      job.scene = c.scene(job.scene_path);
    } catch (const Error& e) {
      f.fail(root["scene"], std::string("scene: ") + e.what());
    }
  }
  const Robot& robot = *job.robot;
  const Srdf* named = job.srdf.get();  // groups and states come from the given SRDF only

  // Group, start, goals.
  const GroupInfo g = resolve_group(f, root["group"], robot, named);
  job.group_name = g.name;
  job.group_joints = g.joints;
  if (!root["start"]) f.fail(root, "start is missing (an SRDF group state, a list or a map)");
  job.base = robot.model->neutral_configuration();
  apply_joint_spec(f, root["start"], "start", robot, named, g, false, job.base);
  job.start = g.group.extract(job.base);

  const int forms =
      (root["goal"] ? 1 : 0) + (root["goals"] ? 1 : 0) + (root["coordinated"] ? 1 : 0);
  if (forms == 0) f.fail(root, "give one of goal, goals or coordinated");
  if (forms > 1) f.fail(root, "give only one of goal, goals or coordinated");
  if (root["goal"]) {
    job.goals.push_back(parse_goal(f, root["goal"], "goal", robot, named, g, job.base));
  } else if (root["goals"]) {
    const YAML::Node goals = root["goals"];
    if (!goals.IsSequence() || goals.size() == 0) f.fail(goals, "goals must be a non-empty list");
    for (size_t i = 0; i < goals.size(); ++i)
      job.goals.push_back(
          parse_goal(f, goals[i], "goals[" + std::to_string(i) + "]", robot, named, g, job.base));
  } else {
    job.coordinated = parse_coordinated(f, root["coordinated"], robot, g);
  }

  // Planner and smoothing: built-in defaults < manifest defaults < the job's own.
  try {
    apply_defaults(defaults, "batch defaults", &job.planner, &job.smoothing);
  } catch (const Error& e) {
    throw Error(path + ": " + e.what());
  }
  if (root["planner"])
    apply_yaml_fields(f, root["planner"], "planner", planner_fields(), job.planner,
                      set_planner_field);
  if (root["smoothing"])
    apply_yaml_fields(f, root["smoothing"], "smoothing", smoothing_fields(), job.smoothing,
                      set_smoothing_field);
  if (!job.srdf) job.srdf = c.generated_srdf(job.robot_path, job.robot);
  return job;
}

// --- running ------------------------------------------------------------------------------------

namespace {

nlohmann::json finite_or_null(double v) {
  return std::isfinite(v) ? nlohmann::json(v) : nlohmann::json(nullptr);
}

struct IkSetup {
  IkProblem problem;
  std::vector<int> var_q;  // variable -> full configuration index
};

// Bounds: chain joints outside the group are held at their start values; group joints are
// limited to the group bounds too.
IkSetup make_ik_setup(const PlanJob& job, const PlanningGroup& group, IkProblem problem) {
  IkSetup s;
  const Model& model = *job.robot->model;
  for (int v = 0; v < problem.num_variables(); ++v) {
    const int j = model.find_joint(problem.variable_names[v]);
    const int q = model.joints()[j].q_index;
    s.var_q.push_back(q);
    const auto it = std::find(group.q_indices.begin(), group.q_indices.end(), q);
    if (it == group.q_indices.end()) {
      problem.lower[v] = problem.upper[v] = job.base[q];
    } else {
      const int gi = static_cast<int>(it - group.q_indices.begin());
      problem.lower[v] = std::max(problem.lower[v], group.lower[gi]);
      problem.upper[v] = std::min(problem.upper[v], group.upper[gi]);
    }
  }
  s.problem = std::move(problem);
  return s;
}

Eigen::VectorXd seed_from(const IkSetup& s, const Eigen::VectorXd& full) {
  Eigen::VectorXd x(s.var_q.size());
  for (size_t v = 0; v < s.var_q.size(); ++v) x[v] = full[s.var_q[v]];
  return x;
}

Eigen::VectorXd full_from(const IkSetup& s, const Eigen::VectorXd& x, Eigen::VectorXd full) {
  for (size_t v = 0; v < s.var_q.size(); ++v) full[s.var_q[v]] = x[v];
  return full;
}

struct GoalIk {
  std::vector<Eigen::VectorXd> solutions;  // group coordinates, collision-free
  int converged = 0;                       // distinct solutions found (accepted or rejected)
  int in_collision = 0, too_close = 0, attempts = 0;
  double min_clearance = std::numeric_limits<double>::infinity();  // over the solutions kept
  std::string contact;  // a colliding pair of a rejected solution
  double time_s = 0.0;
};

GoalIk solve_goal(const PlanJob& job, MotionPlanner& planner, const PlanGoal& goal,
                  std::mt19937_64& rng) {
  const Clock::time_point t0 = Clock::now();
  GoalIk out;
  const Robot& robot = *job.robot;
  const std::vector<std::string>& names = robot.model->q_names();
  IkProblem problem;
  switch (goal.kind) {
    case PlanGoalKind::Pose:
      problem = IkProblem::single(goal.chain, robot.resolve_chain(goal.chain), goal.pose);
      break;
    case PlanGoalKind::DualPose:
      problem = IkProblem::dual_poses(*robot.dual_arm, names, goal.left, goal.right);
      break;
    case PlanGoalKind::HeldObject:
      problem = IkProblem::held_object(*robot.dual_arm, names, goal.object, goal.grasp_left,
                                       goal.grasp_right);
      break;
    default: throw Error("internal: not an IK goal");
  }
  const PlanningGroup& group = planner.group();
  IkSetup setup = make_ik_setup(job, group, std::move(problem));
  std::unique_ptr<IkSolver> solver = make_ik_solver("ceres", setup.problem);
  const double budget = goal.ik_solutions * goal.ik_timeout_ms * 1e-3;
  Eigen::VectorXd seed = seed_from(setup, job.base);
  std::uniform_real_distribution<double> unit(0.0, 1.0);
  std::vector<Eigen::VectorXd> seen;  // distinct converged solutions
  for (int attempt = 0; static_cast<int>(out.solutions.size()) < goal.ik_solutions; ++attempt) {
    const double remaining = budget - seconds_since(t0);
    if (remaining <= 0.0) break;
    if (attempt > 0)
      for (int v = 0; v < seed.size(); ++v) {
        const double lo = setup.problem.lower[v], hi = setup.problem.upper[v];
        seed[v] = std::isfinite(lo) && std::isfinite(hi) ? lo + (hi - lo) * unit(rng) : seed[v];
      }
    IkOptions options;
    options.timeout_s = std::min(goal.ik_timeout_ms * 1e-3, remaining);
    options.max_attempts = 1;
    options.rng_seed = rng();
    const IkResult r = solver->solve(seed, options);
    ++out.attempts;
    if (!r.success()) continue;
    const Eigen::VectorXd full = full_from(setup, r.q, job.base);
    const Eigen::VectorXd q = group.extract(full);
    bool duplicate = false;
    for (const auto& s : seen) duplicate = duplicate || (s - q).norm() < 1e-3;
    if (duplicate) continue;  // counted once, accepted or not
    seen.push_back(q);
    ++out.converged;
    if (!planner.valid(q)) {
      ++out.in_collision;
      Contact contact;
      if (planner.checker().in_collision(full, contact))
        out.contact = contact.a + " - " + contact.b;
      continue;
    }
    // A goal closer to a collision than the verification clearance can never be reached by a
    // verified path: not worth a goal state.
    const double clearance = planner.checker().clearance(full);
    if (!(clearance > job.planner.verify_clearance)) {
      ++out.too_close;
      continue;
    }
    out.min_clearance = std::min(out.min_clearance, clearance);
    out.solutions.push_back(q);
  }
  out.time_s = seconds_since(t0);
  return out;
}

struct RelativeError {
  double position = 0.0, orientation = 0.0;
};

RelativeError relative_error(const DualArm& arm, const Eigen::VectorXd& full,
                             const Eigen::Isometry3d& a_T_b) {
  Eigen::Isometry3d left, right;
  arm.poses(full, left, right);
  const Eigen::Isometry3d rel = left.inverse() * right;
  RelativeError e;
  e.position = (rel.translation() - a_T_b.translation()).norm();
  e.orientation = rotation_log(rel.linear() * a_T_b.linear().transpose()).norm();
  return e;
}

Eigen::Isometry3d interpolate(const Eigen::Isometry3d& a, const Eigen::Isometry3d& b, double s) {
  Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
  T.translation() = (1.0 - s) * a.translation() + s * b.translation();
  const Eigen::Quaterniond qa(a.linear()), qb(b.linear());
  T.linear() = qa.slerp(s, qb).normalized().toRotationMatrix();
  return T;
}

// The coordinated move's IK, reused for the waypoints and for densification.
struct Coordinated {
  const PlanJob* job = nullptr;
  IkSetup setup;
  std::unique_ptr<IkSolver> solver;
  Eigen::Isometry3d a_T_b;
  double ik_time_s = 0.0;
  bool solve(double s, const Eigen::VectorXd& seed_full, Eigen::VectorXd& full,
             std::string& message) {
    const CoordinatedMove& c = *job->coordinated;
    const Eigen::Isometry3d object = interpolate(c.object_from, c.object_to, s);
    solver->set_target(0, object * c.grasp_left.inverse());
    solver->set_target(1, object * c.grasp_right.inverse());
    IkOptions options;
    options.timeout_s = c.ik_timeout_ms * 1e-3;
    const Clock::time_point t0 = Clock::now();
    const IkResult r = solver->solve(seed_from(setup, seed_full), options);
    ik_time_s += seconds_since(t0);
    if (!r.success()) {
      message = std::string("held-object IK ") + to_string(r.status) + " (position error " +
                std::to_string(r.errors.position) + " m, relative " +
                std::to_string(r.errors.relative_position) + " m)";
      return false;
    }
    full = full_from(setup, r.q, seed_full);
    return true;
  }
};

struct Trajectory {
  std::vector<double> t;
  std::vector<Eigen::VectorXd> q;  // group coordinates
  double duration = 0.0;
  double min_clearance = std::numeric_limits<double>::infinity();
  int densify_rounds = 0;
  // The smooth curve could not be certified: the verified waypoints are followed exactly,
  // from rest to rest on every segment (stop_at_waypoints).
  bool stops_at_waypoints = false;
  double arc_length = 0.0;
  double fit_time_s = 0.0, verify_time_s = 0.0;  // summed over the densification rounds
  Eigen::VectorXd max_velocity;
};

// Verifies the polyline through the samples; returns the index k of the first pair (k, k+1)
// that fails, or -1. `pairs`: MotionPlanner::verify_segment on every consecutive pair.
// Otherwise blocks of up to 64 samples are certified at once: with e_j the largest deviation of
// joint j of the block's samples from the chord between its end samples (at the same fraction),
// every point of the sample polyline lies within D = sum_j e_j lever_j (CollisionModel::
// lever_arms) of a chord point in the workspace, so the chord passing verify_segment with
// min_distance 2 d_min + 4 D (it then keeps d_min + 2 D continuously) keeps the polyline
// d_min away from every obstacle and body pair, at least what the pairwise check guarantees.
// Blocks that fail are halved down to single pairs, which are checked as in `pairs`.
// min_clearance gets the smallest distance seen at the checked states (less 2 D for blocks).
long verify_samples(MotionPlanner& planner, const std::vector<TrajectorySample>& samples,
                    double d_min, bool pairs, double& min_clearance) {
  const PlanningGroup& group = planner.group();
  const Eigen::VectorXd& lever_full = planner.checker().model().lever_arms();
  Eigen::VectorXd lever(group.size());
  for (int i = 0; i < group.size(); ++i) lever[i] = lever_full[group.q_indices[i]];
  const long last = static_cast<long>(samples.size()) - 1;
  constexpr long kMaxBlock = 64;
  long k0 = 0, block = pairs ? 1 : kMaxBlock;
  Eigen::VectorXd deviation(group.size());
  while (k0 < last) {
    const long k1 = std::min(k0 + block, last);
    const Eigen::VectorXd& a = samples[k0].position;
    const Eigen::VectorXd& b = samples[k1].position;
    if (k1 == k0 + 1) {
      if (!planner.verify_segment(a, b, d_min, &min_clearance)) return k0;
    } else {
      deviation.setZero();
      for (long k = k0 + 1; k < k1; ++k) {
        const double lambda = static_cast<double>(k - k0) / static_cast<double>(k1 - k0);
        deviation = deviation.cwiseMax((samples[k].position - (a + lambda * (b - a))).cwiseAbs());
      }
      const double D = deviation.dot(lever);
      double seen = std::numeric_limits<double>::infinity();
      if (!planner.verify_segment(a, b, 2.0 * d_min + 4.0 * D, &seen)) {
        block = std::max(1L, block / 2);
        continue;
      }
      min_clearance = std::min(min_clearance, seen - 2.0 * D);
    }
    k0 = k1;
    if (!pairs) block = std::min(kMaxBlock, block * 2);
  }
  return -1;
}

// The verified waypoint polyline itself as a trajectory: every segment a straight line through
// the feed-rate planner from rest to rest. Slower than one smooth curve, but every sample lies
// on a segment the planner verified (the samples are verified again all the same).
std::string stop_at_waypoints(const std::vector<Eigen::VectorXd>& wps, const FeedrateParams& fp,
                              MotionPlanner& planner, double clearance, bool pairs,
                              Trajectory& out) {
  const Clock::time_point t0 = Clock::now();
  std::vector<TrajectorySample> samples;
  Eigen::VectorXd max_velocity = Eigen::VectorXd::Zero(static_cast<Eigen::Index>(wps[0].size()));
  double t_end = 0.0, length = 0.0;
  for (size_t k = 1; k < wps.size(); ++k) {
    Eigen::MatrixXd W(wps[k].size(), 2);
    W.col(0) = wps[k - 1];
    W.col(1) = wps[k];
    const TrajectoryResult r = plan_trajectory(fit_nurbs(W).curve, fp);
    if (r.status != TrajectoryStatus::Success)
      return "feed-rate planning of segment " + std::to_string(k) + " failed: " + r.message;
    for (size_t s = samples.empty() ? 0 : 1; s < r.samples.size(); ++s) {
      samples.push_back(r.samples[s]);
      samples.back().t += t_end;
    }
    t_end += r.duration;
    length += r.path_length;
    max_velocity = max_velocity.cwiseMax(r.max_velocity);
  }
  out.fit_time_s += seconds_since(t0);
  const Clock::time_point t_verify = Clock::now();
  double min_clearance = std::numeric_limits<double>::infinity();
  const long bad = verify_samples(planner, samples, clearance, pairs, min_clearance);
  out.verify_time_s += seconds_since(t_verify);
  if (bad >= 0)
    return "the waypoint polyline's samples at t = " + std::to_string(samples[bad].t) +
           " s fail the verification";
  out.stops_at_waypoints = true;
  out.duration = t_end;
  out.arc_length = length;
  out.min_clearance = min_clearance;
  out.max_velocity = max_velocity;
  for (const auto& s : samples) {
    out.t.push_back(s.t);
    out.q.push_back(s.position);
  }
  return "";
}

// `clearance`: the d_min the waypoints were verified with (PlanResult::verify_clearance).
std::string smooth(const PlanJob& job, MotionPlanner& planner, std::vector<Eigen::VectorXd> wps,
                   std::vector<double>* params, Coordinated* coordinated, double clearance,
                   Trajectory& out) {
  const PlanningGroup& group = planner.group();
  const SmoothingParams& sp = job.smoothing;
  const int n = group.size();
  const Model& model = planner.checker().model().model();
  Eigen::VectorXd vmax(n);
  for (int i = 0; i < n; ++i) {
    const double v = model.velocity_limits()[group.q_indices[i]];
    vmax[i] = (std::isfinite(v) && v > 0 ? v : 1.0) * sp.velocity_scale;
  }
  // Drop repeated waypoints (a fit needs distinct consecutive points).
  {
    std::vector<Eigen::VectorXd> clean{wps.front()};
    std::vector<double> clean_params;
    if (params) clean_params.push_back(params->front());
    for (size_t k = 1; k < wps.size(); ++k)
      if ((wps[k] - clean.back()).cwiseAbs().maxCoeff() > 1e-9) {
        clean.push_back(wps[k]);
        if (params) clean_params.push_back((*params)[k]);
      }
    wps.swap(clean);
    if (params) params->swap(clean_params);
  }
  const std::vector<Eigen::VectorXd> verified = wps;  // before any densification
  out = Trajectory();
  out.max_velocity = Eigen::VectorXd::Zero(n);
  if (wps.size() < 2) {
    out.t = {0.0};
    out.q = {wps.front()};
    out.min_clearance = 0.0;
    return "";
  }
  if (!sp.enabled) {
    double t = 0.0;
    out.t.push_back(0.0);
    out.q.push_back(wps.front());
    for (size_t k = 1; k < wps.size(); ++k) {
      t += ((wps[k] - wps[k - 1]).cwiseAbs().cwiseQuotient(vmax)).maxCoeff();
      out.t.push_back(t);
      out.q.push_back(wps[k]);
      out.arc_length += (wps[k] - wps[k - 1]).norm();
    }
    out.duration = t;
    out.max_velocity = vmax;
    return "";
  }
  FeedrateParams fp;
  fp.sample_period = sp.sample_period;
  fp.chord_tolerance = sp.chord_tolerance;
  fp.axis_velocity = vmax;
  fp.axis_acceleration = Eigen::VectorXd::Constant(n, sp.acceleration);
  fp.axis_jerk = Eigen::VectorXd::Constant(n, sp.jerk);
  fp.max_feed = fp.axis_velocity.norm();
  fp.max_path_acceleration = fp.axis_acceleration.norm();
  fp.max_path_jerk = fp.axis_jerk.norm();
  std::string problem;
  double fit_time = 0.0, verify_time = 0.0;
  for (int round = 0;; ++round) {
    Eigen::MatrixXd W(n, static_cast<Eigen::Index>(wps.size()));
    for (size_t k = 0; k < wps.size(); ++k) W.col(static_cast<Eigen::Index>(k)) = wps[k];
    const Clock::time_point t_fit = Clock::now();
    // End tangents along the first and last segments (the fit's default, the Bessel estimate,
    // can point the curve past the end waypoints' neighbourhood): on 145 MotionBenchMaker paths
    // fewer densification rounds and 6 % shorter durations.
    NurbsFitParams fit_params;
    {
      const Eigen::Index m = W.cols();
      double length = 0.0;
      for (Eigen::Index k = 1; k < m; ++k) length += (W.col(k) - W.col(k - 1)).norm();
      const Eigen::VectorXd first = W.col(1) - W.col(0), end = W.col(m - 1) - W.col(m - 2);
      fit_params.start_tangent = Eigen::VectorXd(first * (length / first.norm()));
      fit_params.end_tangent = Eigen::VectorXd(end * (length / end.norm()));
    }
    const NurbsFitResult fit = fit_nurbs(W, fit_params);
    // The interpolating fit can bulge past a joint limit next to waypoints at (or near) it. A
    // B-spline lies in the convex hull of its control points, so with them clamped to the joint
    // box the whole curve stays within the limits; it then passes a hair off those waypoints,
    // which the sample verification below covers like any other deviation.
    NurbsCurve curve = fit.curve;
    {
      Eigen::MatrixXd P = fit.curve.control_points();
      bool clamped = false;
      for (Eigen::Index j = 0; j < P.cols(); ++j)
        for (int i = 0; i < n; ++i) {
          const double c = std::clamp(P(i, j), group.lower[i], group.upper[i]);
          clamped = clamped || c != P(i, j);
          P(i, j) = c;
        }
      if (clamped)
        curve = NurbsCurve(fit.curve.degree(), fit.curve.knots(), P, fit.curve.weights());
    }
    const TrajectoryResult r = plan_trajectory(curve, fp);
    fit_time += seconds_since(t_fit);
    if (r.status != TrajectoryStatus::Success) return "feed-rate planning failed: " + r.message;
    const Clock::time_point t_verify = Clock::now();
    problem.clear();
    double min_clearance = std::numeric_limits<double>::infinity();
    for (size_t k = 0; k < r.samples.size() && problem.empty(); ++k) {
      const Eigen::VectorXd& q = r.samples[k].position;
      for (int i = 0; i < n; ++i)
        if (q[i] < group.lower[i] - 1e-9 || q[i] > group.upper[i] + 1e-9) {
          problem = "sample at t = " + std::to_string(r.samples[k].t) + " s: joint '" +
                    group.joint_names[i] + "' = " + std::to_string(q[i]) + " is outside its limits";
          break;
        }
    }
    if (problem.empty()) {
      const long bad =
          verify_samples(planner, r.samples, clearance, !sp.verify_blocks, min_clearance);
      if (bad >= 0)
        problem = "the motion between samples at t = " + std::to_string(r.samples[bad].t) +
                  " and " + std::to_string(r.samples[bad + 1].t) + " s comes closer than " +
                  std::to_string(clearance * 1e3) + " mm to a collision";
    }
    verify_time += seconds_since(t_verify);
    if (problem.empty()) {
      out.fit_time_s = fit_time;
      out.verify_time_s = verify_time;
      out.densify_rounds = round;
      out.duration = r.duration;
      out.arc_length = r.path_length;
      out.min_clearance = min_clearance;
      out.max_velocity = r.max_velocity;
      for (const auto& s : r.samples) {
        out.t.push_back(s.t);
        out.q.push_back(s.position);
      }
      return "";
    }
    if (round >= sp.max_densify) {
      const std::string failed = problem + " (after " + std::to_string(round) +
                                 " densification rounds, " + std::to_string(wps.size()) +
                                 " waypoints)";
      // A path (not a coordinated move, whose held object needs the IK waypoints): follow the
      // verified waypoints, stopping at each.
      if (params || coordinated) return failed;
      out = Trajectory();
      out.fit_time_s = fit_time;
      out.verify_time_s = verify_time;
      out.densify_rounds = round;
      const std::string fallback =
          stop_at_waypoints(verified, fp, planner, clearance, !sp.verify_blocks, out);
      return fallback.empty() ? "" : failed + "; stopping at the waypoints: " + fallback;
    }
    // Densify: the midpoint of every segment.
    std::vector<Eigen::VectorXd> dense{wps.front()};
    std::vector<double> dense_params;
    if (params) dense_params.push_back(params->front());
    for (size_t k = 1; k < wps.size(); ++k) {
      Eigen::VectorXd mid = 0.5 * (wps[k - 1] + wps[k]);
      if (params && coordinated) {
        const double s = 0.5 * ((*params)[k - 1] + (*params)[k]);
        Eigen::VectorXd full = job.base;
        group.insert(mid, full);
        Eigen::VectorXd solved;
        std::string ignored;
        if (coordinated->solve(s, full, solved, ignored)) {
          const Eigen::VectorXd q = group.extract(solved);
          if ((q - mid).cwiseAbs().maxCoeff() < job.coordinated->max_joint_step) mid = q;
        }
        dense_params.push_back(s);
      }
      dense.push_back(mid);
      dense.push_back(wps[k]);
      if (params) dense_params.push_back((*params)[k]);
    }
    wps.swap(dense);
    if (params) params->swap(dense_params);
  }
}

std::string trajectory_csv(const std::vector<std::string>& joints, const Trajectory& tr) {
  std::string out = "t";
  for (const auto& j : joints) out += "," + j;
  out += "\n";
  char buffer[40];
  for (size_t k = 0; k < tr.t.size(); ++k) {
    std::snprintf(buffer, sizeof buffer, "%.9g", tr.t[k]);
    out += buffer;
    for (Eigen::Index i = 0; i < tr.q[k].size(); ++i) {
      std::snprintf(buffer, sizeof buffer, ",%.12g", tr.q[k][i]);
      out += buffer;
    }
    out += "\n";
  }
  return out;
}

}  // namespace

SmoothingReport smooth_path(const SmoothingParams& params, MotionPlanner& planner,
                            const std::vector<Eigen::VectorXd>& waypoints, double clearance) {
  SmoothingReport report;
  if (waypoints.empty()) {
    report.problem = "no waypoints";
    return report;
  }
  PlanJob job;  // smooth() reads only the smoothing parameters of a job without coordination
  job.smoothing = params;
  Trajectory tr;
  const Clock::time_point t0 = Clock::now();
  report.problem = smooth(job, planner, waypoints, nullptr, nullptr, clearance, tr);
  report.time_s = seconds_since(t0);
  report.ok = report.problem.empty();
  if (!report.ok) return report;
  report.samples = static_cast<int>(tr.t.size());
  report.densify_rounds = tr.densify_rounds;
  report.stops_at_waypoints = tr.stops_at_waypoints;
  report.duration_s = tr.duration;
  report.min_clearance = tr.min_clearance;
  // Limits from the samples themselves (central differences), not from the planner's figures.
  const PlanningGroup& group = planner.group();
  const Model& model = planner.checker().model().model();
  for (size_t k = 1; k + 1 < tr.t.size(); ++k) {
    const double h0 = tr.t[k] - tr.t[k - 1], h1 = tr.t[k + 1] - tr.t[k];
    if (!(h0 > 0.0 && h1 > 0.0)) continue;
    for (int i = 0; i < group.size(); ++i) {
      const double v = (tr.q[k + 1][i] - tr.q[k - 1][i]) / (h0 + h1);
      const double a = 2.0 *
                       ((tr.q[k + 1][i] - tr.q[k][i]) / h1 - (tr.q[k][i] - tr.q[k - 1][i]) / h0) /
                       (h0 + h1);
      const double limit = model.velocity_limits()[group.q_indices[i]];
      if (std::isfinite(limit) && limit > 0.0)
        report.max_velocity_ratio = std::max(report.max_velocity_ratio, std::abs(v) / limit);
      report.max_acceleration_ratio =
          std::max(report.max_acceleration_ratio, std::abs(a) / params.acceleration);
    }
  }
  return report;
}

PlanJobReport run_plan_job(const PlanJob& job, const std::string& out_dir, PlanJobCache* cache) {
  const Clock::time_point t_job = Clock::now();
  PlanJobCache local;
  PlanJobCache& c = cache ? *cache : local;
  PlanJobReport report;
  nlohmann::json& j = report.json;
  j["name"] = job.name;
  j["job_file"] = job.source;
  j["robot"] = job.robot ? job.robot->name : "";
  j["group"] = job.group_name;
  j["joints"] = job.group_joints;
  j["planner"] = job.coordinated ? std::string("coordinated") : job.planner.planner;
  j["seed"] = job.planner.seed;
  j["time_limit_s"] = job.planner.time_limit;
  for (const char* key : {"planning_time_s", "simplification_time_s", "verification_time_s",
                          "smoothing_time_s", "ik_time_s", "path_length", "duration_s"})
    j[key] = 0.0;
  j["waypoints"] = 0;
  j["samples"] = 0;
  j["restarts"] = 0;
  j["strategy"] = nullptr;  // PlanResult::strategy: whole group, chains at once, chain by chain
  j["goal_index"] = -1;
  j["goals"] = job.coordinated ? 0 : static_cast<int>(job.goals.size());
  j["goal_states"] = 0;
  j["min_clearance_m"] = nullptr;
  j["trajectory"] = nullptr;

  std::vector<Eigen::VectorXd> waypoints;
  double verified_clearance = job.planner.verify_clearance;  // lowered by plan() at close goals
  Trajectory trajectory;
  std::string status, message;
  MotionPlanner* planner = nullptr;
  CollisionCounters counters0;
  Coordinated coordinated;
  std::vector<double> coordinated_params;
  try {
    if (!job.robot) throw Error("job '" + job.name + "' has no robot loaded");
    planner = &c.planner(job);
    planner->set_base(job.base);
    counters0 = planner->checker().counters();
    const PlanningGroup& group = planner->group();
    double ik_time = 0.0;

    // The start first: an invalid start fails fast, before any IK.
    std::string bad_start;
    for (int i = 0; i < group.size() && bad_start.empty(); ++i)
      if (job.start[i] < group.lower[i] - 1e-9 || job.start[i] > group.upper[i] + 1e-9)
        bad_start = "start: joint '" + group.joint_names[i] +
                    "' = " + std::to_string(job.start[i]) + " is outside its limits [" +
                    std::to_string(group.lower[i]) + ", " + std::to_string(group.upper[i]) + "]";
    Contact contact;
    if (bad_start.empty() && planner->checker().in_collision(job.base, contact))
      bad_start = "start is in collision (" + contact.a + " - " + contact.b + ")";

    if (!bad_start.empty()) {
      status = "invalid_start";
      message = bad_start;
    } else if (job.coordinated) {
      const CoordinatedMove& cm = *job.coordinated;
      const DualArm& arm = *job.robot->dual_arm;
      coordinated.job = &job;
      coordinated.setup =
          make_ik_setup(job, group,
                        IkProblem::held_object(arm, job.robot->model->q_names(), cm.object_from,
                                               cm.grasp_left, cm.grasp_right));
      coordinated.solver = make_ik_solver("ceres", coordinated.setup.problem);
      coordinated.a_T_b = cm.grasp_left * cm.grasp_right.inverse();
      Eigen::VectorXd full = job.base;
      double max_pos = 0.0, max_ori = 0.0;
      double clearance = std::numeric_limits<double>::infinity();
      double verify_time = 0.0;
      for (int k = 0; k <= cm.steps && status.empty(); ++k) {
        const double s = static_cast<double>(k) / cm.steps;
        Eigen::VectorXd solved;
        std::string why;
        if (!coordinated.solve(s, full, solved, why)) {
          status = "ik_failed";
          message = "coordinated step " + std::to_string(k) + " of " + std::to_string(cm.steps) +
                    ": " + why;
          break;
        }
        const Eigen::VectorXd q = group.extract(solved);
        if (!planner->valid(q)) {
          Contact hit;
          planner->checker().in_collision(solved, hit);
          status = "no_solution";
          message = "coordinated step " + std::to_string(k) + " is in collision (" + hit.a + " - " +
                    hit.b + ")";
          break;
        }
        if (k > 0) {
          const double jump = (q - waypoints.back()).cwiseAbs().maxCoeff();
          if (jump > cm.max_joint_step) {
            status = "ik_failed";
            message = "coordinated step " + std::to_string(k) + ": the IK solution jumps " +
                      std::to_string(jump) + " rad from the previous step (max_joint_step " +
                      std::to_string(cm.max_joint_step) + ")";
            break;
          }
          const Clock::time_point tv = Clock::now();
          const bool ok = planner->verify_segment(waypoints.back(), q, job.planner.verify_clearance,
                                                  &clearance);
          verify_time += seconds_since(tv);
          if (!ok) {
            status = "no_solution";
            message = "coordinated segment " + std::to_string(k - 1) + " -> " + std::to_string(k) +
                      " comes closer than " + std::to_string(job.planner.verify_clearance * 1e3) +
                      " mm to a collision";
            break;
          }
        }
        const RelativeError e = relative_error(arm, solved, coordinated.a_T_b);
        max_pos = std::max(max_pos, e.position);
        max_ori = std::max(max_ori, e.orientation);
        waypoints.push_back(q);
        coordinated_params.push_back(s);
        full = solved;
      }
      ik_time = coordinated.ik_time_s;
      j["verification_time_s"] = verify_time;
      j["max_relative_position_error"] = max_pos;
      j["max_relative_orientation_error"] = max_ori;
      j["steps"] = cm.steps;
      if (status.empty()) {
        j["path_length"] = path_length(waypoints);
        j["min_clearance_m"] = finite_or_null(clearance);
        j["waypoints"] = waypoints.size();
      }
    } else {
      // Goal states: joint goals as given, pose goals through IK.
      std::vector<Eigen::VectorXd> goal_states;
      std::vector<int> goal_of;  // goal state -> job goal index
      std::vector<std::string> ik_problems;
      int ik_goals = 0;
      std::mt19937_64 rng(job.planner.seed * 1000003ULL + 17);
      nlohmann::json ik_json = nlohmann::json::array();
      for (size_t gi = 0; gi < job.goals.size(); ++gi) {
        const PlanGoal& goal = job.goals[gi];
        if (goal.kind == PlanGoalKind::Joints) {
          goal_states.push_back(goal.q);
          goal_of.push_back(static_cast<int>(gi));
          continue;
        }
        ++ik_goals;
        const GoalIk ik = solve_goal(job, *planner, goal, rng);
        ik_time += ik.time_s;
        ik_json.push_back({{"goal", gi},
                           {"solutions", ik.solutions.size()},
                           {"converged", ik.converged},
                           {"in_collision", ik.in_collision},
                           {"too_close", ik.too_close},
                           {"min_clearance_m", finite_or_null(ik.min_clearance)},
                           {"attempts", ik.attempts},
                           {"time_s", ik.time_s}});
        if (ik.solutions.empty())
          ik_problems.push_back(
              "goal " + std::to_string(gi) + " (" + goal.where + "): " +
              (ik.converged == 0
                   ? "IK did not converge in " + std::to_string(ik.attempts) + " attempts"
                   : std::to_string(ik.converged) + " IK solutions, " +
                         std::to_string(ik.in_collision) + " in collision" +
                         (ik.contact.empty() ? std::string() : " (" + ik.contact + ")") + ", " +
                         std::to_string(ik.too_close) + " closer than the verification clearance"));
        for (const auto& q : ik.solutions) {
          goal_states.push_back(q);
          goal_of.push_back(static_cast<int>(gi));
        }
      }
      // Nearest goal states first: the planner takes the first goal it can reach in a straight
      // line, and a far IK branch (a flipped elbow) makes a needlessly long move.
      {
        std::vector<size_t> order(goal_states.size());
        for (size_t k = 0; k < order.size(); ++k) order[k] = k;
        std::stable_sort(order.begin(), order.end(), [&](size_t a, size_t b) {
          return (goal_states[a] - job.start).norm() < (goal_states[b] - job.start).norm();
        });
        std::vector<Eigen::VectorXd> sorted_states;
        std::vector<int> sorted_goal_of;
        for (size_t k : order) {
          sorted_states.push_back(goal_states[k]);
          sorted_goal_of.push_back(goal_of[k]);
        }
        goal_states.swap(sorted_states);
        goal_of.swap(sorted_goal_of);
      }
      // MotionPlanner takes the first goal its discrete motion check reaches in a straight line
      // and, when the continuous verification rejects that line, replans finer and takes the
      // same line again. Goal states whose straight line grazes an obstacle that way are dropped
      // while others remain (they stay reachable through the remaining goals' alternatives).
      if (goal_states.size() > 1) {
        const double finest =
            job.planner.resolution / std::pow(4.0, std::max(0, job.planner.max_replans));
        std::vector<Eigen::VectorXd> kept;
        std::vector<int> kept_goal_of;
        int grazing = 0;
        for (size_t k = 0; k < goal_states.size(); ++k) {
          const bool graze =
              planner->motion_valid(job.start, goal_states[k], finest) &&
              !planner->verify_segment(job.start, goal_states[k], job.planner.verify_clearance);
          if (graze) {
            ++grazing;
            continue;
          }
          kept.push_back(goal_states[k]);
          kept_goal_of.push_back(goal_of[k]);
        }
        if (!kept.empty() && grazing > 0) {
          goal_states.swap(kept);
          goal_of.swap(kept_goal_of);
          j["grazing_goal_states_dropped"] = grazing;
        }
      }
      if (ik_goals) j["ik"] = ik_json;
      j["goal_states"] = goal_states.size();
      if (goal_states.empty()) {
        status = "ik_failed";
        message = "no collision-free IK solution: " + join(ik_problems, "; ");
      } else {
        const PlanResult r = planner->plan(job.start, goal_states, job.planner);
        verified_clearance = r.verify_clearance;
        j["verify_clearance_m"] = r.verify_clearance;
        j["planning_time_s"] = r.planning_time_s;
        j["simplification_time_s"] = r.simplification_time_s;
        j["verification_time_s"] = r.verification_time_s;
        j["restarts"] = r.restarts;
        j["replans"] = r.replans;
        j["strategy"] = r.strategy;
        j["raw_waypoints"] = r.raw_waypoints;
        j["motion_checks"] = r.motion_checks;
        if (r.goal_index >= 0) {
          j["goal_index"] = goal_of[r.goal_index];
          j["goal_state_index"] = r.goal_index;
        }
        if (r.status == PlanStatus::Solved) {
          waypoints = r.path;
          j["path_length"] = r.path_length;
          j["waypoints"] = r.path.size();
          j["min_clearance_m"] = finite_or_null(r.min_clearance);
        } else {
          status = to_string(r.status);
          message = r.message;
          if (r.status == PlanStatus::InvalidGoal && !ik_problems.empty())
            message += "; " + join(ik_problems, "; ");
        }
      }
    }
    j["ik_time_s"] = ik_time;

    if (status.empty()) {
      nlohmann::json path = nlohmann::json::array();
      for (const auto& q : waypoints)
        path.push_back(std::vector<double>(q.data(), q.data() + q.size()));
      j["path"] = path;  // the verified waypoints, group coordinates
      const Clock::time_point t_smooth = Clock::now();
      const std::string problem =
          smooth(job, *planner, waypoints, job.coordinated ? &coordinated_params : nullptr,
                 job.coordinated ? &coordinated : nullptr, verified_clearance, trajectory);
      j["smoothing_time_s"] = seconds_since(t_smooth);
      if (!problem.empty()) {
        status = "smoothing_failed";
        message = "smoothing: " + problem;
      } else {
        status = "solved";
        message = job.coordinated
                      ? "coordinated move of " + std::to_string(job.coordinated->steps) +
                            " steps, every segment verified"
                      : "solved by " + job.planner.planner + ", path verified";
        j["duration_s"] = trajectory.duration;
        j["samples"] = trajectory.t.size();
        j["densify_rounds"] = trajectory.densify_rounds;
        j["stops_at_waypoints"] = trajectory.stops_at_waypoints;
        j["smoothing_fit_time_s"] = trajectory.fit_time_s;
        j["smoothing_verify_time_s"] = trajectory.verify_time_s;
        j["trajectory_min_clearance_m"] = finite_or_null(trajectory.min_clearance);
        j["trajectory_arc_length"] = trajectory.arc_length;
        j["smoothing"] = job.smoothing.enabled;
        j["sample_period_s"] = job.smoothing.sample_period;
        std::vector<double> vmax(trajectory.max_velocity.data(),
                                 trajectory.max_velocity.data() + trajectory.max_velocity.size());
        j["max_joint_velocity"] = vmax;
        if (job.coordinated) {
          double pos = 0.0, ori = 0.0;
          Eigen::VectorXd full = job.base;
          for (const auto& q : trajectory.q) {
            group.insert(q, full);
            const RelativeError e = relative_error(*job.robot->dual_arm, full, coordinated.a_T_b);
            pos = std::max(pos, e.position);
            ori = std::max(ori, e.orientation);
          }
          j["trajectory_max_relative_position_error"] = pos;
          j["trajectory_max_relative_orientation_error"] = ori;
        }
      }
    }
  } catch (const std::exception& e) {
    status = "error";
    message = e.what();
  }
  if (planner) {
    const CollisionCounters& c1 = planner->checker().counters();
    j["collision_checks"] = c1.states - counters0.states;
    j["narrow_phase_tests"] = c1.narrow - counters0.narrow;
    j["fcl_calls"] = c1.fcl_calls - counters0.fcl_calls;
  }
  report.status = status;
  report.message = message;
  j["status"] = status;
  j["message"] = message;

  std::error_code ec;
  fs::create_directories(out_dir, ec);
  if (!fs::is_directory(out_dir, ec)) throw Error(out_dir + ": cannot create the output folder");
  const fs::path csv = fs::path(out_dir) / (job.name + ".csv");
  const fs::path json = fs::path(out_dir) / (job.name + ".json");
  if (status == "solved") {
    write_file_atomically(csv.string(), trajectory_csv(job.group_joints, trajectory));
    report.trajectory_csv = csv.string();
    j["trajectory"] = csv.filename().string();
  } else {
    fs::remove(csv, ec);  // a stale trajectory must not pass for this run's
  }
  j["total_time_s"] = seconds_since(t_job);
  write_file_atomically(json.string(), j.dump(2) + "\n");
  report.report_json = json.string();
  return report;
}

}  // namespace trajcal
