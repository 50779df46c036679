#include "problems/scene.hpp"

#include <yaml-cpp/yaml.h>

#include <algorithm>
#include <cctype>
#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <initializer_list>
#include <iterator>
#include <sstream>

#include "problems/error.hpp"
#include "problems/yaml_location.hpp"

namespace trajcal {

namespace fs = std::filesystem;

// ---------------------------------------------------------------------------------------
// AllowedCollisions, Scene

void AllowedCollisions::allow(const std::string& a, const std::string& b) {
  pairs_.insert(a <= b ? std::make_pair(a, b) : std::make_pair(b, a));
}

bool AllowedCollisions::allowed(const std::string& a, const std::string& b) const {
  return pairs_.count(a <= b ? std::make_pair(a, b) : std::make_pair(b, a)) > 0;
}

void AllowedCollisions::merge(const AllowedCollisions& other) {
  pairs_.insert(other.pairs_.begin(), other.pairs_.end());
}

const SceneObject* Scene::find(const std::string& id) const {
  for (const SceneObject& object : objects)
    if (object.id == id) return &object;
  return nullptr;
}

// ---------------------------------------------------------------------------------------
// STL

namespace {

std::uint32_t read_le32(const std::string& bytes, size_t at) {
  std::uint32_t v = 0;
  for (int i = 3; i >= 0; --i) v = (v << 8) | static_cast<unsigned char>(bytes[at + i]);
  return v;
}

float read_le_float(const std::string& bytes, size_t at) {
  const std::uint32_t bits = read_le32(bytes, at);
  float f;
  std::memcpy(&f, &bits, sizeof f);
  return f;
}

bool binary_size_matches(const std::string& bytes) {
  if (bytes.size() < 84) return false;
  return bytes.size() == 84 + 50 * static_cast<std::uint64_t>(read_le32(bytes, 80));
}

bool looks_like_ascii_stl(const std::string& bytes) {
  const size_t start = bytes.find_first_not_of(" \t\r\n");
  if (start == std::string::npos || bytes.compare(start, 5, "solid") != 0) return false;
  return !binary_size_matches(bytes);
}

TriangleMesh parse_binary_stl(const std::string& path, const std::string& bytes) {
  if (bytes.size() < 84)
    throw Error(path + ": truncated binary STL: " + std::to_string(bytes.size()) +
                " bytes, the header alone is 84");
  const std::uint32_t count = read_le32(bytes, 80);
  if (count == 0) throw Error(path + ": STL file has no triangles");
  const std::uint64_t needed = 84 + 50 * static_cast<std::uint64_t>(count);
  if (bytes.size() < needed)
    throw Error(path + ": truncated binary STL: the header announces " + std::to_string(count) +
                " triangles (" + std::to_string(needed) + " bytes), the file has " +
                std::to_string(bytes.size()) + " bytes");
  TriangleMesh mesh;
  mesh.vertices.reserve(3 * static_cast<size_t>(count));
  mesh.triangles.reserve(count);
  for (std::uint32_t t = 0; t < count; ++t) {
    const size_t base = 84 + 50 * static_cast<size_t>(t) + 12;
    for (int v = 0; v < 3; ++v) {
      Eigen::Vector3d p;
      for (int k = 0; k < 3; ++k) p[k] = read_le_float(bytes, base + 12 * v + 4 * k);
      if (!p.allFinite())
        throw Error(path + ": triangle " + std::to_string(t) + " has a non-finite vertex");
      mesh.vertices.push_back(p);
    }
    const int first = static_cast<int>(3 * t);
    mesh.triangles.push_back({first, first + 1, first + 2});
  }
  return mesh;
}

struct StlToken {
  std::string text;
  int line;
};

class AsciiStlParser {
 public:
  AsciiStlParser(const std::string& path, const std::string& text) : path_(path) {
    std::istringstream in(text);
    std::string line;
    int number = 0;
    while (std::getline(in, line)) {
      ++number;
      std::istringstream words(line);
      std::string word;
      while (words >> word) tokens_.push_back({word, number});
    }
  }

  TriangleMesh parse() {
    TriangleMesh mesh;
    bool in_solid = false;
    while (at_ < tokens_.size()) {
      const StlToken& token = tokens_[at_];
      if (token.text == "solid" && !in_solid) {
        in_solid = true;
        skip_line();
      } else if (token.text == "endsolid" && in_solid) {
        in_solid = false;
        skip_line();
      } else if (token.text == "facet" && in_solid) {
        facet(mesh);
      } else {
        fail(token.line, "unexpected '" + token.text + "'");
      }
    }
    if (in_solid) throw Error(path_ + ": truncated ASCII STL: no 'endsolid'");
    if (mesh.triangles.empty()) throw Error(path_ + ": STL file has no triangles");
    return mesh;
  }

 private:
  [[noreturn]] void fail(int line, const std::string& what) const {
    throw Error(path_ + ":" + std::to_string(line) + ": ASCII STL: " + what);
  }

  const StlToken& next(const char* expected) {
    if (at_ >= tokens_.size())
      throw Error(path_ + ": truncated ASCII STL: end of file where '" + expected +
                  "' was expected");
    return tokens_[at_++];
  }

