// DH tables (problems/dh.cpp): a standard DH table, the equivalent modified (Craig) table and
// an equivalent URDF generated from the DH matrices give the same frames, and match KDL's
// Frame::DH / Frame::DH_Craig1989 chains and a direct product of the DH matrices.
#include <gtest/gtest.h>

#include <cmath>
#include <iomanip>
#include <kdl/chainfksolverpos_recursive.hpp>
#include <random>
#include <sstream>

#include "problems/chain.hpp"
#include "problems/dh.hpp"
#include "problems/error.hpp"
#include "problems/kinematics.hpp"
#include "problems/urdf_loader.hpp"
#include "tests/support/kdl_from_urdf.hpp"
#include "tests/support/test_support.hpp"

namespace trajcal::test {
namespace {

constexpr int kSamples = 2000;
constexpr double kTol = 1e-12;

Eigen::Isometry3d Rz(double a) {
  return Eigen::Isometry3d(Eigen::AngleAxisd(a, Eigen::Vector3d::UnitZ()));
}
Eigen::Isometry3d Rx(double a) {
  return Eigen::Isometry3d(Eigen::AngleAxisd(a, Eigen::Vector3d::UnitX()));
}
Eigen::Isometry3d Tx(double v) {
  return Eigen::Isometry3d(Eigen::Translation3d(v, 0, 0));
}
Eigen::Isometry3d Tz(double v) {
  return Eigen::Isometry3d(Eigen::Translation3d(0, 0, v));
}

// A 7-DOF arm with non-zero a, d, alpha and theta offsets and one prismatic row (row 3).
DhTable standard_table() {
  struct R {
    double theta, d, a, alpha;
    bool prismatic;
  };
  const R rows[] = {
      {0.10, 0.30, 0.05, -M_PI / 2, false}, {-0.20, 0.00, 0.25, 0.30, false},
      {0.00, 0.10, 0.02, M_PI / 2, true},   {0.40, -0.05, 0.00, -M_PI / 2, false},
      {0.00, 0.20, 0.03, M_PI / 2, false},  {0.25, 0.00, 0.00, -M_PI / 2, false},
      {-0.10, 0.08, 0.01, 0.20, false},
  };
  DhTable t;
  t.name = "dh_test_arm";
  t.base_link = "base";
  t.convention = DhConvention::Standard;
  for (int i = 0; i < 7; ++i) {
    DhRow row;
    row.joint_name = "j" + std::to_string(i + 1);
    row.link_name = "link" + std::to_string(i + 1);
    row.type = rows[i].prismatic ? JointType::Prismatic : JointType::Revolute;
    row.theta = rows[i].theta;
    row.d = rows[i].d;
    row.a = rows[i].a;
    row.alpha = rows[i].alpha;
    row.limits.lower = rows[i].prismatic ? 0.0 : -2.5;
    row.limits.upper = rows[i].prismatic ? 0.3 : 2.5;
    row.limits.velocity = 1.0;
    row.limits.effort = 10.0;
    t.rows.push_back(row);
  }
  return t;
}

// Standard -> Craig: regroup Rz(th1)Tz(d1) [Tx(a1)Rx(al1) Rz(th2)Tz(d2)] ... Tx(an)Rx(aln):
// modified row 1 has alpha = a = 0, row i > 1 takes alpha(i-1), a(i-1) of the standard table;
// standard frame i = modified frame i * Tx(a_i) Rx(alpha_i).
DhTable modified_from_standard(const DhTable& s) {
  DhTable m = s;
  m.convention = DhConvention::Modified;
  for (size_t i = 0; i < s.rows.size(); ++i) {
    m.rows[i].a = i == 0 ? 0.0 : s.rows[i - 1].a;
    m.rows[i].alpha = i == 0 ? 0.0 : s.rows[i - 1].alpha;
  }
  return m;
}

Eigen::Isometry3d standard_offset(const DhRow& row) {
  return Tx(row.a) * Rx(row.alpha);
}

// Direct products of the DH matrices, frames 1..n.
std::vector<Eigen::Isometry3d> direct_frames(const DhTable& t, const Eigen::VectorXd& q) {
  std::vector<Eigen::Isometry3d> out;
  Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
  for (size_t i = 0; i < t.rows.size(); ++i) {
    const DhRow& r = t.rows[i];
    const bool pr = r.type == JointType::Prismatic;
    const double th = r.theta + (pr ? 0.0 : q[i]);
    const double d = r.d + (pr ? q[i] : 0.0);
    if (t.convention == DhConvention::Standard)
      T = T * Rz(th) * Tz(d) * Tx(r.a) * Rx(r.alpha);
    else
      T = T * Rx(r.alpha) * Tx(r.a) * Rz(th) * Tz(d);
    out.push_back(T);
  }
  return out;
}

Eigen::Vector3d matrix_to_rpy(const Eigen::Matrix3d& R) {
  // R = Rz(yaw) Ry(pitch) Rx(roll), away from pitch = +-pi/2.
  const double pitch = std::atan2(-R(2, 0), std::hypot(R(0, 0), R(1, 0)));
  const double roll = std::atan2(R(2, 1), R(2, 2));
  const double yaw = std::atan2(R(1, 0), R(0, 0));
  return {roll, pitch, yaw};
}

// URDF whose link i is modified-DH frame i: origin = Rx(alpha) Tx(a) Rz(theta) Tz(d), axis z.
std::string urdf_from_modified(const DhTable& m) {
  std::ostringstream x;
  x << std::setprecision(17);
  x << "<?xml version=\"1.0\"?>\n<robot name=\"" << m.name << "_urdf\">\n";
  x << "  <link name=\"" << m.base_link << "\"/>\n";
  std::string parent = m.base_link;
  for (const DhRow& r : m.rows) {
    const Eigen::Isometry3d O = Rx(r.alpha) * Tx(r.a) * Rz(r.theta) * Tz(r.d);
    const Eigen::Vector3d p = O.translation(), rpy = matrix_to_rpy(O.linear());
    x << "  <link name=\"" << r.link_name << "\"/>\n";
    x << "  <joint name=\"" << r.joint_name << "\" type=\""
      << (r.type == JointType::Prismatic ? "prismatic" : "revolute") << "\">\n";
    x << "    <parent link=\"" << parent << "\"/>\n    <child link=\"" << r.link_name << "\"/>\n";
    x << "    <origin xyz=\"" << p.x() << " " << p.y() << " " << p.z() << "\" rpy=\"" << rpy.x()
      << " " << rpy.y() << " " << rpy.z() << "\"/>\n";
    x << "    <axis xyz=\"0 0 1\"/>\n";
    x << "    <limit lower=\"" << r.limits.lower << "\" upper=\"" << r.limits.upper
      << "\" velocity=\"" << r.limits.velocity << "\" effort=\"" << r.limits.effort << "\"/>\n";
    x << "  </joint>\n";
    parent = r.link_name;
  }
  x << "</robot>\n";
  return x.str();
}

void expect_near(const Eigen::Isometry3d& a, const Eigen::Isometry3d& b, const std::string& what) {
  EXPECT_LE(position_error(a, b), kTol) << what;
  EXPECT_LE(rotation_error(a, b), kTol) << what;
}

TEST(DhTables, ModelNamesJointsInTableOrder) {
  const DhTable s = standard_table();
  for (const DhTable& t : {s, modified_from_standard(s)}) {
    const Model model = model_from_dh(t);
    ASSERT_EQ(model.nq(), 7);
    for (int i = 0; i < 7; ++i) {
      EXPECT_EQ(model.q_names()[i], t.rows[i].joint_name);
      EXPECT_EQ(model.lower_limits()[i], t.rows[i].limits.lower);
      EXPECT_EQ(model.upper_limits()[i], t.rows[i].limits.upper);
      EXPECT_GE(model.find_frame(t.rows[i].link_name), 0);
    }
    EXPECT_EQ(model.links()[0].name, "base");
  }
}

TEST(DhTables, StandardModifiedUrdfAndKdlAgree) {
  const DhTable std_table = standard_table();
  const DhTable mod_table = modified_from_standard(std_table);
  const Model std_model = model_from_dh(std_table);
  Model mod_model = model_from_dh(mod_table);
  // Standard DH frames expressed on the modified model: frame i * Tx(a_i) Rx(alpha_i).
  for (const DhRow& r : std_table.rows)
    mod_model.add_frame("std_" + r.link_name, mod_model.link(r.link_name), standard_offset(r));
  const std::string urdf = urdf_from_modified(mod_table);
  const Model urdf_model = load_urdf_string(urdf, "dh_test_arm.urdf");
  const KDL::Chain kdl_std = kdl_chain_from_dh(std_table);
  const KDL::Chain kdl_mod = kdl_chain_from_dh(mod_table);
  const KDL::Chain kdl_urdf = kdl_chain(kdl_tree_from_urdf_string(urdf), "base", "link7");
  KDL::ChainFkSolverPos_recursive fk_std(kdl_std), fk_mod(kdl_mod), fk_urdf(kdl_urdf);

  const int n = static_cast<int>(std_table.rows.size());
  std::vector<Chain> std_chains, mod_chains, urdf_chains, mod_as_std_chains;
  for (const DhRow& r : std_table.rows) {
    std_chains.emplace_back(std_model, "base", r.link_name);
    mod_chains.emplace_back(mod_model, "base", r.link_name);
    urdf_chains.emplace_back(urdf_model, "base", r.link_name);
    mod_as_std_chains.emplace_back(mod_model, "base", "std_" + r.link_name);
  }
  ASSERT_EQ(std_chains.back().dof(), n);
  ASSERT_EQ(mod_chains.back().dof(), n);
  ASSERT_EQ(urdf_chains.back().dof(), n);
  KinematicsData std_data(std_model), mod_data(mod_model);

  std::mt19937_64 rng(5);
  KDL::JntArray q_kdl(n);
  KDL::Frame F;
  for (int s = 0; s < kSamples; ++s) {
    const Eigen::VectorXd q =
        random_configuration(std_model.lower_limits(), std_model.upper_limits(), rng);
    for (int i = 0; i < n; ++i) q_kdl(i) = q[i];
    const auto std_direct = direct_frames(std_table, q);
    const auto mod_direct = direct_frames(mod_table, q);
    forward_kinematics(std_model, std_data, q);
    forward_kinematics(mod_model, mod_data, q);
    for (int i = 0; i < n; ++i) {
      const std::string at = "frame " + std::to_string(i + 1) + " sample " + std::to_string(s);
      const Eigen::VectorXd qi = q.head(i + 1);
      // The oracles agree with each other (sanity of the test itself).
      expect_near(mod_direct[i] * standard_offset(std_table.rows[i]), std_direct[i],
                  "regrouping " + at);
      ASSERT_GE(fk_std.JntToCart(q_kdl, F, i + 1), 0);
      expect_near(to_eigen(F), std_direct[i], "KDL Frame::DH " + at);
      ASSERT_GE(fk_mod.JntToCart(q_kdl, F, i + 1), 0);
      expect_near(to_eigen(F), mod_direct[i], "KDL Frame::DH_Craig1989 " + at);
      // trajcal: standard, modified, modified + offset, URDF, whole-tree FK.
      expect_near(std_chains[i].tip_pose(qi), std_direct[i], "standard DH model " + at);
      expect_near(mod_chains[i].tip_pose(qi), mod_direct[i], "modified DH model " + at);
      expect_near(mod_as_std_chains[i].tip_pose(qi), std_direct[i], "modified + offset " + at);
      expect_near(urdf_chains[i].tip_pose(qi), mod_direct[i], "URDF model " + at);
      expect_near(frame_pose(std_model, std_data, std_model.frame(std_table.rows[i].link_name)),
                  std_direct[i], "standard DH whole-tree FK " + at);
      expect_near(frame_pose(mod_model, mod_data, mod_model.frame(mod_table.rows[i].link_name)),
                  mod_direct[i], "modified DH whole-tree FK " + at);
    }
    ASSERT_GE(fk_urdf.JntToCart(q_kdl, F), 0);
    expect_near(to_eigen(F), mod_direct.back(),
                "KDL from the generated URDF, sample " + std::to_string(s));
    if (HasFailure()) break;
  }
}

TEST(DhTables, StandardRowsAddAxisFramesThatChainsFoldAway) {
  const DhTable t = standard_table();
  const Model model = model_from_dh(t);
  for (const DhRow& r : t.rows)
    EXPECT_GE(model.find_frame(r.joint_name + "_axis"), 0) << r.joint_name;
  const Chain chain(model, "base", "link7");
  EXPECT_EQ(chain.dof(), 7);
  EXPECT_EQ(chain.joint_names(),
            std::vector<std::string>({"j1", "j2", "j3", "j4", "j5", "j6", "j7"}));
  ASSERT_EQ(chain.joint_types().size(), 7u);
  EXPECT_EQ(chain.joint_types()[2], JointType::Prismatic);
}

TEST(DhTables, EmptyTableIsAnError) {
  DhTable t;
  EXPECT_THROW(model_from_dh(t), Error);
}

}  // namespace
}  // namespace trajcal::test
