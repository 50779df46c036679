#include "calibration/link_calibration.hpp"

#include <ceres/ceres.h>
#include <ceres/rotation.h>
#include <fnmatch.h>
#include <unistd.h>
#include <yaml-cpp/yaml.h>

#include <Eigen/Eigenvalues>
#include <Eigen/SVD>
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <map>
#include <random>
#include <set>
#include <sstream>

#include "problems/error.hpp"
#include "problems/text_files.hpp"

namespace fs = std::filesystem;

namespace trajcal {

const char* to_string(LinkModel model) {
  switch (model) {
    case LinkModel::Dh: return "dh";
    case LinkModel::Mdh: return "mdh";
    case LinkModel::Urdf: return "urdf";
  }
  return "?";
}

LinkModel parse_link_model(const std::string& text) {
  if (text == "dh") return LinkModel::Dh;
  if (text == "mdh") return LinkModel::Mdh;
  if (text == "urdf") return LinkModel::Urdf;
  throw Error("unknown calibration model '" + text + "' (expected dh, mdh or urdf)");
}

LinkModel default_link_model(const Robot& robot) {
  const std::string ext = fs::path(robot.source).extension().string();
  if (ext != ".yaml" && ext != ".yml") return LinkModel::Urdf;
  try {
    return YAML::LoadFile(robot.source)["dh"] ? LinkModel::Dh : LinkModel::Urdf;
  } catch (const YAML::Exception&) {
    return LinkModel::Urdf;
  }
}

ParameterMask parse_parameter_mask(const std::string& text) {
  ParameterMask mask;
  const std::string ext = fs::path(text).extension().string();
  if (ext == ".yaml" || ext == ".yml") {
    YAML::Node root;
    try {
      root = YAML::LoadFile(text);
    } catch (const YAML::BadFile&) {
      throw Error(text + ": cannot open mask file");
    } catch (const YAML::Exception& e) {
      throw Error(text + ":" + std::to_string(e.mark.line + 1) + ": invalid YAML: " + e.msg);
    }
    if (!root.IsMap()) throw Error(text + ": a mask file is a mapping with lists fixed and free");
    for (const auto& kv : root) {
      const std::string key = kv.first.as<std::string>();
      const std::string where = text + ":" + std::to_string(kv.first.Mark().line + 1);
      if (key != "fixed" && key != "free")
        throw Error(where + ": unknown key '" + key + "' in the mask file (expected fixed, free)");
      if (!kv.second.IsSequence())
        throw Error(where + ": " + key + " must be a list of parameter patterns");
      for (const auto& item : kv.second) {
        if (!item.IsScalar())
          throw Error(text + ":" + std::to_string(item.Mark().line + 1) + ": " + key +
                      " entries must be strings");
        (key == "fixed" ? mask.fixed : mask.free).push_back(item.as<std::string>());
      }
    }
    return mask;
  }
  std::stringstream in(text);
  std::string item;
  while (std::getline(in, item, ',')) {
    const auto b = item.find_first_not_of(" \t"), e = item.find_last_not_of(" \t");
    if (b != std::string::npos) mask.fixed.push_back(item.substr(b, e - b + 1));
  }
  return mask;
}

const char* to_string(RobustLoss loss) {
  switch (loss) {
    case RobustLoss::None: return "none";
    case RobustLoss::Huber: return "huber";
    case RobustLoss::Cauchy: return "cauchy";
  }
  return "?";
}

RobustLoss parse_robust_loss(const std::string& text) {
  if (text == "none") return RobustLoss::None;
  if (text == "huber") return RobustLoss::Huber;
  if (text == "cauchy") return RobustLoss::Cauchy;
  throw Error("unknown robust loss '" + text + "' (expected huber, cauchy or none)");
}

const char* to_string(CalibrationStatus status) {
  return status == CalibrationStatus::Converged ? "converged" : "no_convergence";
}

const char* to_string(ParameterStatus status) {
  switch (status) {
    case ParameterStatus::Identified: return "identified";
    case ParameterStatus::Fixed: return "fixed";
    case ParameterStatus::Removed: return "removed";
  }
  return "?";
}

namespace {

// ------------------------------------------------------------------------------------------
// Random numbers with a fixed algorithm (the standard distributions are implementation-defined,
// and the example data must be reproducible from the documented seed).

double uniform01(std::mt19937_64& rng) {
  return static_cast<double>(rng() >> 11) * 0x1.0p-53;
}
double uniform(std::mt19937_64& rng, double lo, double hi) {
  return lo + (hi - lo) * uniform01(rng);
}
double gaussian(std::mt19937_64& rng) {  // Box-Muller
  double u = uniform01(rng);
  while (u <= 0.0) u = uniform01(rng);
  return std::sqrt(-2.0 * std::log(u)) * std::cos(2.0 * M_PI * uniform01(rng));
}

// ------------------------------------------------------------------------------------------
// Templated forward kinematics (double and ceres::Jet).

template <class T>
using Mat3 = Eigen::Matrix<T, 3, 3>;
template <class T>
using Vec3 = Eigen::Matrix<T, 3, 1>;

template <class T>
struct Frame3 {
  Mat3<T> R = Mat3<T>::Identity();
  Vec3<T> p = Vec3<T>::Zero();
};

template <class T>
void right_rz(Frame3<T>& F, const T& angle) {
  using std::cos;
  using std::sin;
  const T c = cos(angle), s = sin(angle);
  const Vec3<T> c0 = F.R.col(0), c1 = F.R.col(1);
  F.R.col(0) = c * c0 + s * c1;
  F.R.col(1) = c * c1 - s * c0;
}
template <class T>
void right_rx(Frame3<T>& F, const T& angle) {
  using std::cos;
  using std::sin;
  const T c = cos(angle), s = sin(angle);
  const Vec3<T> c1 = F.R.col(1), c2 = F.R.col(2);
  F.R.col(1) = c * c1 + s * c2;
  F.R.col(2) = c * c2 - s * c1;
}
template <class T>
void right_ry(Frame3<T>& F, const T& angle) {
  using std::cos;
  using std::sin;
  const T c = cos(angle), s = sin(angle);
  const Vec3<T> c0 = F.R.col(0), c2 = F.R.col(2);
  F.R.col(0) = c * c0 - s * c2;
  F.R.col(2) = s * c0 + c * c2;
}
template <class T>
void right_tz(Frame3<T>& F, const T& d) {
  F.p += d * F.R.col(2);
}
template <class T>
void right_tx(Frame3<T>& F, const T& a) {
  F.p += a * F.R.col(0);
}
template <class T>
void right_const(Frame3<T>& F, const Eigen::Isometry3d& X) {
  F.p += F.R * X.translation().cast<T>();
  F.R = F.R * X.linear().cast<T>();
}
template <class T>
void right_translate(Frame3<T>& F, const T* v) {
  F.p += F.R * Vec3<T>(v[0], v[1], v[2]);
}
template <class T>
void right_rotate(Frame3<T>& F, const T* rotation_vector) {
  T R[9];
  ceres::AngleAxisToRotationMatrix(rotation_vector, R);  // column-major
  F.R = F.R * Eigen::Map<const Mat3<T>>(R);
}

Eigen::Isometry3d to_isometry(const Frame3<double>& F) {
  Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
  T.linear() = F.R;
  T.translation() = F.p;
  return T;
}

constexpr int kBase = 0;     // base parameters start here
constexpr int kMarkers = 6;  // marker parameters start here

// Chain base frame -> tip frame for parameters x at q. When `joint_frames` is given, the URDF
// joint frame of every joint (before its motion) is recorded too.
template <class T>
Frame3<T> walk(const ArmCalibrationModel& m, const T* x, const double* q,
               std::vector<Frame3<T>>* joint_frames = nullptr) {
  Frame3<T> F;
  right_const(F, m.base_fixed());
  const LinkModel kind = m.model();
  for (int i = 0; i < m.dof(); ++i) {
    const CalibrationJoint& j = m.joints()[i];
    const T* xp = x + m.joint_parameter_offset(i);
    auto record = [&](const Frame3<T>& M) {
      if (!joint_frames) return;
      Frame3<T> J = M;
      if (kind != LinkModel::Urdf) right_const(J, j.dh_to_joint);
      joint_frames->push_back(J);
    };
    if (kind == LinkModel::Urdf) {
      right_const(F, j.pre);
      right_translate(F, xp);
      right_const(F, j.origin);
      right_rotate(F, xp + 3);
      record(F);
      if (j.prismatic) {
        F.p += F.R * (j.axis * q[i]).cast<T>();
      } else {
        right_const(F, Eigen::Isometry3d(Eigen::AngleAxisd(q[i], j.axis)));
      }
      continue;
    }
    const T theta = T(j.theta) + xp[0];
    const T d = j.hayati ? T(j.d) : T(j.d) + xp[1];
    const T a = T(j.a) + xp[2];
    const T alpha = T(j.alpha) + xp[3];
    if (kind == LinkModel::Dh) {
      right_rz(F, theta);
      if (j.prismatic) right_tz(F, d);
      record(F);
      if (j.prismatic) {
        right_tz(F, T(q[i]));
      } else {
        right_rz(F, T(q[i]));
        right_tz(F, d);
      }
      right_tx(F, a);
      right_rx(F, alpha);
      if (j.hayati) right_ry(F, xp[1]);
    } else {  // Mdh
      right_rx(F, alpha);
      right_tx(F, a);
      if (j.hayati) right_ry(F, xp[1]);
      right_rz(F, theta);
      right_tz(F, d);
      record(F);
      if (j.prismatic)
        right_tz(F, T(q[i]));
      else
        right_rz(F, T(q[i]));
    }
  }
  right_const(F, m.tail());
  return F;
}

template <class T>
Frame3<T> base_frame(const ArmCalibrationModel& m, const T* x) {
  Frame3<T> B;
  right_const(B, m.base_reference());
  right_translate(B, x + kBase);
  right_rotate(B, x + kBase + 3);
  return B;
}

// Marker `marker` (or all, marker < 0) in the measurement frame: out[3 * k + axis].
template <class T>
void marker_positions(const ArmCalibrationModel& m, const T* x, const double* q, int marker,
                      T* out) {
  const Frame3<T> tip = walk(m, x, q);
  const Frame3<T> B = base_frame(m, x);
  const int first = marker < 0 ? 0 : marker, last = marker < 0 ? m.num_markers() : marker + 1;
  for (int k = first, o = 0; k < last; ++k, o += 3) {
    const T* mk = x + kMarkers + 3 * k;
    const Vec3<T> in_base = tip.R * Vec3<T>(mk[0], mk[1], mk[2]) + tip.p;
    const Vec3<T> p = B.R * in_base + B.p;
    for (int a = 0; a < 3; ++a) out[o + a] = p[a];
  }
}

// Residual predicted - measured of one marker (or all), over the parameters `free`; the other
// parameters keep their values in `x`.
class MarkerFunctor {
 public:
  MarkerFunctor(const ArmCalibrationModel& model, const Eigen::VectorXd& x, std::vector<int> free,
                Eigen::VectorXd q, int marker, Eigen::VectorXd measured)
      : model_(model),
        x_(x),
        free_(std::move(free)),
        q_(std::move(q)),
        marker_(marker),
        measured_(std::move(measured)) {}