  void expect(const char* word) {
    const StlToken& token = next(word);
    if (token.text != word)
      fail(token.line, "expected '" + std::string(word) + "', got '" + token.text + "'");
  }

  double number() {
    const StlToken& token = next("a number");
    char* end = nullptr;
    const double v = std::strtod(token.text.c_str(), &end);
    if (end == token.text.c_str() || *end != '\0')
      fail(token.line, "'" + token.text + "' is not a number");
    if (!std::isfinite(v)) fail(token.line, "non-finite vertex coordinate '" + token.text + "'");
    return v;
  }

  void skip_line() {
    const int line = tokens_[at_].line;
    while (at_ < tokens_.size() && tokens_[at_].line == line) ++at_;
  }

  void facet(TriangleMesh& mesh) {
    expect("facet");
    expect("normal");
    for (int k = 0; k < 3; ++k) next("a normal component");
    expect("outer");
    expect("loop");
    const int first = static_cast<int>(mesh.vertices.size());
    for (int v = 0; v < 3; ++v) {
      expect("vertex");
      const double x = number(), y = number(), z = number();
      mesh.vertices.emplace_back(x, y, z);
    }
    expect("endloop");
    expect("endfacet");
    mesh.triangles.push_back({first, first + 1, first + 2});
  }

  std::string path_;
  std::vector<StlToken> tokens_;
  size_t at_ = 0;
};

}  // namespace

TriangleMesh load_stl(const std::string& path, const Eigen::Vector3d& scale) {
  if (!scale.allFinite()) throw Error(path + ": STL scale is not finite");
  std::error_code ec;
  if (!fs::is_regular_file(path, ec)) throw Error(path + ": no such STL file");
  std::ifstream in(path, std::ios::binary);
  if (!in) throw Error(path + ": cannot open STL file");
  const std::string bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  if (in.bad()) throw Error(path + ": cannot read STL file");
  TriangleMesh mesh = looks_like_ascii_stl(bytes) ? AsciiStlParser(path, bytes).parse()
                                                  : parse_binary_stl(path, bytes);
  for (Eigen::Vector3d& v : mesh.vertices) v = v.cwiseProduct(scale);
  return mesh;
}

// ---------------------------------------------------------------------------------------
// YAML reading

namespace {

std::string in_quotes(const std::string& s) {
  return "'" + s + "'";
}

std::string indexed(const std::string& field, size_t i) {
  return field + "[" + std::to_string(i) + "]";
}

class Yaml {
 public:
  Yaml(const std::string& path, const char* kind) : path_(path) {
    std::error_code ec;
    if (!fs::exists(path, ec)) throw Error(path + ": no such " + kind);
    if (!fs::is_regular_file(path, ec)) throw Error(path + ": not a regular file");
    try {
      root_ = YAML::LoadFile(path);
    } catch (const YAML::BadFile&) {
      throw Error(path + ": cannot open " + kind);
    } catch (const YAML::Exception& e) {
      throw Error(path + ":" + std::to_string(e.mark.line + 1) + ": invalid YAML: " + e.msg);
    } catch (const std::exception& e) {
      throw Error(path + ": cannot read " + kind + ": " + e.what());
    }
    if (!root_.IsMap()) throw Error(at(root_) + ": a " + kind + " must be a YAML mapping");
  }

  const std::string& path() const { return path_; }
  const YAML::Node& root() const { return root_; }

  std::string at(const YAML::Node& node) const { return yaml_location(path_, node); }

  [[noreturn]] void fail(const YAML::Node& node, const std::string& what) const {
    throw Error(at(node) + ": " + what);
  }

  void defined(const YAML::Node& node, const std::string& what) const {
    if (!node.IsDefined()) fail(node, what + " is missing");
  }

  YAML::Node require(const YAML::Node& map, const char* key, const std::string& what) const {
    defined(map, what);
    if (!map.IsMap()) fail(map, what + " must be a mapping");
    const YAML::Node child = map[key];
    if (!child.IsDefined()) fail(map, what + ": missing '" + key + "'");
    return child;
  }

  void check_keys(const YAML::Node& map, const std::string& what,
                  std::initializer_list<const char*> allowed) const {
    defined(map, what);
    if (!map.IsMap()) fail(map, what + " must be a mapping");
    for (const auto& kv : map) {
      const std::string key = kv.first.Scalar();
      if (std::none_of(allowed.begin(), allowed.end(), [&](const char* a) { return key == a; })) {
        std::string list;
        for (const char* a : allowed) list += std::string(list.empty() ? "" : ", ") + a;
        fail(kv.first, "unknown key '" + key + "' in " + what + " (expected " + list + ")");
      }
    }
  }

  const YAML::Node& sequence(const YAML::Node& node, const std::string& what) const {
    defined(node, what);
    if (!node.IsSequence()) fail(node, what + " must be a list");
    return node;
  }

  double number(const YAML::Node& node, const std::string& what) const {
    defined(node, what);
    if (!node.IsScalar()) fail(node, what + " must be a number");
    double v = 0.0;
    if (!YAML::convert<double>::decode(node, v))
      fail(node, what + " must be a number (got '" + node.Scalar() + "')");
    if (!std::isfinite(v)) fail(node, what + " is not finite (got '" + node.Scalar() + "')");
    return v;
  }

