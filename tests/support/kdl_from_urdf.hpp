#pragma once
// Independent kinematic oracles for the tests and the benchmark baselines, built on KDL.
//
// There is no kdl_parser here: the urdfdom -> KDL::Tree conversion below is our own, written
// the way kdl_parser does it (segment per link, named after the child link; for each joint
// F_parent_jnt = origin xyz + rotation, KDL::Joint(name, F.p, F.M * axis, RotAxis | TransAxis)).
// The origin rotation is taken from urdfdom's quaternion of the rpy, not through getRPY():
// see to_kdl(urdf::Pose) for why.
// It shares no code with trajcal's URDF loader except urdfdom's parser itself.
#include <kdl/chain.hpp>
#include <kdl/frames.hpp>
#include <kdl/tree.hpp>
#include <string>

#include "problems/dh.hpp"

namespace urdf {
class ModelInterface;
}

namespace trajcal::test {

// Throws std::runtime_error when urdfdom rejects the file / string.
KDL::Tree kdl_tree_from_urdf_model(const urdf::ModelInterface& model);
KDL::Tree kdl_tree_from_urdf_file(const std::string& path);
KDL::Tree kdl_tree_from_urdf_string(const std::string& xml);

// The serial chain between two segment (link) names; throws std::runtime_error when KDL
// cannot find it.
KDL::Chain kdl_chain(const KDL::Tree& tree, const std::string& base_link,
                     const std::string& tip_link);

// kdl_chain with every segment's inertia from the URDF inertials (kdl_parser's conversion), the
// links hanging off the chain on fixed joints folded into their parent: for KDL's dynamics
// solvers (ChainDynParam, ChainIdSolver_RNE, ChainExternalWrenchEstimator).
KDL::Chain kdl_dynamic_chain(const std::string& urdf_file, const std::string& base_link,
                             const std::string& tip_link);

// Folds fixed segments into their moving neighbours so the chain has exactly one segment per
// joint (plus one fixed segment only when the chain has no joints at all): KDL's fastest form,
// used as the fair baseline in the benchmarks. Same kinematics as the input chain.
KDL::Chain compact_chain(const KDL::Chain& chain);

// DH oracle: one KDL segment per row, tip frame of segment i = DH frame i.
//   Standard:  Segment(Joint(RotZ | TransZ), Frame::DH(a, alpha, d, theta))
//   Modified:  Segment(Joint((a,0,0), Rx(alpha) z, RotAxis | TransAxis),
//                      Frame::DH_Craig1989(a, alpha, d, theta))
KDL::Chain kdl_chain_from_dh(const trajcal::DhTable& table);

}  // namespace trajcal::test
