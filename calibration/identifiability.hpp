#pragma once
// Identifiability of calibration parameters from the identification Jacobian J (residual rows
// x parameter columns), independent of the model that produced J.
//
// Redundancy detection (analyse_identifiability). The columns are normalised to unit length
// (so units do not matter) and visited in priority order (column order: the caller puts the
// parameters it prefers to keep first). A column is kept when the part of it outside the span
// of the columns kept so far is longer than rank_tolerance (Gram-Schmidt with
// re-orthogonalisation); otherwise it is removed, and its least-squares expansion over the kept
// columns names the parameters it is redundant with. A final SVD of the kept columns removes
// further ones (lowest priority first) while sigma_min / sigma_max < rank_tolerance, which
// catches dependencies spread over many columns.
//
// Observability indices (Nahvi & Hollerbach 1996) of a Jacobian whose columns the caller has
// put in comparable units (link_calibration scales angle columns by a characteristic length):
// with singular values sigma_1 >= ... >= sigma_L and m measurement poses,
//   O1 = (sigma_1 ... sigma_L)^(1/L) / sqrt(m)    O2 = sigma_L / sigma_1
//   O3 = sigma_L                                   O4 = sigma_L^2 / sigma_1
// and the condition number sigma_1 / sigma_L.
//
// Pose selection (select_poses): choose `count` of the candidate poses (each with its own
// Jacobian block, rows x L) maximising an index: a greedy D-optimal start (each step adds the
// pose with the largest log det(A + J_c^T J_c), A the information matrix J^T J of the poses so
// far, regularised while rank-deficient), then DETMAX-style exchange passes (replace a chosen
// pose by the candidate that improves the index most) until no exchange helps.
#include <Eigen/Core>
#include <string>
#include <vector>

namespace trajcal {

enum class ObservabilityIndex { O1, O2, O3, O4 };
const char* to_string(ObservabilityIndex index);
ObservabilityIndex parse_observability_index(const std::string& text);  // throws trajcal::Error

struct ObservabilityIndices {
  int rank = 0;  // columns of the Jacobian the indices describe
  double condition_number = 0.0;
  double o1 = 0.0, o2 = 0.0, o3 = 0.0, o4 = 0.0;
  Eigen::VectorXd singular_values;  // descending
  double value(ObservabilityIndex index) const;
};

// `J_scaled` (rows x L) in comparable column units; num_poses = m of O1.
ObservabilityIndices observability_indices(const Eigen::MatrixXd& J_scaled, int num_poses);

struct IdentifiabilityOptions {
  double rank_tolerance = 1e-6;  // relative, on unit-length columns
};

struct RemovedParameter {
  int column = -1;
  std::string name;
  std::vector<int> partners;         // kept columns it is (nearly) a combination of
  std::vector<double> coefficients;  // column = sum coefficients[k] * partners[k] (raw units)
  std::string reason;                // one sentence naming the parameters
};

struct IdentifiabilityResult {
  std::vector<int> identifiable;          // kept columns, ascending
  std::vector<RemovedParameter> removed;  // in detection order
  // Of the kept columns of J after column normalisation (unit-free): rank decisions only.
  double normalised_condition_number = 0.0;
};

// names.size() == J.cols(). Throws trajcal::Error on size mismatches.
IdentifiabilityResult analyse_identifiability(const Eigen::MatrixXd& J,
                                              const std::vector<std::string>& names,
                                              const IdentifiabilityOptions& options = {});

struct PoseSelectionOptions {
  ObservabilityIndex index = ObservabilityIndex::O1;
  int max_passes = 20;  // exchange passes
};

struct PoseSelectionResult {
  std::vector<int> selected;  // candidate indices, ascending
  double greedy_value = 0.0;  // the index after the greedy start
  double value = 0.0;         // the index after the exchanges
  int exchanges = 0, passes = 0;
  ObservabilityIndices indices;  // of the selected poses
};

// pose_jacobians[c]: rows x L block of candidate c (same L for all, comparable units).
// Throws trajcal::Error when count is not in [1, candidates] or the blocks disagree in width.
PoseSelectionResult select_poses(const std::vector<Eigen::MatrixXd>& pose_jacobians, int count,
                                 const PoseSelectionOptions& options = {});

// The index of the poses `subset` (candidate indices) of `pose_jacobians`.
ObservabilityIndices subset_indices(const std::vector<Eigen::MatrixXd>& pose_jacobians,
                                    const std::vector<int>& subset);

}  // namespace trajcal