  double positive(const YAML::Node& node, const std::string& what) const {
    const double v = number(node, what);
    if (!(v > 0.0)) fail(node, what + " must be positive (got " + node.Scalar() + ")");
    return v;
  }

  int integer(const YAML::Node& node, const std::string& what) const {
    defined(node, what);
    int v = 0;
    if (!node.IsScalar() || !YAML::convert<int>::decode(node, v))
      fail(node, what + " must be an integer");
    return v;
  }

  bool boolean(const YAML::Node& node, const std::string& what) const {
    defined(node, what);
    bool v = false;
    if (!node.IsScalar() || !YAML::convert<bool>::decode(node, v))
      fail(node, what + " must be true or false");
    return v;
  }

  std::string text(const YAML::Node& node, const std::string& what) const {
    defined(node, what);
    if (node.IsNull()) return "";
    if (!node.IsScalar()) fail(node, what + " must be a string");
    return node.Scalar();
  }

  std::string name(const YAML::Node& node, const std::string& what) const {
    const std::string s = text(node, what);
    if (s.empty()) fail(node, what + " must not be empty");
    return s;
  }

  std::vector<double> numbers(const YAML::Node& node, const std::string& what) const {
    sequence(node, what);
    std::vector<double> out;
    out.reserve(node.size());
    for (size_t i = 0; i < node.size(); ++i) out.push_back(number(node[i], indexed(what, i)));
    return out;
  }

  // [a, b, c] or {a: .., b: .., c: ..} with the given key names.
  template <int N>
  Eigen::Matrix<double, N, 1> components(const YAML::Node& node, const std::string& what,
                                         const std::array<const char*, N>& keys) const {
    defined(node, what);
    Eigen::Matrix<double, N, 1> out;
    if (node.IsSequence()) {
      if (node.size() != N)
        fail(node,
             what + " needs " + std::to_string(N) + " values, got " + std::to_string(node.size()));
      for (int i = 0; i < N; ++i) out[i] = number(node[i], indexed(what, i));
    } else if (node.IsMap()) {
      for (int i = 0; i < N; ++i)
        out[i] = number(require(node, keys[i], what), what + "." + keys[i]);
    } else {
      fail(node, what + " must be a list of " + std::to_string(N) + " numbers");
    }
    return out;
  }

  Eigen::Vector3d vector3(const YAML::Node& node, const std::string& what) const {
    return components<3>(node, what, {"x", "y", "z"});
  }

  // MoveIt order [x, y, z, w]; zero or non-unit (|norm - 1| > 1e-3) quaternions are errors.
  Eigen::Quaterniond quaternion(const YAML::Node& node, const std::string& what) const {
    const Eigen::Vector4d xyzw = components<4>(node, what, {"x", "y", "z", "w"});
    const double norm = xyzw.norm();
    if (norm == 0.0) fail(node, what + " is a zero quaternion");
    if (std::abs(norm - 1.0) > 1e-3)
      fail(node, what + " is not a unit quaternion (norm " + std::to_string(norm) + ")");
    return Eigen::Quaterniond(xyzw[3], xyzw[0], xyzw[1], xyzw[2]).normalized();
  }

  Eigen::Isometry3d rigid(const YAML::Node& map, const char* translation_key,
                          const char* rotation_key, const std::string& what) const {
    defined(map, what);
    if (!map.IsMap()) fail(map, what + " must be a mapping");
    Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
    if (const YAML::Node p = map[translation_key])
      T.translation() = vector3(p, what + "." + translation_key);
    if (const YAML::Node q = map[rotation_key])
      T.linear() = quaternion(q, what + "." + rotation_key).toRotationMatrix();
    return T;
  }

  Eigen::Isometry3d pose(const YAML::Node& map, const std::string& what) const {
    return rigid(map, "position", "orientation", what);
  }

 private:
  std::string path_;
  YAML::Node root_;
};

// ---------------------------------------------------------------------------------------
// MoveIt planning scene

class MoveitFrames {
 public:
  MoveitFrames(const Yaml& yaml, const std::string& planning_frame)
      : yaml_(yaml), planning_frame_(planning_frame) {
    frames_[""] = Eigen::Isometry3d::Identity();
    frames_["world"] = Eigen::Isometry3d::Identity();
    const YAML::Node found = yaml.root()["fixed_frame_transforms"];
    const YAML::Node list = found.IsDefined() && !found.IsNull()
                                ? yaml.sequence(found, "fixed_frame_transforms")
                                : YAML::Node(YAML::NodeType::Sequence);
    for (size_t i = 0; i < list.size(); ++i) read_planning_frame(list[i], i);
    if (!planning_frame_.empty()) frames_[planning_frame_] = Eigen::Isometry3d::Identity();
    std::map<std::string, YAML::Node> seen;
    for (size_t i = 0; i < list.size(); ++i) {
      const YAML::Node entry = list[i];
      const std::string what = indexed("fixed_frame_transforms", i);
      const YAML::Node child_node = yaml.require(entry, "child_frame_id", what);
      const std::string child = yaml.name(child_node, what + ".child_frame_id");
      if (seen.count(child))
        yaml.fail(child_node, what + ": frame " + in_quotes(child) + " is listed twice (first at " +
                                  yaml.at(seen[child]) + ")");
      seen[child] = child_node;
      const Eigen::Isometry3d T = yaml.rigid(yaml.require(entry, "transform", what), "translation",
                                             "rotation", what + ".transform");
      if (child != planning_frame_) {
        frames_[child] = T;
      } else if (!T.isApprox(Eigen::Isometry3d::Identity(), 1e-9)) {
        yaml.fail(child_node, what + ": child_frame_id " + in_quotes(child) +
                                  " is the planning frame but the transform is not the identity");
      }
    }
  }