  template <class T>
  bool operator()(T const* const* params, T* residual) const {
    std::vector<T> full(x_.size());
    for (Eigen::Index i = 0; i < x_.size(); ++i) full[i] = T(x_[i]);
    for (size_t k = 0; k < free_.size(); ++k) full[free_[k]] = params[0][k];
    marker_positions(model_, full.data(), q_.data(), marker_, residual);
    for (Eigen::Index i = 0; i < measured_.size(); ++i) residual[i] -= T(measured_[i]);
    return true;
  }

 private:
  const ArmCalibrationModel& model_;
  const Eigen::VectorXd x_;
  const std::vector<int> free_;
  const Eigen::VectorXd q_;
  const int marker_;
  const Eigen::VectorXd measured_;
};

constexpr int kJetStride = 8;
using MarkerCost = ceres::DynamicAutoDiffCostFunction<MarkerFunctor, kJetStride>;

MarkerCost* make_cost(const ArmCalibrationModel& model, const Eigen::VectorXd& x,
                      const std::vector<int>& free, const Eigen::VectorXd& q, int marker,
                      const Eigen::VectorXd& measured) {
  auto* cost = new MarkerCost(new MarkerFunctor(model, x, free, q, marker, measured));
  cost->AddParameterBlock(static_cast<int>(free.size()));
  cost->SetNumResiduals(static_cast<int>(measured.size()));
  return cost;
}

// Residuals and Jacobian (rows x free.size()) of one block at x.
void evaluate_block(const ArmCalibrationModel& model, const Eigen::VectorXd& x,
                    const std::vector<int>& free, const Eigen::VectorXd& q, int marker,
                    const Eigen::VectorXd& measured, Eigen::VectorXd& residual,
                    Eigen::MatrixXd& J) {
  const int rows = static_cast<int>(measured.size());
  residual.resize(rows);
  J.resize(rows, static_cast<Eigen::Index>(free.size()));
  if (free.empty()) {
    const MarkerFunctor f(model, x, free, q, marker, measured);
    const double* none = nullptr;
    f(&none, residual.data());
    return;
  }
  std::unique_ptr<MarkerCost> cost(make_cost(model, x, free, q, marker, measured));
  std::vector<double> xf(free.size());
  for (size_t k = 0; k < free.size(); ++k) xf[k] = x[free[k]];
  const double* params[] = {xf.data()};
  Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor> Jr(rows, free.size());
  double* jacobians[] = {Jr.data()};
  if (!cost->Evaluate(params, residual.data(), jacobians))
    throw Error("link calibration: model evaluation failed");
  J = Jr;
}

// ------------------------------------------------------------------------------------------
// Geometry helpers

Eigen::Vector3d perpendicular_part(const Eigen::Vector3d& v, const Eigen::Vector3d& z) {
  return v - v.dot(z) * z;
}

// A unit vector perpendicular to z, as close to `preferred` as possible.
Eigen::Vector3d perpendicular_unit(const Eigen::Vector3d& preferred, const Eigen::Vector3d& z) {
  for (const Eigen::Vector3d& v : {preferred, Eigen::Vector3d(Eigen::Vector3d::UnitX()),
                                   Eigen::Vector3d(Eigen::Vector3d::UnitY())}) {
    const Eigen::Vector3d p = perpendicular_part(v, z);
    if (p.norm() > 1e-6) return p.normalized();
  }
  return Eigen::Vector3d::UnitZ();
}

Eigen::Vector3d foot_on_line(const Eigen::Vector3d& point, const Eigen::Vector3d& line_point,
                             const Eigen::Vector3d& dir) {
  return line_point + (point - line_point).dot(dir) * dir;
}

double signed_angle(const Eigen::Vector3d& u, const Eigen::Vector3d& v,
                    const Eigen::Vector3d& axis) {
  return std::atan2(u.cross(v).dot(axis), u.dot(v));
}

Eigen::Isometry3d make_frame(const Eigen::Vector3d& x, const Eigen::Vector3d& z,
                             const Eigen::Vector3d& o) {
  Eigen::Isometry3d F = Eigen::Isometry3d::Identity();
  F.linear().col(0) = x;
  F.linear().col(1) = z.cross(x);
  F.linear().col(2) = z;
  F.translation() = o;
  return F;
}

constexpr double kParallel = 1e-9;   // |z_a x z_b| below: parallel axes
constexpr double kIntersect = 1e-9;  // m: common normal shorter: intersecting axes

// Closest points c1 on (p1, d1) and c2 on (p2, d2) of non-parallel lines.
void closest_points(const Eigen::Vector3d& p1, const Eigen::Vector3d& d1, const Eigen::Vector3d& p2,
                    const Eigen::Vector3d& d2, Eigen::Vector3d& c1, Eigen::Vector3d& c2) {
  const Eigen::Vector3d w0 = p1 - p2;
  const double b = d1.dot(d2), d = d1.dot(w0), e = d2.dot(w0);
  const double denom = 1.0 - b * b;
  const double t = (b * e - d) / denom, u = (e - b * d) / denom;
  c1 = p1 + t * d1;
  c2 = p2 + u * d2;
}

// The DH rows of consecutive frames F[0..n].
void rows_from_frames(const std::vector<Eigen::Isometry3d>& F, bool modified,
                      std::vector<CalibrationJoint>& joints) {
  for (size_t i = 1; i < F.size(); ++i) {
    const Eigen::Vector3d x0 = F[i - 1].linear().col(0), z0 = F[i - 1].linear().col(2);
    const Eigen::Vector3d x1 = F[i].linear().col(0), z1 = F[i].linear().col(2);
    const Eigen::Vector3d dp = F[i].translation() - F[i - 1].translation();
    CalibrationJoint& j = joints[i - 1];
    if (!modified) {
      j.theta = signed_angle(x0, x1, z0);
      j.d = dp.dot(z0);
      j.a = dp.dot(x1);
      j.alpha = signed_angle(z0, z1, x1);
    } else {
      j.alpha = signed_angle(z0, z1, x0);
      j.a = dp.dot(x0);
      j.theta = signed_angle(x0, x1, z1);
      j.d = dp.dot(z1);
    }
  }
}

// Khalil's standard-DH / Craig's modified-DH frames from the joint axes at q = 0 (see the
// header). Fills the rows; returns B0 and the frame n.
void derive_dh(std::vector<CalibrationJoint>& joints, const std::vector<Eigen::Isometry3d>& J,
               bool modified, Eigen::Isometry3d& B0, Eigen::Isometry3d& Fn) {
  const size_t n = joints.size();
  std::vector<Eigen::Vector3d> z(n), p(n);
  for (size_t i = 0; i < n; ++i) {
    z[i] = (J[i].linear() * joints[i].axis).normalized();
    p[i] = J[i].translation();
  }
  const Eigen::Vector3d zero = Eigen::Vector3d::Zero(), ex = Eigen::Vector3d::UnitX();
  std::vector<Eigen::Isometry3d> F(n + 1);
  // Frame on line (p_a, z_a) whose x points along the common normal to line (p_b, z_b);
  // `ref` picks the origin for parallel axes, `x_fallback` the x axis for coincident ones.
  auto normal_frame = [&](const Eigen::Vector3d& pa, const Eigen::Vector3d& za,
                          const Eigen::Vector3d& pb, const Eigen::Vector3d& zb,
                          const Eigen::Vector3d& ref, const Eigen::Vector3d& x_fallback,
                          Eigen::Vector3d& o_on_a, Eigen::Vector3d& o_on_b) {
    Eigen::Vector3d x;
    const Eigen::Vector3d cr = za.cross(zb);
    if (cr.norm() > kParallel) {
      closest_points(pa, za, pb, zb, o_on_a, o_on_b);
      const Eigen::Vector3d v = o_on_b - o_on_a;
      x = v.norm() > kIntersect ? Eigen::Vector3d(v.normalized())
                                : Eigen::Vector3d(cr.normalized());
    } else {
      o_on_a = foot_on_line(ref, pa, za);
      o_on_b = foot_on_line(o_on_a, pb, zb);
      const Eigen::Vector3d v = o_on_b - o_on_a;
      x = v.norm() > kIntersect ? Eigen::Vector3d(v.normalized())
                                : perpendicular_unit(x_fallback, za);
    }
    return x;
  };
  if (!modified) {
    const Eigen::Vector3d o0 = foot_on_line(zero, p[0], z[0]);
    F[0] = make_frame(perpendicular_unit(ex, z[0]), z[0], o0);
    for (size_t i = 1; i < n; ++i) {
      // Frame i sits on axis i + 1 (z[i]); x_i along the normal from axis i (frame i-1's z).
      const Eigen::Vector3d zp = F[i - 1].linear().col(2), op = F[i - 1].translation();
      Eigen::Vector3d on_prev, on_this;
      Eigen::Vector3d x =
          normal_frame(op, zp, p[i], z[i], op, F[i - 1].linear().col(0), on_prev, on_this);
      x = perpendicular_unit(x, z[i]);  // exact orthogonality
      F[i] = make_frame(x, z[i], on_this);
    }
    F[n] = F[n - 1];
  } else {
    for (size_t i = 0; i + 1 < n; ++i) {
      const Eigen::Vector3d ref = i == 0 ? zero : Eigen::Vector3d(F[i].translation());
      const Eigen::Vector3d xf = i == 0 ? ex : Eigen::Vector3d(F[i].linear().col(0));
      Eigen::Vector3d on_this, on_next;
      Eigen::Vector3d x = normal_frame(p[i], z[i], p[i + 1], z[i + 1], ref, xf, on_this, on_next);
      x = perpendicular_unit(x, z[i]);
      F[i + 1] = make_frame(x, z[i], on_this);
    }
    if (n == 1) {
      F[1] = make_frame(perpendicular_unit(ex, z[0]), z[0], foot_on_line(zero, p[0], z[0]));
    } else {
      const Eigen::Vector3d x = perpendicular_unit(F[n - 1].linear().col(0), z[n - 1]);
      F[n] = make_frame(x, z[n - 1], foot_on_line(F[n - 1].translation(), p[n - 1], z[n - 1]));
    }
    F[0] = F[1];
  }
  rows_from_frames(F, modified, joints);
  B0 = F[0];
  Fn = F[n];
}

// ------------------------------------------------------------------------------------------
// The robot file's DH table, when the chain is exactly that table.

struct TableRow {
  std::string name;
  double theta, d, a, alpha;  // SI
};

std::optional<std::vector<TableRow>> read_dh_table(const std::string& source, const Chain& chain,
                                                   bool modified) {
  const std::string ext = fs::path(source).extension().string();
  if (ext != ".yaml" && ext != ".yml") return std::nullopt;
  YAML::Node root;
  try {
    root = YAML::LoadFile(source);
  } catch (const YAML::Exception&) {
    return std::nullopt;
  }
  const YAML::Node dh = root["dh"];
  if (!dh || !dh.IsMap()) return std::nullopt;
  const std::string convention = dh["convention"] ? dh["convention"].as<std::string>() : "standard";
  const bool table_modified = convention == "modified" || convention == "craig";
  if (table_modified != modified) return std::nullopt;
  const double to_rad =
      dh["angle_unit"] && dh["angle_unit"].as<std::string>() == "deg" ? M_PI / 180.0 : 1.0;
  const double to_m = dh["length_unit"] && dh["length_unit"].as<std::string>() == "mm" ? 1e-3 : 1.0;
  const std::string base = dh["base_link"] ? dh["base_link"].as<std::string>() : "base";
  const YAML::Node joints = dh["joints"];
  if (!joints || !joints.IsSequence()) return std::nullopt;
  if (chain.base_frame() != base || static_cast<int>(joints.size()) != chain.dof())
    return std::nullopt;
  std::vector<TableRow> rows;
  for (size_t i = 0; i < joints.size(); ++i) {
    const YAML::Node j = joints[i];
    TableRow r;
    r.name = j["name"] ? j["name"].as<std::string>() : "joint" + std::to_string(i + 1);
    const std::string link =
        j["link"] ? j["link"].as<std::string>() : "link" + std::to_string(i + 1);
    if (r.name != chain.joint_names()[i]) return std::nullopt;
    if (i + 1 == joints.size() && link != chain.tip_frame()) return std::nullopt;
    auto num = [&](const char* key) { return j[key] ? j[key].as<double>() : 0.0; };
    r.theta = num("theta") * to_rad;
    r.d = num("d") * to_m;
    r.a = num("a") * to_m;
    r.alpha = num("alpha") * to_rad;
    rows.push_back(r);
  }
  return rows;
}

std::string format_round_trip(double v) {
  char buffer[40];
  for (int precision = 15; precision <= 17; ++precision) {
    std::snprintf(buffer, sizeof buffer, "%.*g", precision, v);
    if (std::strtod(buffer, nullptr) == v) break;
  }
  return buffer;
}

}  // namespace

// ------------------------------------------------------------------------------------------
// ArmCalibrationModel

ArmCalibrationModel::ArmCalibrationModel(const Robot& robot, const std::string& chain_spec,
                                         const ArmModelOptions& options)
    : options_(options),
      robot_name_(robot.name),
      robot_source_(robot.source),
      chain_spec_(chain_spec),
      chain_(robot.resolve_chain(chain_spec)) {
  if (options_.num_markers < 1 || options_.num_markers > 3)
    throw Error("link calibration: 1 to 3 markers, not " + std::to_string(options_.num_markers));
  if (!options_.marker_guess.empty() &&
      static_cast<int>(options_.marker_guess.size()) != options_.num_markers)
    throw Error("link calibration: " + std::to_string(options_.marker_guess.size()) +
                " marker positions given for " + std::to_string(options_.num_markers) + " markers");
  const Model& model = *robot.model;
  const Frame& base = model.frames()[model.frame(chain_.base_frame())];
  const Frame& tip = model.frames()[model.frame(chain_.tip_frame())];
  Eigen::Isometry3d pending = base.offset.inverse();
  for (int ji : model.joint_path(base.link, tip.link)) {
    const Joint& joint = model.joints()[ji];
    if (!joint.is_actuated()) {
      pending = pending * joint.origin;
      continue;
    }
    CalibrationJoint cj;
    cj.name = joint.name;
    cj.prismatic = joint.is_prismatic();
    cj.pre = pending;
    cj.origin = joint.origin;
    cj.axis = joint.axis.normalized();
    const double range = cj.prismatic ? 0.1 : M_PI;
    cj.lower = std::isfinite(joint.limits.lower) ? joint.limits.lower : -range;
    cj.upper = std::isfinite(joint.limits.upper) ? joint.limits.upper : range;
    joints_.push_back(cj);
    pending = Eigen::Isometry3d::Identity();
  }
  urdf_tail_ = pending * tip.offset;
  if (joints_.empty())
    throw Error("link calibration: chain '" + chain_spec + "' has no moving joints");

  // URDF joint frames at q = 0 (chain base frame).
  std::vector<Eigen::Isometry3d> J;
  Eigen::Isometry3d P = Eigen::Isometry3d::Identity();
  for (const CalibrationJoint& j : joints_) {
    P = P * j.pre * j.origin;
    J.push_back(P);
  }
  const Eigen::Isometry3d tip_zero = P * urdf_tail_;

  const bool modified = options_.model == LinkModel::Mdh;
  if (options_.model == LinkModel::Urdf) {
    tail_ = urdf_tail_;
  } else if (const auto table = read_dh_table(robot_source_, chain_, modified)) {
    from_dh_table_ = true;
    for (size_t i = 0; i < joints_.size(); ++i) {
      joints_[i].theta = (*table)[i].theta;
      joints_[i].d = (*table)[i].d;
      joints_[i].a = (*table)[i].a;
      joints_[i].alpha = (*table)[i].alpha;
    }
  } else {
    Eigen::Isometry3d Fn;
    derive_dh(joints_, J, modified, base_fixed_, Fn);
    tail_ = Fn.inverse() * tip_zero;
  }
  if (options_.model != LinkModel::Urdf)
    for (CalibrationJoint& j : joints_)
      j.hayati =
          options_.hayati && std::fabs(std::cos(j.alpha)) > std::cos(options_.parallel_threshold);

  // Parameters: base, markers, joints (also the priority order of the identifiability test).
  auto add = [&](const std::string& name, ParameterGroup group, ParameterUnit unit,
                 const std::string& kind, int joint, int marker, double nominal) {
    CalibrationParameter p;
    p.name = name;
    p.group = group;
    p.unit = unit;
    p.kind = kind;
    p.joint = joint;
    p.marker = marker;
    p.nominal = nominal;
    parameters_.push_back(p);
  };
  const ParameterUnit L = ParameterUnit::Length, A = ParameterUnit::Angle;
  for (const char* k : {"x", "y", "z"})
    add(std::string("base.") + k, ParameterGroup::Base, L, k, -1, -1, 0);
  for (const char* k : {"rx", "ry", "rz"})
    add(std::string("base.") + k, ParameterGroup::Base, A, k, -1, -1, 0);
  for (int m = 0; m < options_.num_markers; ++m)
    for (int a = 0; a < 3; ++a) {
      const std::string k(1, "xyz"[a]);
      add("marker" + std::to_string(m + 1) + "." + k, ParameterGroup::Marker, L, k, -1, m,
          options_.marker_guess.empty() ? 0.0 : options_.marker_guess[m][a]);
    }
  for (size_t i = 0; i < joints_.size(); ++i) {
    const CalibrationJoint& j = joints_[i];
    const int ji = static_cast<int>(i);
    joint_offset_.push_back(static_cast<int>(parameters_.size()));
    const std::string pre = j.name + ".";
    if (options_.model == LinkModel::Urdf) {
      for (int a = 0; a < 3; ++a) {
        const std::string k(1, "xyz"[a]);
        add(pre + k, ParameterGroup::Joint, L, k, ji, -1, j.origin.translation()[a]);
      }
      for (const char* k : {"rx", "ry", "rz"}) add(pre + k, ParameterGroup::Joint, A, k, ji, -1, 0);
    } else {
      add(pre + "theta", ParameterGroup::Joint, A, "theta", ji, -1, j.theta);
      if (j.hayati)
        add(pre + "beta", ParameterGroup::Joint, A, "beta", ji, -1, 0.0);
      else
        add(pre + "d", ParameterGroup::Joint, L, "d", ji, -1, j.d);
      add(pre + "a", ParameterGroup::Joint, L, "a", ji, -1, j.a);
      add(pre + "alpha", ParameterGroup::Joint, A, "alpha", ji, -1, j.alpha);
    }
  }

  // DH motion frames -> URDF joint frames (constant, commuting with the motion).
  if (options_.model != LinkModel::Urdf) {
    const Eigen::VectorXd x0 = Eigen::VectorXd::Zero(num_parameters());
    const Eigen::VectorXd q0 = Eigen::VectorXd::Zero(dof());
    std::vector<Frame3<double>> M;
    walk(*this, x0.data(), q0.data(), &M);  // dh_to_joint is still the identity here
    for (int i = 0; i < dof(); ++i) {
      CalibrationJoint& j = joints_[i];
      j.dh_to_joint = to_isometry(M[i]).inverse() * J[i];
      const Eigen::Vector3d axis_in_dh = j.dh_to_joint.linear() * j.axis;
      const Eigen::Vector3d t = j.dh_to_joint.translation();
      if ((axis_in_dh - Eigen::Vector3d::UnitZ()).norm() > 1e-9 || std::hypot(t.x(), t.y()) > 1e-9)
        throw Error("link calibration: the " + std::string(to_string(options_.model)) +
                    " frames of joint '" + j.name + "' do not lie on its axis (internal error)");
    }
  }

  double length = 0.0;
  for (const CalibrationJoint& j : joints_)
    length += j.pre.translation().norm() + j.origin.translation().norm();
  length += urdf_tail_.translation().norm();
  characteristic_length_ = std::max(length, 0.1);

  // The model must reproduce the chain.
  const Eigen::VectorXd x0 = Eigen::VectorXd::Zero(num_parameters());
  double worst = 0.0;
  for (const Eigen::VectorXd& q : random_poses(12, 7, 1.0)) {
    const Eigen::Isometry3d a = tip_pose(x0, q), b = chain_.tip_pose(q);
    worst = std::max({worst, (a.translation() - b.translation()).norm(),
                      (a.linear() - b.linear()).cwiseAbs().maxCoeff()});
  }
  if (!(worst < 1e-9))
    throw Error("link calibration: the " + std::string(to_string(options_.model)) +
                " model of chain '" + chain_spec + "' does not reproduce its forward kinematics " +
                "(difference " + format_round_trip(worst) + "; internal error)");
}

std::vector<std::string> ArmCalibrationModel::parameter_names() const {
  std::vector<std::string> names;
  for (const CalibrationParameter& p : parameters_) names.push_back(p.name);
  return names;
}

int ArmCalibrationModel::find_parameter(const std::string& name) const {
  for (size_t i = 0; i < parameters_.size(); ++i)
    if (parameters_[i].name == name) return static_cast<int>(i);
  return -1;
}

Eigen::VectorXd ArmCalibrationModel::parameter_scale() const {
  Eigen::VectorXd s(num_parameters());
  for (int i = 0; i < num_parameters(); ++i)
    s[i] = parameters_[i].unit == ParameterUnit::Angle ? characteristic_length_ : 1.0;
  return s;
}

Eigen::VectorXd ArmCalibrationModel::nominal_parameters() const {
  Eigen::VectorXd x = Eigen::VectorXd::Zero(num_parameters());
  for (int i = 0; i < num_parameters(); ++i)
    if (parameters_[i].group == ParameterGroup::Marker) x[i] = parameters_[i].nominal;
  return x;
}

Eigen::Isometry3d ArmCalibrationModel::base_pose(const Eigen::VectorXd& x) const {
  return to_isometry(base_frame(*this, x.data()));
}

Eigen::Isometry3d ArmCalibrationModel::tip_pose(const Eigen::VectorXd& x,
                                                const Eigen::VectorXd& q) const {
  return to_isometry(walk(*this, x.data(), q.data()));
}

Eigen::Matrix3Xd ArmCalibrationModel::markers_in_chain_base(const Eigen::VectorXd& x,
                                                            const Eigen::VectorXd& q) const {
  const Eigen::Isometry3d T = tip_pose(x, q);
  Eigen::Matrix3Xd out(3, num_markers());
  for (int k = 0; k < num_markers(); ++k) out.col(k) = T * x.segment<3>(kMarkers + 3 * k);
  return out;
}

Eigen::Matrix3Xd ArmCalibrationModel::markers_in_measurement_frame(const Eigen::VectorXd& x,
                                                                   const Eigen::VectorXd& q) const {
  Eigen::Matrix3Xd out(3, num_markers());
  marker_positions(*this, x.data(), q.data(), -1, out.data());
  return out;
}

Eigen::MatrixXd ArmCalibrationModel::jacobian(const Eigen::VectorXd& x, const Eigen::VectorXd& q,
                                              const std::vector<int>& columns) const {
  Eigen::VectorXd r;
  Eigen::MatrixXd J;
  evaluate_block(*this, x, columns, q, -1, Eigen::VectorXd::Zero(3 * num_markers()), r, J);
  return J;
}

std::vector<Eigen::Isometry3d> ArmCalibrationModel::joint_frames_at_zero(
    const Eigen::VectorXd& x) const {
  std::vector<Frame3<double>> frames;
  const Eigen::VectorXd q0 = Eigen::VectorXd::Zero(dof());
  walk(*this, x.data(), q0.data(), &frames);
  std::vector<Eigen::Isometry3d> out;
  for (const Frame3<double>& F : frames) out.push_back(to_isometry(F));
  return out;
}

std::vector<Eigen::Isometry3d> ArmCalibrationModel::joint_origins(const Eigen::VectorXd& x) const {
  const std::vector<Eigen::Isometry3d> J = joint_frames_at_zero(x);
  std::vector<Eigen::Isometry3d> out;
  Eigen::Isometry3d previous = Eigen::Isometry3d::Identity();
  for (int i = 0; i < dof(); ++i) {
    out.push_back((previous * joints_[i].pre).inverse() * J[i]);
    previous = J[i];
  }
  return out;
}

Eigen::Isometry3d ArmCalibrationModel::calibrated_urdf_tail(const Eigen::VectorXd& x) const {
  const std::vector<Eigen::Isometry3d> J = joint_frames_at_zero(x);
  return J.back().inverse() * tip_pose(x, Eigen::VectorXd::Zero(dof()));
}

std::vector<Eigen::VectorXd> ArmCalibrationModel::random_poses(int count, std::uint64_t seed,
                                                               double fraction) const {
  std::mt19937_64 rng(seed);
  std::vector<Eigen::VectorXd> poses;
  for (int c = 0; c < count; ++c) {
    Eigen::VectorXd q(dof());
    for (int i = 0; i < dof(); ++i) {
      const double mid = 0.5 * (joints_[i].lower + joints_[i].upper);
      const double half = 0.5 * fraction * (joints_[i].upper - joints_[i].lower);
      q[i] = uniform(rng, mid - half, mid + half);
    }
    poses.push_back(q);
  }
  return poses;
}

// ------------------------------------------------------------------------------------------
// Calibration

namespace {

ceres::LossFunction* make_loss(RobustLoss loss, double scale) {
  switch (loss) {
    case RobustLoss::Huber: return new ceres::HuberLoss(scale);
    case RobustLoss::Cauchy: return new ceres::CauchyLoss(scale);
    default: return nullptr;
  }
}

struct SolveSummary {
  int iterations = 0;
  bool converged = true;
  std::string message;
};

SolveSummary solve_least_squares(const ArmCalibrationModel& model,
                                 const std::vector<ArmMeasurement>& rows, Eigen::VectorXd& x,
                                 const std::vector<int>& free, const LinkCalibrationOptions& o) {
  SolveSummary out;
  if (free.empty()) return out;
  const Eigen::VectorXd x_const = x;  // the functors read the fixed parameters from here
  std::vector<double> xf(free.size());
  for (size_t k = 0; k < free.size(); ++k) xf[k] = x[free[k]];
  ceres::Problem problem;
  ceres::LossFunction* loss = make_loss(o.loss, o.loss_scale);  // shared; the problem owns it
  for (const ArmMeasurement& row : rows)
    for (int k = 0; k < model.num_markers(); ++k)
      problem.AddResidualBlock(
          make_cost(model, x_const, free, row.q, k, Eigen::VectorXd(row.markers.col(k))), loss,
          xf.data());
  ceres::Solver::Options options;
  options.minimizer_type = ceres::TRUST_REGION;
  options.trust_region_strategy_type = ceres::LEVENBERG_MARQUARDT;
  options.linear_solver_type = ceres::DENSE_QR;
  options.max_num_iterations = o.max_iterations;
  options.function_tolerance = 1e-14;
  options.parameter_tolerance = 1e-14;
  options.gradient_tolerance = 1e-16;
  options.logging_type = ceres::SILENT;
  options.minimizer_progress_to_stdout = false;
  options.num_threads = 1;
  ceres::Solver::Summary summary;
  ceres::Solve(options, &problem, &summary);
  if (summary.termination_type == ceres::FAILURE)
    throw Error("link calibration: the solver failed: " + summary.message);
  for (size_t k = 0; k < free.size(); ++k) x[free[k]] = xf[k];
  out.iterations = static_cast<int>(summary.iterations.size());
  out.converged = summary.termination_type == ceres::CONVERGENCE ||
                  summary.termination_type == ceres::USER_SUCCESS;
  out.message = summary.message;
  return out;
}

// Rigid registration (Kabsch): the rotation and translation taking `from` onto `to`.
Eigen::Isometry3d register_points(const Eigen::Matrix3Xd& from, const Eigen::Matrix3Xd& to) {
  const Eigen::Vector3d cf = from.rowwise().mean(), ct = to.rowwise().mean();
  const Eigen::Matrix3d H = (from.colwise() - cf) * (to.colwise() - ct).transpose();
  const Eigen::JacobiSVD<Eigen::Matrix3d> svd(H, Eigen::ComputeFullU | Eigen::ComputeFullV);
  Eigen::Matrix3d D = Eigen::Matrix3d::Identity();
  D(2, 2) = (svd.matrixV() * svd.matrixU().transpose()).determinant() < 0 ? -1.0 : 1.0;
  Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
  T.linear() = svd.matrixV() * D * svd.matrixU().transpose();
  T.translation() = ct - T.linear() * cf;
  return T;
}

std::vector<char> resolve_masks(const ArmCalibrationModel& model, const LinkCalibrationOptions& o) {
  const int P = model.num_parameters();
  std::vector<char> active(P, o.free.empty() ? 1 : 0);
  auto apply = [&](const std::vector<std::string>& patterns, char value, const char* what) {
    for (const std::string& pattern : patterns) {
      bool matched = false;
      for (int i = 0; i < P; ++i)
        if (fnmatch(pattern.c_str(), model.parameters()[i].name.c_str(), 0) == 0) {
          active[i] = value;
          matched = true;
        }
      if (!matched)
        throw Error(std::string("mask: the ") + what + " pattern '" + pattern +
                    "' matches no parameter (names look like base.x, marker1.z, " +
                    model.parameters().back().name + ")");
    }
  };
  apply(o.free, 1, "free");
  apply(o.fixed, 0, "fixed");
  return active;
}

}  // namespace

PositionErrorStats position_errors(const ArmCalibrationModel& model, const Eigen::VectorXd& x,
                                   const std::vector<ArmMeasurement>& rows) {
  PositionErrorStats s;
  double sum = 0.0, sum_sq = 0.0;
  for (const ArmMeasurement& row : rows) {
    const Eigen::Matrix3Xd p = model.markers_in_measurement_frame(x, row.q);
    for (int k = 0; k < model.num_markers(); ++k) {
      const double e = (p.col(k) - row.markers.col(k)).norm();
      sum += e;
      sum_sq += e * e;
      s.max = std::max(s.max, e);
      ++s.points;
    }
  }
  if (s.points > 0) {
    s.mean = sum / s.points;
    s.rmse = std::sqrt(sum_sq / s.points);
  }
  return s;
}

void split_holdout(const std::vector<ArmMeasurement>& rows, double fraction, std::uint64_t seed,
                   std::vector<ArmMeasurement>& calibration, std::vector<ArmMeasurement>& holdout) {
  if (!(fraction >= 0.0 && fraction < 1.0))
    throw Error("holdout fraction must lie in [0, 1), got " + format_round_trip(fraction));
  const size_t n = rows.size();
  const size_t h = static_cast<size_t>(std::llround(fraction * static_cast<double>(n)));
  std::vector<size_t> order(n);
  for (size_t i = 0; i < n; ++i) order[i] = i;
  std::mt19937_64 rng(seed);
  for (size_t i = n; i > 1; --i) std::swap(order[i - 1], order[rng() % i]);  // Fisher-Yates
  std::vector<char> is_holdout(n, 0);
  for (size_t i = 0; i < h; ++i) is_holdout[order[i]] = 1;
  calibration.clear();
  holdout.clear();
  for (size_t i = 0; i < n; ++i) (is_holdout[i] ? holdout : calibration).push_back(rows[i]);
}

ArmIdentifiability arm_identifiability(const ArmCalibrationModel& model, const Eigen::VectorXd& x,
                                       const std::vector<Eigen::VectorXd>& poses,
                                       std::vector<int> columns,
                                       const IdentifiabilityOptions& options) {
  if (columns.empty())
    for (int i = 0; i < model.num_parameters(); ++i) columns.push_back(i);
  const int rows_per_pose = 3 * model.num_markers();
  Eigen::MatrixXd J(rows_per_pose * static_cast<Eigen::Index>(poses.size()), columns.size());
  for (size_t r = 0; r < poses.size(); ++r)
    J.middleRows(rows_per_pose * r, rows_per_pose) = model.jacobian(x, poses[r], columns);
  std::vector<std::string> names;
  for (int c : columns) names.push_back(model.parameters()[c].name);
  ArmIdentifiability out;
  out.analysis = analyse_identifiability(J, names, options);
  // Back to parameter indices.
  for (int& k : out.analysis.identifiable) k = columns[k];
  for (RemovedParameter& r : out.analysis.removed) {
    r.column = columns[r.column];
    for (int& p : r.partners) p = columns[p];
  }
  const Eigen::VectorXd scale = model.parameter_scale();
  Eigen::MatrixXd Js(J.rows(), out.analysis.identifiable.size());
  for (size_t k = 0; k < out.analysis.identifiable.size(); ++k) {
    const int c = out.analysis.identifiable[k];
    const auto it = std::find(columns.begin(), columns.end(), c);
    Js.col(k) = J.col(it - columns.begin()) / scale[c];
  }
  out.indices = observability_indices(Js, static_cast<int>(poses.size()));
  return out;
}

PoseSelectionResult select_calibration_poses(const ArmCalibrationModel& model,
                                             const Eigen::VectorXd& x,
                                             const std::vector<Eigen::VectorXd>& candidates,
                                             const std::vector<int>& columns, int count,
                                             const PoseSelectionOptions& options) {
  const Eigen::VectorXd scale = model.parameter_scale();
  std::vector<Eigen::MatrixXd> blocks;
  blocks.reserve(candidates.size());
  for (const Eigen::VectorXd& q : candidates) {
    Eigen::MatrixXd J = model.jacobian(x, q, columns);
    for (size_t k = 0; k < columns.size(); ++k) J.col(k) /= scale[columns[k]];
    blocks.push_back(std::move(J));
  }
  return select_poses(blocks, count, options);
}

LinkCalibrationResult calibrate_links(const ArmCalibrationModel& model_in,
                                      const std::vector<ArmMeasurement>& calibration,
                                      const std::vector<ArmMeasurement>& holdout,
                                      const LinkCalibrationOptions& options) {
  if (calibration.empty()) throw Error("link calibration: no calibration measurements");
  if (!(options.loss_scale > 0) && options.loss != RobustLoss::None)
    throw Error("link calibration: the robust loss scale must be positive");
  for (const auto* set : {&calibration, &holdout})
    for (const ArmMeasurement& row : *set) {
      const std::string where = row.line > 0 ? " (line " + std::to_string(row.line) + ")" : "";
      if (row.q.size() != model_in.dof())
        throw Error("link calibration: a measurement" + where + " has " +
                    std::to_string(row.q.size()) + " joint values, the chain has " +
                    std::to_string(model_in.dof()));
      if (row.markers.cols() != model_in.num_markers())
        throw Error("link calibration: a measurement" + where + " has " +
                    std::to_string(row.markers.cols()) + " markers, the model " +
                    std::to_string(model_in.num_markers()));
      if (!row.q.allFinite() || !row.markers.allFinite())
        throw Error("link calibration: a measurement" + where + " is not finite");
    }
  LinkCalibrationResult result;
  result.model = model_in;
  ArmCalibrationModel& model = result.model;
  const int P = model.num_parameters();
  const std::vector<char> active = resolve_masks(model, options);
  Eigen::VectorXd x = model.nominal_parameters();

  // Registration of the nominal model to the data, then base and markers alone.
  bool base_free = false;
  for (int i = 0; i < 6; ++i) base_free = base_free || active[kBase + i];
  if (base_free) {
    Eigen::Matrix3Xd from(3, calibration.size() * model.num_markers()), to(3, from.cols());
    Eigen::Index c = 0;
    for (const ArmMeasurement& row : calibration) {
      const Eigen::Matrix3Xd p = model.markers_in_chain_base(x, row.q);
      for (int k = 0; k < model.num_markers(); ++k, ++c) {
        from.col(c) = p.col(k);
        to.col(c) = row.markers.col(k);
      }
    }
    model.set_base_reference(register_points(from, to));
  } else {
    model.set_base_reference(Eigen::Isometry3d::Identity());
  }
  std::vector<int> setup;
  for (int i = 0; i < P; ++i)
    if (active[i] && model.parameters()[i].group != ParameterGroup::Joint) setup.push_back(i);
  const SolveSummary first = solve_least_squares(model, calibration, x, setup, options);
  result.x_before = x;
  result.calibration_before = position_errors(model, x, calibration);
  if (!holdout.empty()) result.holdout_before = position_errors(model, x, holdout);

  // Identifiability of the free parameters at the registered nominal model.
  std::vector<int> columns;
  for (int i = 0; i < P; ++i)
    if (active[i]) columns.push_back(i);
  const int m = 3 * model.num_markers() * static_cast<int>(calibration.size());
  if (m <= static_cast<int>(columns.size()))
    throw Error("link calibration: " + std::to_string(calibration.size()) + " rows x " +
                std::to_string(model.num_markers()) + " markers give " + std::to_string(m) +
                " coordinates, too few for " + std::to_string(columns.size()) +
                " free parameters (use more measurement poses or mask parameters)");
  std::vector<Eigen::VectorXd> poses;
  for (const ArmMeasurement& row : calibration) poses.push_back(row.q);
  std::vector<int> kept;
  if (!columns.empty()) {
    const ArmIdentifiability ident =
        arm_identifiability(model, x, poses, columns, {options.rank_tolerance});
    kept = ident.analysis.identifiable;
    result.removed = ident.analysis.removed;
  }

  const SolveSummary solve = solve_least_squares(model, calibration, x, kept, options);
  result.x = x;
  result.iterations = first.iterations + solve.iterations;
  result.status = solve.converged && first.converged ? CalibrationStatus::Converged
                                                     : CalibrationStatus::NoConvergence;
  result.message = solve.message;
  result.calibration_after = position_errors(model, x, calibration);
  if (!holdout.empty()) result.holdout_after = position_errors(model, x, holdout);

  // Covariance sigma^2 (J_w^T J_w)^-1 of the identified parameters, J_w the Jacobian weighted
  // by the robust loss's rho'(s) (Ceres' first-order IRLS weights) and Huber's M-estimator
  // scale sigma^2 = sum(psi^2) / (m - p) / mean(rho') with psi^2 = rho'^2 s: the plain residual
  // variance without a loss, and outliers do not inflate it (sum(rho' s) would, by ~a|r| each).
  const int p = static_cast<int>(kept.size());
  result.identified = kept;
  Eigen::MatrixXd Jw(m, p), Js(m, p);
  std::unique_ptr<ceres::LossFunction> loss(make_loss(options.loss, options.loss_scale));
  double psi2 = 0.0, weight_sum = 0.0;
  Eigen::Index r0 = 0;
  const Eigen::VectorXd scale = model.parameter_scale();
  for (const ArmMeasurement& row : calibration)
    for (int k = 0; k < model.num_markers(); ++k, r0 += 3) {
      Eigen::VectorXd res;
      Eigen::MatrixXd J;
      evaluate_block(model, x, kept, row.q, k, Eigen::VectorXd(row.markers.col(k)), res, J);
      const double s = res.squaredNorm();
      double rho[3] = {s, 1.0, 0.0};
      if (loss) loss->Evaluate(s, rho);
      if (rho[1] < 0.5) ++result.downweighted;
      psi2 += rho[1] * rho[1] * s;
      weight_sum += rho[1];
      Jw.middleRows(r0, 3) = std::sqrt(rho[1]) * J;
      for (int c = 0; c < p; ++c) Js.block(r0, c, 3, 1) = J.col(c) / scale[kept[c]];
    }
  const double mean_weight = weight_sum / std::max<double>(m / 3, 1);
  const double sigma2 = psi2 / std::max(m - p, 1) / std::max(mean_weight, 1e-12);
  result.sigma = std::sqrt(sigma2);
  result.covariance = Eigen::MatrixXd::Zero(p, p);
  if (p > 0) {
    Eigen::VectorXd d(p);
    for (int c = 0; c < p; ++c) d[c] = std::max(Jw.col(c).norm(), 1e-300);
    const Eigen::MatrixXd Jn = Jw * d.cwiseInverse().asDiagonal();
    const Eigen::SelfAdjointEigenSolver<Eigen::MatrixXd> es(Jn.transpose() * Jn);
    const Eigen::VectorXd ev = es.eigenvalues();
    Eigen::VectorXd inv(p);
    for (int c = 0; c < p; ++c) inv[c] = ev[c] > 1e-14 * ev[p - 1] ? 1.0 / ev[c] : 0.0;
    const Eigen::MatrixXd An = es.eigenvectors() * inv.asDiagonal() * es.eigenvectors().transpose();
    result.covariance = sigma2 * d.cwiseInverse().asDiagonal() * An * d.cwiseInverse().asDiagonal();
  }
  result.indices = observability_indices(Js, static_cast<int>(calibration.size()));

  std::map<int, const RemovedParameter*> removed;
  for (const RemovedParameter& r : result.removed) removed[r.column] = &r;
  for (int i = 0; i < P; ++i) {
    ParameterEstimate e;
    e.parameter = model.parameters()[i];
    e.value = x[i];
    const auto k = std::find(kept.begin(), kept.end(), i);
    if (k != kept.end()) {
      e.status = ParameterStatus::Identified;
      const int c = static_cast<int>(k - kept.begin());
      e.stddev = std::sqrt(std::max(result.covariance(c, c), 0.0));
    } else if (removed.count(i)) {
      e.status = ParameterStatus::Removed;
      e.note = removed[i]->reason;
    } else {
      e.status = ParameterStatus::Fixed;
      e.note = "fixed by the mask";
    }
    result.parameters.push_back(e);
  }
  return result;
}

// ------------------------------------------------------------------------------------------
// Simulation

Eigen::VectorXd perturb_parameters(const ArmCalibrationModel& model, const Eigen::VectorXd& x0,
                                   const PerturbationOptions& options,
                                   const std::vector<int>& columns_in) {
  std::vector<int> columns = columns_in;
  if (columns.empty())
    for (int i = 0; i < model.num_parameters(); ++i)
      if (model.parameters()[i].group == ParameterGroup::Joint) columns.push_back(i);
  std::mt19937_64 rng(options.seed);
  Eigen::VectorXd x = x0;
  for (int c : columns) {
    const bool angle = model.parameters()[c].unit == ParameterUnit::Angle;
    const double lo = angle ? options.angle_min : options.length_min;
    const double hi = angle ? options.angle_max : options.length_max;
    const double magnitude = uniform(rng, lo, hi);
    x[c] = x0[c] + (uniform01(rng) < 0.5 ? -magnitude : magnitude);
  }
  return x;
}

std::vector<ArmMeasurement> simulate_measurements(const ArmCalibrationModel& model,
                                                  const Eigen::VectorXd& x_true,
                                                  const std::vector<Eigen::VectorXd>& poses,
                                                  const SimulationOptions& options) {
  std::mt19937_64 rng(options.seed);
  std::vector<ArmMeasurement> rows;
  for (const Eigen::VectorXd& q : poses) {
    ArmMeasurement row;
    row.q = q;
    row.markers = model.markers_in_measurement_frame(x_true, q);
    for (Eigen::Index k = 0; k < row.markers.cols(); ++k)
      for (int a = 0; a < 3; ++a) row.markers(a, k) += options.noise_stddev * gaussian(rng);
    rows.push_back(row);
  }
  // Outliers: distinct rows, marker 1 displaced in a random direction.
  const int n = static_cast<int>(rows.size());
  std::vector<int> order(n);
  for (int i = 0; i < n; ++i) order[i] = i;
  for (int i = n; i > 1; --i) std::swap(order[i - 1], order[rng() % i]);
  for (int o = 0; o < std::min(options.outliers, n); ++o) {
    Eigen::Vector3d dir(gaussian(rng), gaussian(rng), gaussian(rng));
    rows[order[o]].markers.col(0) += options.outlier_size * dir.normalized();
  }
  return rows;
}

// ------------------------------------------------------------------------------------------
// Export

namespace {

Eigen::Vector3d matrix_to_rpy(const Eigen::Matrix3d& R) {
  // URDF: R = Rz(yaw) Ry(pitch) Rx(roll).
  const double pitch = std::atan2(-R(2, 0), std::hypot(R(0, 0), R(1, 0)));
  if (std::hypot(R(0, 0), R(1, 0)) < 1e-12) return {0.0, pitch, std::atan2(-R(0, 1), R(1, 1))};
  return {std::atan2(R(2, 1), R(2, 2)), pitch, std::atan2(R(1, 0), R(0, 0))};
}

std::string vec_text(const Eigen::Vector3d& v) {
  return format_round_trip(v.x()) + " " + format_round_trip(v.y()) + " " + format_round_trip(v.z());
}

std::string origin_tag(const Eigen::Isometry3d& T) {
  return "<origin xyz=\"" + vec_text(T.translation()) + "\" rpy=\"" +
         vec_text(matrix_to_rpy(T.linear())) + "\"/>";
}

std::string read_text(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw Error(path + ": cannot read");
  std::ostringstream s;
  s << in.rdbuf();
  return s.str();
}

// Replaces the <origin> of the named top-level <joint> elements (those with a type attribute,
// so transmission joints are left alone), or inserts one; everything else stays byte for byte.
std::string edit_urdf_origins(const std::string& text,
                              const std::map<std::string, Eigen::Isometry3d>& origins,
                              const std::string& source) {
  std::vector<std::pair<size_t, size_t>> comments;
  for (size_t at = text.find("<!--"); at != std::string::npos; at = text.find("<!--", at + 4)) {
    const size_t end = text.find("-->", at + 4);
    comments.emplace_back(at, end == std::string::npos ? text.size() : end + 3);
    if (end == std::string::npos) break;
  }
  auto in_comment = [&](size_t pos) {
    for (const auto& [b, e] : comments)
      if (pos >= b && pos < e) return true;
    return false;
  };
  auto attribute = [](const std::string& tag, const std::string& name) -> std::string {
    for (size_t at = tag.find(name + "="); at != std::string::npos;
         at = tag.find(name + "=", at + 1)) {
      if (at > 0 && !std::isspace(static_cast<unsigned char>(tag[at - 1]))) continue;
      const size_t q = at + name.size() + 1;
      if (q >= tag.size() || (tag[q] != '"' && tag[q] != '\'')) continue;
      const size_t end = tag.find(tag[q], q + 1);
      if (end == std::string::npos) return "";
      return tag.substr(q + 1, end - q - 1);
    }
    return "";
  };
  struct Edit {
    size_t begin, end;
    std::string replacement;
  };
  std::vector<Edit> edits;
  std::set<std::string> done;
  for (size_t at = text.find("<joint"); at != std::string::npos; at = text.find("<joint", at + 6)) {
    const char next = at + 6 < text.size() ? text[at + 6] : '\0';
    if (!std::isspace(static_cast<unsigned char>(next)) || in_comment(at)) continue;
    const size_t tag_end = text.find('>', at);
    if (tag_end == std::string::npos) break;
    const std::string tag = text.substr(at, tag_end - at + 1);
    const std::string name = attribute(tag, "name");
    if (!origins.count(name) || attribute(tag, "type").empty()) continue;
    if (tag[tag.size() - 2] == '/')
      throw Error(source + ": joint '" + name + "' has no parent/child elements");
    size_t close = text.find("</joint>", tag_end);
    if (close == std::string::npos) throw Error(source + ": joint '" + name + "' is not closed");
    std::string replacement = origin_tag(origins.at(name));
    size_t o = text.find("<origin", tag_end);
    while (o != std::string::npos && o < close && in_comment(o)) o = text.find("<origin", o + 7);
    if (o != std::string::npos && o < close) {
      const size_t o_end = text.find('>', o);
      size_t end = o_end + 1;
      if (text[o_end - 1] != '/') {
        const size_t c = text.find("</origin>", o_end);
        if (c == std::string::npos || c > close)
          throw Error(source + ": the origin of joint '" + name + "' is not closed");
        end = c + 9;
      }
      edits.push_back({o, end, replacement});
    } else {
      edits.push_back({tag_end + 1, tag_end + 1, "\n    " + replacement});
    }
    if (!done.insert(name).second) throw Error(source + ": joint '" + name + "' appears twice");
  }
  for (const auto& [name, T] : origins)
    if (!done.count(name)) throw Error(source + ": joint '" + name + "' not found");
  std::sort(edits.begin(), edits.end(),
            [](const Edit& a, const Edit& b) { return a.begin > b.begin; });
  std::string out = text;
  for (const Edit& e : edits) out.replace(e.begin, e.end - e.begin, e.replacement);
  return out;
}

std::string limit_number(double v) {
  return format_round_trip(std::isfinite(v) ? v : 1e9);
}

// A URDF of the whole model (links by name, joints with origins, axes and limits), with the
// given origin overrides. For robots described by DH tables, which have no URDF of their own.
std::string model_to_urdf(const Model& model,
                          const std::map<std::string, Eigen::Isometry3d>& origins) {
  std::ostringstream out;
  out << "<?xml version=\"1.0\"?>\n<!-- Written by trajcal calibrate arm. -->\n";
  out << "<robot name=\"" << model.name() << "\">\n";
  for (const Link& l : model.links()) out << "  <link name=\"" << l.name << "\"/>\n";
  for (const Joint& j : model.joints()) {
    const auto it = origins.find(j.name);
    const Eigen::Isometry3d& origin = it != origins.end() ? it->second : j.origin;
    out << "  <joint name=\"" << j.name << "\" type=\"" << to_string(j.type) << "\">\n";
    out << "    <parent link=\"" << model.links()[j.parent_link].name << "\"/>\n";
    out << "    <child link=\"" << model.links()[j.child_link].name << "\"/>\n";
    out << "    " << origin_tag(origin) << "\n";
    if (j.type != JointType::Fixed) {
      out << "    <axis xyz=\"" << vec_text(j.axis) << "\"/>\n";
      out << "    <limit";
      if (j.type != JointType::Continuous)
        out << " lower=\"" << format_round_trip(j.limits.lower) << "\" upper=\""
            << format_round_trip(j.limits.upper) << "\"";
      out << " effort=\"" << limit_number(j.limits.effort) << "\" velocity=\""
          << limit_number(j.limits.velocity) << "\"/>\n";
    }
    out << "  </joint>\n";
  }
  out << "</robot>\n";
  return out.str();
}

std::string emit_yaml(const YAML::Node& root, const std::string& header) {
  YAML::Emitter e;
  e.SetDoublePrecision(17);
  e << root;
  if (!e.good()) throw Error("cannot write robot YAML: " + e.GetLastError());
  return header + e.c_str() + "\n";
}

std::string relative_to(const std::string& yaml_path, const std::string& file) {
  const fs::path p(file);
  if (p.is_absolute()) return file;
  return (fs::path(yaml_path).parent_path() / p).string();
}

}  // namespace

ExportedModel export_calibrated_robot(const ArmCalibrationModel& model, const Eigen::VectorXd& x,
                                      const std::string& dir, const std::string& description) {
  ExportedModel out;
  std::error_code ec;
  fs::create_directories(dir, ec);
  if (!fs::is_directory(dir)) throw Error(dir + ": cannot create the output directory");
  const std::string source = model.robot_source();
  const std::string ext = fs::path(source).extension().string();
  const bool yaml_source = ext == ".yaml" || ext == ".yml";
  const Robot robot = load_robot(source);
  const std::string header = "# " + description + "\n";

  bool as_table = model.from_dh_table();
  for (const CalibrationParameter& p : model.parameters())
    if (p.kind == "beta" && std::fabs(x[model.find_parameter(p.name)]) > 1e-12) as_table = false;

  const fs::path tmp = fs::path(dir) / (".calibration-tmp-" + std::to_string(::getpid()));
  fs::remove_all(tmp, ec);
  fs::create_directories(tmp, ec);
  if (!fs::is_directory(tmp)) throw Error(dir + ": cannot create a temporary directory");
  std::vector<std::string> written;  // file names inside tmp, robot.yaml last
  try {
    YAML::Node root = yaml_source ? YAML::LoadFile(source) : YAML::Node(YAML::NodeType::Map);
    if (!yaml_source) root["name"] = robot.name;
    root["description"] = description;
    if (as_table) {
      YAML::Node dh = root["dh"];
      const bool deg = dh["angle_unit"] && dh["angle_unit"].as<std::string>() == "deg";
      const bool mm = dh["length_unit"] && dh["length_unit"].as<std::string>() == "mm";
      YAML::Node rows = dh["joints"];
      for (int i = 0; i < model.dof(); ++i) {
        const CalibrationJoint& j = model.joints()[i];
        const double* xp = x.data() + model.joint_parameter_offset(i);
        const double theta = j.theta + xp[0], d = j.hayati ? j.d : j.d + xp[1];
        const double a = j.a + xp[2], alpha = j.alpha + xp[3];
        YAML::Node row = rows[i];
        row["theta"] = format_round_trip(deg ? theta * 180.0 / M_PI : theta);
        row["d"] = format_round_trip(mm ? d * 1e3 : d);
        row["a"] = format_round_trip(mm ? a * 1e3 : a);
        row["alpha"] = format_round_trip(deg ? alpha * 180.0 / M_PI : alpha);
      }
      out.dh_table = true;
    } else {
      const Model& m = *robot.model;
      std::map<std::string, Eigen::Isometry3d> origins;
      const std::vector<Eigen::Isometry3d> O = model.joint_origins(x);
      for (int i = 0; i < model.dof(); ++i) origins[model.joints()[i].name] = O[i];
      // Tip-side corrections go into the first fixed joint after the last moving one.
      const Eigen::Isometry3d tail = model.calibrated_urdf_tail(x);
      if (!tail.isApprox(model.urdf_tail(), 1e-13)) {
        const Frame& tip = m.frames()[m.frame(model.chain().tip_frame())];
        const Frame& base = m.frames()[m.frame(model.chain().base_frame())];
        std::vector<int> after;
        for (int j : m.joint_path(base.link, tip.link)) {
          if (m.joints()[j].is_actuated())
            after.clear();
          else
            after.push_back(j);
        }
        if (after.empty()) {
          out.warnings.push_back(
              "tip-side corrections cannot be written: the chain tip is the last moving link");
        } else {
          Eigen::Isometry3d rest = Eigen::Isometry3d::Identity();
          for (size_t k = 1; k < after.size(); ++k) rest = rest * m.joints()[after[k]].origin;
          rest = rest * tip.offset;
          origins[m.joints()[after[0]].name] = tail * rest.inverse();
        }
      }
      std::string urdf_text;
      std::string srdf_path;
      if (yaml_source && root["urdf"]) {
        const std::string urdf = relative_to(source, root["urdf"].as<std::string>());
        urdf_text = edit_urdf_origins(read_text(urdf), origins, urdf);
      } else if (!yaml_source) {
        urdf_text = edit_urdf_origins(read_text(source), origins, source);
        const fs::path srdf = fs::path(source).replace_extension(".srdf");
        if (fs::is_regular_file(srdf)) srdf_path = srdf.string();
      } else {
        urdf_text = model_to_urdf(m, origins);
      }
      if (yaml_source && root["srdf"])
        srdf_path = relative_to(source, root["srdf"].as<std::string>());
      root.remove("dh");
      root["urdf"] = "robot.urdf";
      write_file_atomically((tmp / "robot.urdf").string(), urdf_text);
      written.push_back("robot.urdf");
      if (!srdf_path.empty()) {
        root["srdf"] = "robot.srdf";
        write_file_atomically((tmp / "robot.srdf").string(), read_text(srdf_path));
        written.push_back("robot.srdf");
      }
      out.urdf = (fs::path(dir) / "robot.urdf").string();
    }
    write_file_atomically((tmp / "robot.yaml").string(), emit_yaml(root, header));
    written.push_back("robot.yaml");

    // The written files must reproduce the calibrated chain.
    const Robot reloaded = load_robot((tmp / "robot.yaml").string());
    const Chain chain = reloaded.resolve_chain(model.chain_spec());
    if (chain.joint_names() != model.chain().joint_names())
      throw Error("exported robot: the chain's joints differ (internal error)");
    for (const Eigen::VectorXd& q : model.random_poses(20, 11, 1.0)) {
      const Eigen::Matrix3Xd expected = model.markers_in_chain_base(x, q);
      const Eigen::Isometry3d T = chain.tip_pose(q);
      for (int k = 0; k < model.num_markers(); ++k)
        out.max_fk_difference = std::max(
            out.max_fk_difference,
            (T * Eigen::Vector3d(x.segment<3>(kMarkers + 3 * k)) - expected.col(k)).norm());
    }
    if (!(out.max_fk_difference < 1e-9))
      throw Error("exported robot does not reproduce the calibrated model (difference " +
                  format_round_trip(out.max_fk_difference) + " m; internal error)");
    for (const std::string& name : written) {
      fs::rename(tmp / name, fs::path(dir) / name, ec);
      if (ec) throw Error(dir + ": cannot move " + name + " into place");
    }
  } catch (...) {
    fs::remove_all(tmp, ec);
    throw;
  }
  fs::remove_all(tmp, ec);
  out.robot_yaml = (fs::path(dir) / "robot.yaml").string();
  return out;
}

}  // namespace trajcal
