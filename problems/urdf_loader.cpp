#include "problems/urdf_loader.hpp"

#include <console_bridge/console.h>
#include <tinyxml.h>

#include <urdf_parser/urdf_parser.h>
#include <algorithm>
#include <fstream>
#include <map>
#include <mutex>
#include <set>
#include <sstream>

#include "problems/error.hpp"

namespace trajcal {
namespace {

// urdfdom reports through console_bridge; collect its messages instead of letting it print.
class CapturingHandler : public console_bridge::OutputHandler {
 public:
  void log(const std::string& text, console_bridge::LogLevel level, const char*, int) override {
    if (level >= console_bridge::CONSOLE_BRIDGE_LOG_ERROR) errors.push_back(text);
  }
  std::vector<std::string> errors;
};

std::mutex urdfdom_mutex;  // console_bridge's handler is process-global

Eigen::Isometry3d to_isometry(const urdf::Pose& pose) {
  Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
  Eigen::Quaterniond quat(pose.rotation.w, pose.rotation.x, pose.rotation.y, pose.rotation.z);
  T.linear() = quat.normalized().toRotationMatrix();
  T.translation() << pose.position.x, pose.position.y, pose.position.z;
  return T;
}

// XML pre-pass: well-formedness with line numbers, element lines for later messages, and
// <capsule> collision shapes (not in the URDF spec, used by several robots) rewritten to
// cylinders that urdfdom accepts, remembered so they are loaded as capsules.
struct PrePass {
  std::string xml;  // possibly rewritten
  std::map<std::string, int> joint_line, link_line;
  std::set<std::pair<std::string, int>> capsules;  // (link, collision index)
};

PrePass pre_pass(const std::string& text, const std::string& source) {
  TiXmlDocument doc;
  doc.Parse(text.c_str());
  if (doc.Error()) {
    std::ostringstream msg;
    msg << source << ":" << doc.ErrorRow() << ":" << doc.ErrorCol()
        << ": malformed XML: " << doc.ErrorDesc();
    throw Error(msg.str());
  }
  TiXmlElement* robot = doc.FirstChildElement("robot");
  if (!robot) throw Error(source + ": not a URDF (no <robot> element)");
  PrePass out;
  bool rewritten = false;
  for (TiXmlElement* e = robot->FirstChildElement(); e; e = e->NextSiblingElement()) {
    const char* name = e->Attribute("name");
    const std::string value = e->ValueStr();
    if (value == "joint" && name) out.joint_line[name] = e->Row();
    if (value != "link" || !name) continue;
    out.link_line[name] = e->Row();
    int index = 0;
    for (TiXmlElement* c = e->FirstChildElement("collision"); c;
         c = c->NextSiblingElement("collision"), ++index) {
      TiXmlElement* geometry = c->FirstChildElement("geometry");
      TiXmlElement* capsule = geometry ? geometry->FirstChildElement("capsule") : nullptr;
      if (!capsule) continue;
      capsule->SetValue("cylinder");
      out.capsules.insert({name, index});
      rewritten = true;
    }
  }
  if (rewritten) {
    TiXmlPrinter printer;
    doc.Accept(&printer);
    out.xml = printer.CStr();
  } else {
    out.xml = text;
  }
  return out;
}

std::string at(const std::string& source, const std::map<std::string, int>& lines,
               const std::string& name) {
  auto it = lines.find(name);
  return it == lines.end() ? source : source + ":" + std::to_string(it->second);
}

Model convert(const urdf::ModelInterface& urdf, const PrePass& pre, const std::string& source) {
  ModelBuilder builder(urdf.getName());
  for (const auto& [name, link] : urdf.links_) {
    Link& out = builder.add_link(name);
    if (link->inertial) {
      const urdf::Inertial& in = *link->inertial;
      out.has_inertial = true;
      out.inertial.mass = in.mass;
      out.inertial.origin = to_isometry(in.origin);
      out.inertial.inertia << in.ixx, in.ixy, in.ixz, in.ixy, in.iyy, in.iyz, in.ixz, in.iyz,
          in.izz;
      if (!(in.mass >= 0.0))
        throw Error(at(source, pre.link_line, name) + ": link '" + name + "' has negative mass");
    }
    int index = 0;
    for (const auto& collision : link->collision_array) {
      const bool is_capsule = pre.capsules.count({name, index++}) > 0;
      if (!collision || !collision->geometry) continue;
      CollisionGeometry g;
      g.origin = to_isometry(collision->origin);
      switch (collision->geometry->type) {
        case urdf::Geometry::SPHERE:
          g.type = GeometryType::Sphere;
          g.radius = static_cast<const urdf::Sphere&>(*collision->geometry).radius;
          break;
        case urdf::Geometry::BOX: {
          const auto& box = static_cast<const urdf::Box&>(*collision->geometry);
          g.type = GeometryType::Box;
          g.box_size << box.dim.x, box.dim.y, box.dim.z;
          break;
        }
        case urdf::Geometry::CYLINDER: {
          const auto& cyl = static_cast<const urdf::Cylinder&>(*collision->geometry);
          g.type = is_capsule ? GeometryType::Capsule : GeometryType::Cylinder;
          g.radius = cyl.radius;
          g.length = cyl.length;
          break;
        }
        case urdf::Geometry::MESH: {
          const auto& mesh = static_cast<const urdf::Mesh&>(*collision->geometry);
          g.type = GeometryType::Mesh;
          g.mesh_filename = mesh.filename;
          g.mesh_scale << mesh.scale.x, mesh.scale.y, mesh.scale.z;
          break;
        }
      }
      out.collisions.push_back(g);
    }
  }
  // Document order, so the configuration vector follows the file (urdfdom keeps a map).
  std::vector<std::pair<int, urdf::JointConstSharedPtr>> joints;
  for (const auto& [name, joint] : urdf.joints_) {
    auto it = pre.joint_line.find(name);
    joints.emplace_back(it == pre.joint_line.end() ? 0 : it->second, joint);
  }
  std::stable_sort(joints.begin(), joints.end(),
                   [](const auto& a, const auto& b) { return a.first < b.first; });
  for (const auto& [line, joint] : joints) {
    const std::string& name = joint->name;
    JointType type;
    switch (joint->type) {
      case urdf::Joint::REVOLUTE: type = JointType::Revolute; break;
      case urdf::Joint::CONTINUOUS: type = JointType::Continuous; break;
      case urdf::Joint::PRISMATIC: type = JointType::Prismatic; break;
      case urdf::Joint::FIXED: type = JointType::Fixed; break;
      default:
        throw Error(at(source, pre.joint_line, name) + ": joint '" + name +
                    "': floating and planar joints are not supported");
    }
    Joint& out = builder.add_joint(name, type, joint->parent_link_name, joint->child_link_name);
    out.origin = to_isometry(joint->parent_to_joint_origin_transform);
    out.axis << joint->axis.x, joint->axis.y, joint->axis.z;
    if (joint->limits) {
      out.limits.effort = joint->limits->effort;
      out.limits.velocity = joint->limits->velocity;
      if (type != JointType::Continuous) {
        out.limits.lower = joint->limits->lower;
        out.limits.upper = joint->limits->upper;
      }
    } else if (type == JointType::Revolute || type == JointType::Prismatic) {
      throw Error(at(source, pre.joint_line, name) + ": joint '" + name + "' (" + to_string(type) +
                  ") has no <limit>");
    }
    if (joint->mimic) {
      out.mimic_joint = joint->mimic->joint_name;
      out.mimic_multiplier = joint->mimic->multiplier;
      out.mimic_offset = joint->mimic->offset;
    }
  }
  try {
    return builder.build();
  } catch (const Error& e) {
    throw Error(source + ": " + e.what());
  }
}

}  // namespace

Model load_urdf_string(const std::string& xml, const std::string& source) {
  const PrePass pre = pre_pass(xml, source);
  urdf::ModelInterfaceSharedPtr urdf;
  CapturingHandler handler;
  {
    std::lock_guard<std::mutex> lock(urdfdom_mutex);
    console_bridge::useOutputHandler(&handler);
    try {
      urdf = urdf::parseURDF(pre.xml);
    } catch (const std::exception& e) {
      handler.errors.push_back(e.what());
    }
    console_bridge::restorePreviousOutputHandler();
  }
  if (!urdf) {
    std::string why =
        handler.errors.empty() ? "urdfdom could not parse it" : handler.errors.front();
    for (size_t i = 1; i < handler.errors.size() && i < 3; ++i) why += "; " + handler.errors[i];
    // urdfdom names joints and links in [brackets] but gives no line: find the first one.
    std::string where = source;
    for (size_t open = why.find('['); open != std::string::npos; open = why.find('[', open + 1)) {
      const size_t close = why.find(']', open);
      if (close == std::string::npos) break;
      const std::string name = why.substr(open + 1, close - open - 1);
      const std::string joint_at = at(source, pre.joint_line, name);
      const std::string link_at = at(source, pre.link_line, name);
      if (joint_at != source || link_at != source) {
        where = joint_at != source ? joint_at : link_at;
        break;
      }
    }
    throw Error(where + ": invalid URDF: " + why);
  }
  return convert(*urdf, pre, source);
}

Model load_urdf_file(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw Error(path + ": cannot open URDF file");
  std::ostringstream text;
  text << in.rdbuf();
  if (text.str().empty()) throw Error(path + ": URDF file is empty");
  return load_urdf_string(text.str(), path);
}

}  // namespace trajcal