  Eigen::Isometry3d frame(const YAML::Node& node, const std::string& what) const {
    const std::string name = yaml_.text(node, what);
    const auto it = frames_.find(name);
    if (it != frames_.end()) return it->second;
    std::string known;
    for (const auto& kv : frames_)
      if (!kv.first.empty()) known += (known.empty() ? "" : ", ") + kv.first;
    yaml_.fail(node, what + " " + in_quotes(name) +
                         " is neither the planning frame nor a fixed frame (known: " + known + ")");
  }

 private:
  void read_planning_frame(const YAML::Node& entry, size_t i) {
    if (!entry.IsMap())
      yaml_.fail(entry, indexed("fixed_frame_transforms", i) + " must be a mapping");
    const YAML::Node header = entry["header"];
    if (!header.IsDefined() || !header.IsMap() || !header["frame_id"].IsDefined()) return;
    const YAML::Node id = header["frame_id"];
    const std::string frame =
        yaml_.text(id, indexed("fixed_frame_transforms", i) + ".header.frame_id");
    if (frame.empty()) return;
    if (!planning_frame_.empty() && frame != planning_frame_)
      yaml_.fail(id, indexed("fixed_frame_transforms", i) + ".header.frame_id " + in_quotes(frame) +
                         " is not the planning frame " + in_quotes(planning_frame_));
    planning_frame_ = frame;
  }

