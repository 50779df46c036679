#include "problems/robot.hpp"

#include <yaml-cpp/yaml.h>

#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <set>
#include <sstream>

#include "problems/dh.hpp"
#include "problems/error.hpp"
#include "problems/urdf_loader.hpp"
#include "problems/yaml_location.hpp"

namespace fs = std::filesystem;

namespace trajcal {

// ---------------------------------------------------------------------------------------
// DualArm

DualArm::DualArm(const Model& model, std::string left_name, Chain left, std::string right_name,
                 Chain right)
    : left_(std::move(left)),
      right_(std::move(right)),
      left_name_(std::move(left_name)),
      right_name_(std::move(right_name)),
      nq_(model.nq()) {
  if (left_.base_frame() != right_.base_frame())
    throw Error("dual arm: chains '" + left_name_ + "' and '" + right_name_ +
                "' must start at the same base frame (" + left_.base_frame() + " vs " +
                right_.base_frame() + ")");
  for (int i : left_.q_indices())
    for (int j : right_.q_indices())
      if (i == j) shared_q_.push_back(i);
}

namespace {
// Chains hold at most a few dozen joints; gather into a stack buffer so FK stays
// allocation-free.
constexpr int kMaxChainDof = 64;

Eigen::Isometry3d chain_pose_from_full(const Chain& chain,
                                       const Eigen::Ref<const Eigen::VectorXd>& q) {
  Eigen::Matrix<double, Eigen::Dynamic, 1, 0, kMaxChainDof, 1> qc(chain.dof());
  for (int i = 0; i < chain.dof(); ++i) qc[i] = q[chain.q_indices()[i]];
  return chain.tip_pose(qc);
}
}  // namespace

Eigen::Isometry3d DualArm::left_pose(const Eigen::Ref<const Eigen::VectorXd>& q) const {
  return chain_pose_from_full(left_, q);
}
Eigen::Isometry3d DualArm::right_pose(const Eigen::Ref<const Eigen::VectorXd>& q) const {
  return chain_pose_from_full(right_, q);
}
void DualArm::poses(const Eigen::Ref<const Eigen::VectorXd>& q, Eigen::Isometry3d& left,
                    Eigen::Isometry3d& right) const {
  left = chain_pose_from_full(left_, q);
  right = chain_pose_from_full(right_, q);
}

// ---------------------------------------------------------------------------------------
// Robot

const NamedChain* Robot::find_chain(const std::string& name) const {
  for (const NamedChain& c : chains)
    if (c.name == name) return &c;
  return nullptr;
}

Chain Robot::resolve_chain(const std::string& spec) const {
  if (const NamedChain* c = find_chain(spec)) return c->chain;
  const auto colon = spec.find(':');
  if (colon != std::string::npos) {
    const std::string base = spec.substr(0, colon), tip = spec.substr(colon + 1);
    if (base.empty() || tip.empty()) throw Error("chain '" + spec + "': expected BASE:TIP");
    return Chain(*model, base, tip);
  }
  std::ostringstream msg;
  msg << "robot '" << name << "' has no chain '" << spec << "' (chains:";
  for (const NamedChain& c : chains) msg << " " << c.name;
  msg << "; or give BASE:TIP)";
  throw Error(msg.str());
}

// ---------------------------------------------------------------------------------------
// Finding robots

std::string bundled_robot_dir() {
  if (const char* dir = std::getenv("TRAJCAL_EXAMPLES_DIR")) return std::string(dir) + "/robots";
  return std::string(TRAJCAL_EXAMPLES_DIR) + "/robots";
}

namespace {

std::vector<std::string> search_dirs() {
  std::vector<std::string> dirs;
  if (const char* path = std::getenv("TRAJCAL_ROBOT_PATH")) {
    std::stringstream in(path);
    std::string dir;
    while (std::getline(in, dir, ':'))
      if (!dir.empty()) dirs.push_back(dir);
  }
  dirs.push_back(bundled_robot_dir());
  return dirs;
}

bool has_extension(const std::string& path, std::initializer_list<const char*> exts) {
  const std::string ext = fs::path(path).extension().string();
  for (const char* e : exts)
    if (ext == e) return true;
  return false;
}

bool looks_like_path(const std::string& s) {
  return s.find('/') != std::string::npos || has_extension(s, {".yaml", ".yml", ".urdf", ".xml"});
}

}  // namespace

std::vector<std::string> bundled_robot_names() {
  std::set<std::string> names;
  for (const std::string& dir : search_dirs()) {
    std::error_code ec;
    for (const auto& entry : fs::directory_iterator(dir, ec)) {
      const fs::path p = entry.path();
      if (entry.is_regular_file() && (p.extension() == ".yaml" || p.extension() == ".yml"))
        names.insert(p.stem().string());
      else if (entry.is_directory() && fs::exists(p / (p.filename().string() + ".yaml")))
        names.insert(p.filename().string());
    }
  }
  return {names.begin(), names.end()};
}

std::string resolve_robot_path(const std::string& name_or_path) {
  if (name_or_path.empty()) throw Error("no robot given (use --robot NAME or --robot FILE)");
  if (looks_like_path(name_or_path)) {
    if (!fs::is_regular_file(name_or_path))
      throw Error("robot file '" + name_or_path + "' not found");
    return name_or_path;
  }
  for (const std::string& dir : search_dirs()) {
    for (const fs::path& candidate : {fs::path(dir) / (name_or_path + ".yaml"),
                                      fs::path(dir) / name_or_path / (name_or_path + ".yaml"),
                                      fs::path(dir) / (name_or_path + ".urdf")}) {
      if (fs::is_regular_file(candidate)) return candidate.string();
    }
  }
  std::ostringstream msg;
  msg << "unknown robot '" << name_or_path << "' (bundled:";
  for (const std::string& n : bundled_robot_names()) msg << " " << n;
  msg << "; or give a .yaml/.urdf path)";
  throw Error(msg.str());
}

// ---------------------------------------------------------------------------------------
// Robot YAML

namespace {

struct YamlFile {
  std::string path;
  std::string where(const YAML::Node& node) const { return yaml_location(path, node); }
};

void check_keys(const YamlFile& file, const YAML::Node& map, const std::string& what,
                std::initializer_list<const char*> allowed) {
  if (!map.IsMap()) throw Error(file.where(map) + ": " + what + " must be a mapping");
  for (const auto& kv : map) {
    const std::string key = kv.first.as<std::string>();
    bool ok = false;
    for (const char* a : allowed) ok = ok || key == a;
    if (!ok) {
      std::string list;
      for (const char* a : allowed) list += std::string(list.empty() ? "" : ", ") + a;
      throw Error(file.where(kv.first) + ": unknown key '" + key + "' in " + what + " (expected " +
                  list + ")");
    }
  }
}

double get_number(const YamlFile& file, const YAML::Node& node, const std::string& what) {
  if (!node.IsScalar()) throw Error(file.where(node) + ": " + what + " must be a number");
  try {
    const double v = node.as<double>();
    if (!std::isfinite(v)) throw Error(file.where(node) + ": " + what + " is not finite");
    return v;
  } catch (const YAML::Exception&) {
    throw Error(file.where(node) + ": " + what + " must be a number (got '" +
                node.as<std::string>() + "')");
  }
}

double number_or(const YamlFile& file, const YAML::Node& map, const char* key, double fallback,
                 const std::string& what) {
  const YAML::Node n = map[key];
  return n ? get_number(file, n, what + "." + key) : fallback;
}

std::string get_string(const YamlFile& file, const YAML::Node& node, const std::string& what) {
  if (!node || !node.IsScalar()) throw Error(file.where(node) + ": " + what + " must be a string");
  return node.as<std::string>();
}

Eigen::Vector3d get_vec3(const YamlFile& file, const YAML::Node& node, const std::string& what) {
  if (!node) return Eigen::Vector3d::Zero();
  if (!node.IsSequence() || node.size() != 3)
    throw Error(file.where(node) + ": " + what + " must be a list of 3 numbers");
  return {get_number(file, node[0], what), get_number(file, node[1], what),
          get_number(file, node[2], what)};
}

std::string relative_to(const std::string& yaml_path, const std::string& file) {
  const fs::path p(file);
  if (p.is_absolute()) return file;
  return (fs::path(yaml_path).parent_path() / p).string();
}

DhTable parse_dh(const YamlFile& file, const YAML::Node& dh, const std::string& robot_name) {
  check_keys(file, dh, "dh", {"convention", "angle_unit", "length_unit", "base_link", "joints"});
  DhTable table;
  table.name = robot_name;
  if (dh["base_link"]) table.base_link = get_string(file, dh["base_link"], "dh.base_link");
  const std::string convention =
      dh["convention"] ? get_string(file, dh["convention"], "dh.convention") : "standard";
  if (convention == "standard")
    table.convention = DhConvention::Standard;
  else if (convention == "modified" || convention == "craig")
    table.convention = DhConvention::Modified;
  else
    throw Error(file.where(dh["convention"]) +
                ": dh.convention must be standard or modified (got '" + convention + "')");
  const std::string angle_unit =
      dh["angle_unit"] ? get_string(file, dh["angle_unit"], "dh.angle_unit") : "rad";
  if (angle_unit != "deg" && angle_unit != "rad")
    throw Error(file.where(dh["angle_unit"]) + ": dh.angle_unit must be deg or rad");
  const std::string length_unit =
      dh["length_unit"] ? get_string(file, dh["length_unit"], "dh.length_unit") : "m";
  if (length_unit != "m" && length_unit != "mm")
    throw Error(file.where(dh["length_unit"]) + ": dh.length_unit must be m or mm");
  const double to_rad = angle_unit == "deg" ? M_PI / 180.0 : 1.0;
  const double to_m = length_unit == "mm" ? 1e-3 : 1.0;
  const YAML::Node joints = dh["joints"];
  if (!joints || !joints.IsSequence() || joints.size() == 0)
    throw Error(file.where(dh) + ": dh.joints must be a non-empty list");
  for (size_t i = 0; i < joints.size(); ++i) {
    const YAML::Node j = joints[i];
    const std::string what = "dh.joints[" + std::to_string(i) + "]";
    check_keys(file, j, what,
               {"name", "link", "type", "theta", "d", "a", "alpha", "lower", "upper", "velocity",
                "effort"});
    DhRow row;
    row.joint_name =
        j["name"] ? get_string(file, j["name"], what + ".name") : "joint" + std::to_string(i + 1);
    row.link_name =
        j["link"] ? get_string(file, j["link"], what + ".link") : "link" + std::to_string(i + 1);
    const std::string type = j["type"] ? get_string(file, j["type"], what + ".type") : "revolute";
    if (type == "revolute")
      row.type = JointType::Revolute;
    else if (type == "prismatic")
      row.type = JointType::Prismatic;
    else if (type == "continuous")
      row.type = JointType::Continuous;
    else
      throw Error(file.where(j["type"]) + ": " + what +
                  ".type must be revolute, prismatic or continuous");
    row.theta = number_or(file, j, "theta", 0.0, what) * to_rad;
    row.d = number_or(file, j, "d", 0.0, what) * to_m;
    row.a = number_or(file, j, "a", 0.0, what) * to_m;
    row.alpha = number_or(file, j, "alpha", 0.0, what) * to_rad;
    const double q_unit = row.type == JointType::Prismatic ? to_m : to_rad;
    if (row.type != JointType::Continuous) {
      if (!j["lower"] || !j["upper"])
        throw Error(file.where(j) + ": " + what + " (" + row.joint_name +
                    ") needs lower and upper limits");
      row.limits.lower = get_number(file, j["lower"], what + ".lower") * q_unit;
      row.limits.upper = get_number(file, j["upper"], what + ".upper") * q_unit;
      if (row.limits.lower > row.limits.upper)
        throw Error(file.where(j) + ": " + what + " (" + row.joint_name + "): lower > upper");
    }
    row.limits.velocity = number_or(file, j, "velocity", INFINITY, what) * q_unit;
    row.limits.effort = number_or(file, j, "effort", INFINITY, what);
    table.rows.push_back(row);
  }
  return table;
}

// "base -> tip" (also accepts "base:tip").
std::pair<std::string, std::string> parse_chain_spec(const YamlFile& file, const YAML::Node& node,
                                                     const std::string& what) {
  const std::string text = get_string(file, node, what);
  std::string base, tip;
  auto arrow = text.find("->");
  if (arrow != std::string::npos) {
    base = text.substr(0, arrow);
    tip = text.substr(arrow + 2);
  } else if (text.find(':') != std::string::npos) {
    base = text.substr(0, text.find(':'));
    tip = text.substr(text.find(':') + 1);
  }
  auto trim = [](std::string s) {
    const auto b = s.find_first_not_of(" \t"), e = s.find_last_not_of(" \t");
    return b == std::string::npos ? std::string() : s.substr(b, e - b + 1);
  };
  base = trim(base);
  tip = trim(tip);
  if (base.empty() || tip.empty())
    throw Error(file.where(node) + ": " + what + " must read 'BASE -> TIP' (got '" + text + "')");
  return {base, tip};
}

// One chain per leaf link reached through at least one moving joint and no mimic joint.
std::vector<NamedChain> leaf_chains(const Model& model) {
  std::vector<bool> has_child(model.links().size(), false);
  for (const Joint& j : model.joints()) has_child[j.parent_link] = true;
  std::vector<NamedChain> chains;
  for (size_t l = 1; l < model.links().size(); ++l) {
    if (has_child[l]) continue;
    bool moving = false, mimic = false;
    for (int j : model.joint_path(0, static_cast<int>(l))) {
      moving = moving || model.joints()[j].is_independent();
      mimic = mimic || model.joints()[j].is_mimic();
    }
    if (!moving || mimic) continue;
    chains.push_back(
        {model.links()[l].name, Chain(model, model.links()[0].name, model.links()[l].name)});
  }
  return chains;
}

std::vector<NamedChain> srdf_chains(const Model& model, const Srdf& srdf) {
  std::vector<NamedChain> chains;
  for (const SrdfGroup& g : srdf.groups)
    if (g.chains.size() == 1 && model.find_frame(g.chains[0].first) >= 0 &&
        model.find_frame(g.chains[0].second) >= 0)
      chains.push_back({g.name, Chain(model, g.chains[0].first, g.chains[0].second)});
  return chains;
}

RobotDescription load_robot_yaml(const std::string& path) {
  YamlFile file{path};
  YAML::Node root;
  try {
    root = YAML::LoadFile(path);
  } catch (const YAML::BadFile&) {
    throw Error(path + ": cannot open robot file");
  } catch (const YAML::Exception& e) {
    throw Error(path + ":" + std::to_string(e.mark.line + 1) + ": invalid YAML: " + e.msg);
  }
  if (!root.IsMap()) throw Error(path + ": a robot file must be a YAML mapping");
  check_keys(
      file, root, "robot file",
      {"name", "description", "urdf", "srdf", "dh", "tool_frames", "chains", "dual_arm", "pcr"});
  RobotDescription out;
  out.source = path;
  const std::string name =
      root["name"] ? get_string(file, root["name"], "name") : fs::path(path).stem().string();

  if (root["pcr"]) {
    const YAML::Node p = root["pcr"];
    check_keys(file, p, "pcr",
               {"arm_length", "bases", "tendon_offset", "gear_ratio", "spindle_radius",
                "max_curvature", "beam", "tendon_calibration"});
    PcrParameters pcr;
    pcr.name = name;
    pcr.arm_length = number_or(file, p, "arm_length", pcr.arm_length, "pcr");
    pcr.tendon_offset = number_or(file, p, "tendon_offset", pcr.tendon_offset, "pcr");
    pcr.gear_ratio = number_or(file, p, "gear_ratio", pcr.gear_ratio, "pcr");
    pcr.spindle_radius = number_or(file, p, "spindle_radius", pcr.spindle_radius, "pcr");
    pcr.max_curvature = number_or(file, p, "max_curvature", pcr.max_curvature, "pcr");
    if (!p["bases"] || !p["bases"].IsSequence())
      throw Error(file.where(p) + ": pcr.bases must be a list of [x, y] base positions");
    for (size_t i = 0; i < p["bases"].size(); ++i) {
      const YAML::Node b = p["bases"][i];
      if (!b.IsSequence() || b.size() != 2)
        throw Error(file.where(b) + ": pcr.bases[" + std::to_string(i) + "] must be [x, y]");
      pcr.bases.emplace_back(get_number(file, b[0], "pcr.bases"),
                             get_number(file, b[1], "pcr.bases"));
    }
    if (const YAML::Node beam = p["beam"]) {
      check_keys(file, beam, "pcr.beam", {"material", "thickness", "width", "youngs_modulus"});
      if (beam["material"])
        pcr.beam.material = get_string(file, beam["material"], "pcr.beam.material");
      pcr.beam.thickness = number_or(file, beam, "thickness", pcr.beam.thickness, "pcr.beam");
      pcr.beam.width = number_or(file, beam, "width", pcr.beam.width, "pcr.beam");
      pcr.beam.youngs_modulus =
          number_or(file, beam, "youngs_modulus", pcr.beam.youngs_modulus, "pcr.beam");
    }
    if (const YAML::Node c = p["tendon_calibration"]) {
      check_keys(file, c, "pcr.tendon_calibration", {"ratio", "zero_offset", "deadband"});
      auto list = [&](const char* key, std::vector<double>& into) {
        const YAML::Node v = c[key];
        if (!v) return;
        const std::string what = std::string("pcr.tendon_calibration.") + key;
        if (!v.IsSequence())
          throw Error(file.where(v) + ": " + what + " must be a list with one value per arm");
        for (size_t i = 0; i < v.size(); ++i) into.push_back(get_number(file, v[i], what));
      };
      list("ratio", pcr.tendon_calibration.ratio);
      list("zero_offset", pcr.tendon_calibration.zero_offset);
      list("deadband", pcr.tendon_calibration.deadband);
    }
    try {
      pcr.validate(path);
    } catch (const Error& e) {
      // Name the line of the calibration section when it is the culprit.
      const std::string what = e.what();
      if (what.find("tendon_calibration") != std::string::npos && p["tendon_calibration"])
        throw Error(file.where(p["tendon_calibration"]) + what.substr(path.size()));
      throw;
    }
    out.kind = RobotKind::Pcr;
    out.pcr = pcr;
    return out;
  }

  if (root["urdf"] && root["dh"])
    throw Error(file.where(root["dh"]) + ": give either urdf or dh, not both");
  Model model = [&] {
    if (root["urdf"]) {
      const std::string urdf = relative_to(path, get_string(file, root["urdf"], "urdf"));
      if (!fs::is_regular_file(urdf))
        throw Error(file.where(root["urdf"]) + ": urdf file '" + urdf + "' not found");
      return load_urdf_file(urdf);
    }
    if (root["dh"]) return model_from_dh(parse_dh(file, root["dh"], name));
    throw Error(path + ": a robot file needs one of urdf, dh or pcr");
  }();

  if (const YAML::Node tools = root["tool_frames"]) {
    if (!tools.IsMap())
      throw Error(file.where(tools) + ": tool_frames must be a mapping name: {parent, xyz, rpy}");
    for (const auto& kv : tools) {
      const std::string tool = kv.first.as<std::string>();
      const std::string what = "tool_frames." + tool;
      check_keys(file, kv.second, what, {"parent", "xyz", "rpy"});
      const std::string parent = get_string(file, kv.second["parent"], what + ".parent");
      const int parent_frame = model.find_frame(parent);
      if (parent_frame < 0)
        throw Error(file.where(kv.second) + ": " + what + ": unknown parent frame '" + parent +
                    "'");
      if (model.find_frame(tool) >= 0)
        throw Error(file.where(kv.first) + ": tool frame '" + tool +
                    "' clashes with an existing frame");
      const Frame& pf = model.frames()[parent_frame];
      model.add_frame(tool, pf.link,
                      pf.offset * make_pose(get_vec3(file, kv.second["xyz"], what + ".xyz"),
                                            get_vec3(file, kv.second["rpy"], what + ".rpy")));
    }
  }

  Robot robot;
  robot.name = name;
  robot.source = path;
  if (root["srdf"]) {
    const std::string srdf = relative_to(path, get_string(file, root["srdf"], "srdf"));
    if (!fs::is_regular_file(srdf))
      throw Error(file.where(root["srdf"]) + ": srdf file '" + srdf + "' not found");
    robot.srdf = load_srdf_file(srdf);
  }
  auto shared = std::make_shared<const Model>(std::move(model));
  robot.model = shared;

  if (const YAML::Node chains = root["chains"]) {
    if (!chains.IsMap())
      throw Error(file.where(chains) + ": chains must be a mapping name: 'BASE -> TIP'");
    for (const auto& kv : chains) {
      const std::string chain_name = kv.first.as<std::string>();
      const auto [base, tip] = parse_chain_spec(file, kv.second, "chains." + chain_name);
      try {
        robot.chains.push_back({chain_name, Chain(*shared, base, tip)});
      } catch (const Error& e) {
        throw Error(file.where(kv.second) + ": chains." + chain_name + ": " + e.what());
      }
    }
  } else if (robot.srdf) {
    robot.chains = srdf_chains(*shared, *robot.srdf);
  }
  if (robot.chains.empty()) robot.chains = leaf_chains(*shared);

  if (const YAML::Node dual = root["dual_arm"]) {
    check_keys(file, dual, "dual_arm", {"left", "right"});
    const std::string left = get_string(file, dual["left"], "dual_arm.left");
    const std::string right = get_string(file, dual["right"], "dual_arm.right");
    const NamedChain* l = robot.find_chain(left);
    const NamedChain* r = robot.find_chain(right);
    if (!l || !r)
      throw Error(file.where(dual) + ": dual_arm names unknown chain '" + (l ? right : left) + "'");
    try {
      robot.dual_arm = DualArm(*shared, left, l->chain, right, r->chain);
    } catch (const Error& e) {
      throw Error(file.where(dual) + ": " + e.what());
    }
  }
  out.kind = RobotKind::Kinematic;
  out.robot = std::move(robot);
  return out;
}

RobotDescription load_bare_urdf(const std::string& path) {
  Robot robot;
  robot.source = path;
  auto model = std::make_shared<const Model>(load_urdf_file(path));
  robot.name = model->name();
  robot.model = model;
  const fs::path srdf = fs::path(path).replace_extension(".srdf");
  if (fs::is_regular_file(srdf)) robot.srdf = load_srdf_file(srdf.string());
  if (robot.srdf) robot.chains = srdf_chains(*model, *robot.srdf);
  if (robot.chains.empty()) robot.chains = leaf_chains(*model);
  RobotDescription out;
  out.kind = RobotKind::Kinematic;
  out.source = path;
  out.robot = std::move(robot);
  return out;
}

}  // namespace

RobotDescription load_robot_description(const std::string& name_or_path) {
  const std::string path = resolve_robot_path(name_or_path);
  if (has_extension(path, {".urdf", ".xml"})) return load_bare_urdf(path);
  return load_robot_yaml(path);
}

Robot load_robot(const std::string& name_or_path) {
  RobotDescription d = load_robot_description(name_or_path);
  if (d.kind != RobotKind::Kinematic)
    throw Error("robot '" + name_or_path +
                "' is a continuum robot (PCR); this needs a serial or dual-arm robot");
  return std::move(*d.robot);
}

PcrParameters load_pcr(const std::string& name_or_path) {
  RobotDescription d = load_robot_description(name_or_path);
  if (d.kind != RobotKind::Pcr)
    throw Error("robot '" + name_or_path + "' is not a continuum robot (PCR)");
  return *d.pcr;
}

}  // namespace trajcal