  const Yaml& yaml_;
  std::string planning_frame_;
  std::map<std::string, Eigen::Isometry3d> frames_;
};

SceneShape moveit_primitive(const Yaml& yaml, const YAML::Node& primitive,
                            const std::string& what) {
  const YAML::Node type_node = yaml.require(primitive, "type", what);
  std::string type = yaml.text(type_node, what + ".type");
  std::transform(type.begin(), type.end(), type.begin(),
                 [](unsigned char c) { return static_cast<char>(std::tolower(c)); });
  if (type == "1") type = "box";
  if (type == "2") type = "sphere";
  if (type == "3") type = "cylinder";
  if (type == "4") type = "cone";

  const YAML::Node dims_node = yaml.require(primitive, "dimensions", what);
  const std::string dims_what = what + ".dimensions";
  const std::vector<double> dims = yaml.numbers(dims_node, dims_what);
  const auto expect_count = [&](size_t n, const char* layout) {
    if (dims.size() != n)
      yaml.fail(dims_node, dims_what + ": a " + type + " needs " + std::to_string(n) + " value" +
                               (n == 1 ? "" : "s") + " " + layout + ", got " +
                               std::to_string(dims.size()));
    for (size_t i = 0; i < n; ++i)
      if (!(dims[i] > 0.0))
        yaml.fail(dims_node[i], indexed(dims_what, i) + " of a " + type +
                                    " must be positive (got " + dims_node[i].Scalar() + ")");
  };

  SceneShape shape;
  if (type == "box") {
    expect_count(3, "[x, y, z]");
    shape.type = GeometryType::Box;
    shape.box_size = Eigen::Vector3d(dims[0], dims[1], dims[2]);
  } else if (type == "sphere") {
    expect_count(1, "[radius]");
    shape.type = GeometryType::Sphere;
    shape.radius = dims[0];
  } else if (type == "cylinder") {
    expect_count(2, "[height, radius]");
    shape.type = GeometryType::Cylinder;
    shape.length = dims[0];
    shape.radius = dims[1];
  } else {
    yaml.fail(type_node,
              what + ".type " + in_quotes(type) + " is not supported (box, sphere or cylinder)");
  }
  return shape;
}

SceneShape moveit_mesh(const Yaml& yaml, const YAML::Node& node, const std::string& what) {
  auto mesh = std::make_shared<TriangleMesh>();
  const YAML::Node vertices =
      yaml.sequence(yaml.require(node, "vertices", what), what + ".vertices");
  for (size_t i = 0; i < vertices.size(); ++i)
    mesh->vertices.push_back(yaml.vector3(vertices[i], indexed(what + ".vertices", i)));
  const YAML::Node triangles =
      yaml.sequence(yaml.require(node, "triangles", what), what + ".triangles");
  if (triangles.size() == 0) yaml.fail(triangles, what + ".triangles is empty");
  for (size_t i = 0; i < triangles.size(); ++i) {
    const std::string tri_what = indexed(what + ".triangles", i);
    const YAML::Node indices =
        yaml.sequence(triangles[i].IsMap() ? yaml.require(triangles[i], "vertex_indices", tri_what)
                                           : triangles[i],
                      tri_what);
    if (indices.size() != 3)
      yaml.fail(indices,
                tri_what + " needs 3 vertex indices, got " + std::to_string(indices.size()));
    std::array<int, 3> tri{};
    for (int k = 0; k < 3; ++k) {
      tri[k] = yaml.integer(indices[k], indexed(tri_what, k));
      if (tri[k] < 0 || tri[k] >= static_cast<int>(mesh->vertices.size()))
        yaml.fail(indices[k], indexed(tri_what, k) + ": vertex index " + std::to_string(tri[k]) +
                                  " out of range (" + std::to_string(mesh->vertices.size()) +
                                  " vertices)");
    }
    mesh->triangles.push_back(tri);
  }
  SceneShape shape;
  shape.type = GeometryType::Mesh;
  shape.mesh = std::move(mesh);
  return shape;
}

// Reads `shapes_key` with its `poses_key` (same length), each shape placed at object * pose.
template <class ReadShape>
void moveit_shapes(const Yaml& yaml, const YAML::Node& object, const std::string& what,
                   const char* shapes_key, const char* poses_key, const Eigen::Isometry3d& T_object,
                   ReadShape&& read_shape, SceneObject& out) {
  const YAML::Node shapes = object[shapes_key];
  if (!shapes.IsDefined() || shapes.IsNull()) return;
  yaml.sequence(shapes, what + ": " + shapes_key);
  if (shapes.size() == 0) return;
  const YAML::Node poses = object[poses_key];
  if (!poses.IsDefined()) yaml.fail(object, what + ": " + shapes_key + " without " + poses_key);
  yaml.sequence(poses, what + ": " + poses_key);
  if (poses.size() != shapes.size())
    yaml.fail(poses, what + ": " + std::to_string(shapes.size()) + " " + shapes_key + " but " +
                         std::to_string(poses.size()) + " " + poses_key);
  for (size_t i = 0; i < shapes.size(); ++i) {
    SceneShape shape = read_shape(yaml, shapes[i], what + ": " + indexed(shapes_key, i));
    shape.pose = T_object * yaml.pose(poses[i], what + ": " + indexed(poses_key, i));
    out.shapes.push_back(std::move(shape));
  }
}

SceneObject moveit_object(const Yaml& yaml, const YAML::Node& node, size_t index,
                          const MoveitFrames& frames) {
  const std::string where = indexed("world.collision_objects", index);
  if (!node.IsMap()) yaml.fail(node, where + " must be a mapping");
  SceneObject object;
  object.id = yaml.name(yaml.require(node, "id", where), where + ".id");
  const std::string what = "object " + in_quotes(object.id);

  if (const YAML::Node op = node["operation"]) {
    if (yaml.integer(op, what + ": operation") != 0)
      yaml.fail(op, what + ": operation " + op.Scalar() + " is not supported (only ADD = 0)");
  }
  Eigen::Isometry3d T_object = Eigen::Isometry3d::Identity();
  const YAML::Node header = node["header"];
  if (header.IsDefined() && header.IsMap() && header["frame_id"].IsDefined())
    T_object = frames.frame(header["frame_id"], what + ": header.frame_id");
  if (const YAML::Node pose = node["pose"]) T_object = T_object * yaml.pose(pose, what + ": pose");

  moveit_shapes(yaml, node, what, "primitives", "primitive_poses", T_object, moveit_primitive,
                object);
  moveit_shapes(yaml, node, what, "meshes", "mesh_poses", T_object, moveit_mesh, object);
  if (const YAML::Node planes = node["planes"]) {
    if (planes.IsSequence() && planes.size() > 0)
      yaml.fail(planes, what + ": planes are not supported");
  }
  if (object.shapes.empty()) yaml.fail(node, what + " has no primitives or meshes");
  return object;
}

void moveit_acm(const Yaml& yaml, const YAML::Node& acm, AllowedCollisions& out) {
  const std::string what = "allowed_collision_matrix";
  if (acm.IsNull()) return;
  if (!acm.IsMap()) yaml.fail(acm, what + " must be a mapping");
  std::vector<std::string> names;
  std::map<std::string, YAML::Node> first;
  if (const YAML::Node list = acm["entry_names"]) {
    yaml.sequence(list, what + ".entry_names");
    for (size_t i = 0; i < list.size(); ++i) {
      const std::string name = yaml.name(list[i], indexed(what + ".entry_names", i));
      if (first.count(name))
        yaml.fail(list[i], what + ".entry_names: " + in_quotes(name) + " is listed twice");
      first[name] = list[i];
      names.push_back(name);
    }
  }
  const YAML::Node values = acm["entry_values"];
  const size_t n = names.size();
  if (!values.IsDefined() || values.IsNull()) {
    if (n > 0) yaml.fail(acm, what + ": " + std::to_string(n) + " entry_names but no entry_values");
  } else {
    yaml.sequence(values, what + ".entry_values");
    if (values.size() != n)
      yaml.fail(values, what + ": entry_values has " + std::to_string(values.size()) +
                            " rows for " + std::to_string(n) + " entry_names");
    for (size_t i = 0; i < n; ++i) {
      const std::string row_what = indexed(what + ".entry_values", i);
      const YAML::Node row = yaml.sequence(
          values[i].IsMap() ? yaml.require(values[i], "enabled", row_what) : values[i], row_what);
      if (row.size() != n)
        yaml.fail(row, row_what + " (" + names[i] + ") has " + std::to_string(row.size()) +
                           " values for " + std::to_string(n) + " entry_names");
      for (size_t j = 0; j < n; ++j)
        if (yaml.boolean(row[j], indexed(row_what, j)) && i != j) out.allow(names[i], names[j]);
    }
  }
  if (const YAML::Node defaults = acm["default_entry_values"]) {
    yaml.sequence(defaults, what + ".default_entry_values");
    for (size_t i = 0; i < defaults.size(); ++i)
      if (yaml.boolean(defaults[i], indexed(what + ".default_entry_values", i)))
        yaml.fail(defaults[i], what +
                                   ".default_entry_values: default entries that allow a name "
                                   "against everything are not supported");
  }
}

Scene read_moveit_scene(const Yaml& yaml, const std::string& planning_frame) {
  const YAML::Node& root = yaml.root();
  Scene scene;
  scene.source = yaml.path();
  if (const YAML::Node name = root["name"]) scene.name = yaml.text(name, "name");
  const MoveitFrames frames(yaml, planning_frame);
  if (const YAML::Node acm = root["allowed_collision_matrix"]) moveit_acm(yaml, acm, scene.allowed);

  const YAML::Node world = root["world"];
  if (!world.IsDefined() || world.IsNull()) return scene;
  if (!world.IsMap()) yaml.fail(world, "world must be a mapping");
  const YAML::Node objects = world["collision_objects"];
  if (!objects.IsDefined() || objects.IsNull()) return scene;
  yaml.sequence(objects, "world.collision_objects");
  std::map<std::string, YAML::Node> first;
  for (size_t i = 0; i < objects.size(); ++i) {
    SceneObject object = moveit_object(yaml, objects[i], i, frames);
    const auto seen = first.find(object.id);
    if (seen != first.end())
      yaml.fail(objects[i], "object " + in_quotes(object.id) + " is defined twice (first at " +
                                yaml.at(seen->second) + ")");
    first[object.id] = objects[i];
    scene.objects.push_back(std::move(object));
  }
  return scene;
}

// ---------------------------------------------------------------------------------------
// Compact scene

const char* const kGeometryKeys[] = {"box", "cylinder", "sphere", "capsule", "mesh"};

Eigen::Isometry3d compact_pose(const Yaml& yaml, const YAML::Node& map, const std::string& what) {
  const YAML::Node rpy = map["rpy"], rpy_deg = map["rpy_deg"];
  if (rpy && rpy_deg) yaml.fail(rpy_deg, what + ": give either rpy or rpy_deg, not both");
  Eigen::Vector3d xyz = Eigen::Vector3d::Zero(), angles = Eigen::Vector3d::Zero();
  if (const YAML::Node n = map["xyz"]) xyz = yaml.components<3>(n, what + ": xyz", {"x", "y", "z"});
  if (rpy) angles = yaml.components<3>(rpy, what + ": rpy", {"r", "p", "y"});
  if (rpy_deg)
    angles = yaml.components<3>(rpy_deg, what + ": rpy_deg", {"r", "p", "y"}) * (EIGEN_PI / 180.0);
  return make_pose(xyz, angles);
}

void radius_length(const Yaml& yaml, const YAML::Node& node, const std::string& what,
                   SceneShape& shape) {
  yaml.check_keys(node, what, {"radius", "length"});
  shape.radius = yaml.positive(yaml.require(node, "radius", what), what + ".radius");
  shape.length = yaml.positive(yaml.require(node, "length", what), what + ".length");
}

SceneShape compact_geometry(const Yaml& yaml, const YAML::Node& map, const std::string& what) {
  std::string key;
  for (const char* k : kGeometryKeys) {
    if (!map[k]) continue;
    if (!key.empty()) yaml.fail(map[k], what + " has both " + key + " and " + k);
    key = k;
  }
  if (key.empty()) yaml.fail(map, what + " needs one of box, cylinder, sphere, capsule, mesh");
  const YAML::Node node = map[key];
  const std::string field = what + ": " + key;
  if (map["scale"] && key != "mesh") yaml.fail(map["scale"], what + ": scale is only for meshes");

  SceneShape shape;
  if (key == "box") {
    shape.type = GeometryType::Box;
    shape.box_size = yaml.components<3>(node, field, {"x", "y", "z"});
    for (int i = 0; i < 3; ++i)
      if (!(shape.box_size[i] > 0.0)) yaml.fail(node, field + " sizes must be positive");
  } else if (key == "sphere") {
    shape.type = GeometryType::Sphere;
    if (node.IsMap()) {
      yaml.check_keys(node, field, {"radius"});
      shape.radius = yaml.positive(yaml.require(node, "radius", field), field + ".radius");
    } else {
      shape.radius = yaml.positive(node, field + " (radius)");
    }
  } else if (key == "cylinder" || key == "capsule") {
    shape.type = key == "cylinder" ? GeometryType::Cylinder : GeometryType::Capsule;
    radius_length(yaml, node, field, shape);
  } else {
    shape.type = GeometryType::Mesh;
    const std::string file = yaml.name(node, field);
    const fs::path p(file);
    const std::string path =
        p.is_absolute() ? file
                        : (fs::path(yaml.path()).parent_path() / p).lexically_normal().string();
    Eigen::Vector3d scale = Eigen::Vector3d::Ones();
    if (const YAML::Node s = map["scale"]) {
      scale = s.IsScalar() ? Eigen::Vector3d::Constant(yaml.number(s, what + ": scale"))
                           : yaml.components<3>(s, what + ": scale", {"x", "y", "z"});
      if (!(scale.minCoeff() > 0.0)) yaml.fail(s, what + ": scale must be positive");
    }
    try {
      shape.mesh = std::make_shared<const TriangleMesh>(load_stl(path, scale));
    } catch (const Error& e) {
      yaml.fail(node, field + ": " + e.what());
    }
  }
  return shape;
}

SceneObject compact_object(const Yaml& yaml, const YAML::Node& node, size_t index) {
  const std::string where = indexed("objects", index);
  if (!node.IsMap()) yaml.fail(node, where + " must be a mapping");
  SceneObject object;
  object.id = yaml.name(yaml.require(node, "id", where), where + ".id");
  const std::string what = "object " + in_quotes(object.id);
  const YAML::Node shapes = node["shapes"];
  if (!shapes) {
    yaml.check_keys(node, what,
                    {"id", "box", "cylinder", "sphere", "capsule", "mesh", "scale", "xyz", "rpy",
                     "rpy_deg", "shapes"});
    SceneShape shape = compact_geometry(yaml, node, what);
    shape.pose = compact_pose(yaml, node, what);
    object.shapes.push_back(std::move(shape));
    return object;
  }
  yaml.check_keys(node, what + " with shapes", {"id", "xyz", "rpy", "rpy_deg", "shapes"});
  const Eigen::Isometry3d T_object = compact_pose(yaml, node, what);
  yaml.sequence(shapes, what + ": shapes");
  if (shapes.size() == 0) yaml.fail(shapes, what + ": shapes is empty");
  for (size_t i = 0; i < shapes.size(); ++i) {
    const std::string shape_what = what + ": " + indexed("shapes", i);
    yaml.check_keys(
        shapes[i], shape_what,
        {"box", "cylinder", "sphere", "capsule", "mesh", "scale", "xyz", "rpy", "rpy_deg"});
    SceneShape shape = compact_geometry(yaml, shapes[i], shape_what);
    shape.pose = T_object * compact_pose(yaml, shapes[i], shape_what);
    object.shapes.push_back(std::move(shape));
  }
  return object;
}

Scene read_compact_scene(const Yaml& yaml) {
  const YAML::Node& root = yaml.root();
  yaml.check_keys(root, "compact scene", {"name", "frame", "objects", "allowed"});
  Scene scene;
  scene.source = yaml.path();
  if (const YAML::Node name = root["name"]) scene.name = yaml.text(name, "name");
  if (const YAML::Node frame = root["frame"]) yaml.text(frame, "frame");
  const YAML::Node objects =
      yaml.sequence(yaml.require(root, "objects", "compact scene"), "objects");
  std::map<std::string, YAML::Node> first;
  for (size_t i = 0; i < objects.size(); ++i) {
    SceneObject object = compact_object(yaml, objects[i], i);
    const auto seen = first.find(object.id);
    if (seen != first.end())
      yaml.fail(objects[i], "object " + in_quotes(object.id) + " is defined twice (first at " +
                                yaml.at(seen->second) + ")");
    first[object.id] = objects[i];
    scene.objects.push_back(std::move(object));
  }
  if (const YAML::Node allowed = root["allowed"]) {
    if (!allowed.IsNull()) yaml.sequence(allowed, "allowed");
    for (size_t i = 0; allowed.IsSequence() && i < allowed.size(); ++i) {
      const YAML::Node pair = allowed[i];
      const std::string what = indexed("allowed", i);
      if (!pair.IsSequence() || pair.size() != 2)
        yaml.fail(pair, what + " must be a pair [name, name]");
      scene.allowed.allow(yaml.name(pair[0], what + "[0]"), yaml.name(pair[1], what + "[1]"));
    }
  }
  return scene;
}

bool is_moveit_scene(const YAML::Node& root) {
  return root["world"].IsDefined() || root["allowed_collision_matrix"].IsDefined() ||
         root["robot_model_name"].IsDefined();
}

// ---------------------------------------------------------------------------------------
// Motion-plan request

std::vector<std::pair<std::string, double>> start_joints(const Yaml& yaml, const YAML::Node& root) {
  std::vector<std::pair<std::string, double>> out;
  const YAML::Node start = root["start_state"];
  if (!start.IsDefined() || start.IsNull()) return out;
  if (!start.IsMap()) yaml.fail(start, "start_state must be a mapping");
  const YAML::Node state = start["joint_state"];
  if (!state.IsDefined() || state.IsNull()) return out;
  const std::string what = "start_state.joint_state";
  if (!state.IsMap()) yaml.fail(state, what + " must be a mapping");
  const YAML::Node names = state["name"], positions = state["position"];
  const size_t n_names = names.IsDefined() ? yaml.sequence(names, what + ".name").size() : 0;
  const size_t n_positions =
      positions.IsDefined() ? yaml.sequence(positions, what + ".position").size() : 0;
  if (n_names != n_positions)
    yaml.fail(n_positions > 0 ? positions : state, what + ": " + std::to_string(n_names) +
                                                       " names but " + std::to_string(n_positions) +
                                                       " positions");
  std::set<std::string> seen;
  for (size_t i = 0; i < n_names; ++i) {
    const std::string name = yaml.name(names[i], indexed(what + ".name", i));
    if (!seen.insert(name).second)
      yaml.fail(names[i], what + ".name: joint " + in_quotes(name) + " is listed twice");
    out.emplace_back(name,
                     yaml.number(positions[i], indexed(what + ".position", i) + " (" + name + ")"));
  }
  return out;
}

std::vector<std::pair<std::string, double>> goal_joints(const Yaml& yaml, const YAML::Node& root) {
  std::vector<std::pair<std::string, double>> out;
  const YAML::Node goals = root["goal_constraints"];
  if (!goals.IsDefined() || goals.IsNull()) return out;
  yaml.sequence(goals, "goal_constraints");
  if (goals.size() == 0) return out;
  const YAML::Node goal = goals[0];
  if (!goal.IsMap()) yaml.fail(goal, "goal_constraints[0] must be a mapping");
  const YAML::Node joints = goal["joint_constraints"];
  const bool has_joints = joints.IsDefined() && joints.IsSequence() && joints.size() > 0;
  if (!has_joints) {
    for (const char* other :
         {"position_constraints", "orientation_constraints", "visibility_constraints"}) {
      const YAML::Node n = goal[other];
      if (n.IsDefined() && n.IsSequence() && n.size() > 0)
        yaml.fail(n, std::string("goal_constraints[0].") + other +
                         ": only joint goals (joint_constraints) are supported");
    }
    if (joints.IsDefined() && !joints.IsNull())
      yaml.sequence(joints, "goal_constraints[0].joint_constraints");
    return out;
  }
  std::set<std::string> seen;
  for (size_t i = 0; i < joints.size(); ++i) {
    const std::string what = indexed("goal_constraints[0].joint_constraints", i);
    const YAML::Node c = joints[i];
    const YAML::Node name_node = yaml.require(c, "joint_name", what);
    const std::string name = yaml.name(name_node, what + ".joint_name");
    if (!seen.insert(name).second)
      yaml.fail(name_node, what + ": joint " + in_quotes(name) + " is constrained twice");
    out.emplace_back(name, yaml.number(yaml.require(c, "position", what + " (" + name + ")"),
                                       what + ".position (" + name + ")"));
  }
  return out;
}

}  // namespace

Scene load_moveit_scene_file(const std::string& path, const std::string& planning_frame) {
  return read_moveit_scene(Yaml(path, "scene file"), planning_frame);
}

Scene load_compact_scene_file(const std::string& path) {
  return read_compact_scene(Yaml(path, "scene file"));
}

Scene load_scene_file(const std::string& path, const std::string& planning_frame) {
  const Yaml yaml(path, "scene file");
  if (is_moveit_scene(yaml.root())) return read_moveit_scene(yaml, planning_frame);
  if (yaml.root()["objects"].IsDefined()) return read_compact_scene(yaml);
  throw Error(path +
              ": not a scene file: expected `world`, `allowed_collision_matrix` or "
              "`robot_model_name` (MoveIt planning scene) or `objects` (compact scene)");
}

MotionPlanRequest load_motion_plan_request_file(const std::string& path) {
  const Yaml yaml(path, "motion-plan request file");
  const YAML::Node& root = yaml.root();
  MotionPlanRequest request;
  request.source = path;
  if (const YAML::Node n = root["group_name"]) request.group_name = yaml.text(n, "group_name");
  if (const YAML::Node n = root["planner_id"]) request.planner_id = yaml.text(n, "planner_id");
  if (const YAML::Node n = root["allowed_planning_time"]) {
    request.allowed_planning_time = yaml.number(n, "allowed_planning_time");
    if (request.allowed_planning_time < 0.0)
      yaml.fail(n, "allowed_planning_time must not be negative (got " + n.Scalar() + ")");
  }
  if (const YAML::Node n = root["num_planning_attempts"]) {
    request.num_planning_attempts = yaml.integer(n, "num_planning_attempts");
    if (request.num_planning_attempts < 0)
      yaml.fail(n, "num_planning_attempts must not be negative (got " + n.Scalar() + ")");
  }
  request.start = start_joints(yaml, root);
  request.goal = goal_joints(yaml, root);
  return request;
}

}  // namespace trajcal
