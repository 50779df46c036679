#include "calibration/identifiability.hpp"

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>
#include <Eigen/QR>
#include <Eigen/SVD>
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <limits>
#include <numeric>

#include "problems/error.hpp"

namespace trajcal {

const char* to_string(ObservabilityIndex index) {
  switch (index) {
    case ObservabilityIndex::O1: return "O1";
    case ObservabilityIndex::O2: return "O2";
    case ObservabilityIndex::O3: return "O3";
    case ObservabilityIndex::O4: return "O4";
  }
  return "?";
}

ObservabilityIndex parse_observability_index(const std::string& text) {
  if (text == "O1" || text == "o1") return ObservabilityIndex::O1;
  if (text == "O2" || text == "o2") return ObservabilityIndex::O2;
  if (text == "O3" || text == "o3") return ObservabilityIndex::O3;
  if (text == "O4" || text == "o4") return ObservabilityIndex::O4;
  throw Error("unknown observability index '" + text + "' (expected O1, O2, O3 or O4)");
}

double ObservabilityIndices::value(ObservabilityIndex index) const {
  switch (index) {
    case ObservabilityIndex::O1: return o1;
    case ObservabilityIndex::O2: return o2;
    case ObservabilityIndex::O3: return o3;
    case ObservabilityIndex::O4: return o4;
  }
  return 0.0;
}

namespace {

ObservabilityIndices indices_from_singular_values(const Eigen::VectorXd& sigma, int num_poses) {
  ObservabilityIndices out;
  out.rank = static_cast<int>(sigma.size());
  out.singular_values = sigma;
  if (sigma.size() == 0) return out;
  const double smax = sigma[0], smin = sigma[sigma.size() - 1];
  double log_sum = 0.0;
  for (Eigen::Index i = 0; i < sigma.size(); ++i)
    log_sum += sigma[i] > 0 ? std::log(sigma[i]) : -std::numeric_limits<double>::infinity();
  out.o1 = std::exp(log_sum / static_cast<double>(sigma.size())) /
           std::sqrt(static_cast<double>(std::max(num_poses, 1)));
  out.o2 = smax > 0 ? smin / smax : 0.0;
  out.o3 = smin;
  out.o4 = smax > 0 ? smin * smin / smax : 0.0;
  out.condition_number = smin > 0 ? smax / smin : std::numeric_limits<double>::infinity();
  return out;
}

Eigen::VectorXd singular_values(const Eigen::MatrixXd& J) {
  const Eigen::Index L = J.cols();
  Eigen::VectorXd s = Eigen::VectorXd::Zero(L);
  if (J.rows() == 0 || L == 0) return s;
  const Eigen::BDCSVD<Eigen::MatrixXd> svd(J);
  const Eigen::VectorXd& v = svd.singularValues();  // min(rows, L), descending
  s.head(v.size()) = v;
  return s;
}

std::string format_coefficient(double c) {
  char buffer[32];
  std::snprintf(buffer, sizeof buffer, "%.3g", c);
  return buffer;
}

}  // namespace

ObservabilityIndices observability_indices(const Eigen::MatrixXd& J_scaled, int num_poses) {
  return indices_from_singular_values(singular_values(J_scaled), num_poses);
}

IdentifiabilityResult analyse_identifiability(const Eigen::MatrixXd& J,
                                              const std::vector<std::string>& names,
                                              const IdentifiabilityOptions& options) {
  const Eigen::Index P = J.cols();
  if (static_cast<Eigen::Index>(names.size()) != P)
    throw Error("identifiability: " + std::to_string(names.size()) + " names for " +
                std::to_string(P) + " Jacobian columns");
  if (!(options.rank_tolerance > 0 && options.rank_tolerance < 1))
    throw Error("identifiability: the rank tolerance must lie in (0, 1)");
  const double tol = options.rank_tolerance;
  IdentifiabilityResult result;
  Eigen::VectorXd norms(P);
  for (Eigen::Index j = 0; j < P; ++j) norms[j] = J.col(j).norm();
  const double max_norm = P > 0 ? norms.maxCoeff() : 0.0;

  std::vector<int> kept;
  std::vector<int> dependent;  // non-zero columns in the span of the kept ones
  Eigen::MatrixXd Q(J.rows(), 0);
  for (Eigen::Index j = 0; j < P; ++j) {
    if (!(norms[j] > 1e-12 * max_norm) || norms[j] == 0.0) {
      RemovedParameter r;
      r.column = static_cast<int>(j);
      r.name = names[j];
      r.reason = names[j] + " does not affect the measurements (unobservable)";
      result.removed.push_back(r);
      continue;
    }
    const Eigen::VectorXd v = J.col(j) / norms[j];
    Eigen::VectorXd res = v;
    for (int pass = 0; pass < 2; ++pass) res -= Q * (Q.transpose() * res);
    const double rn = res.norm();
    if (rn > tol) {
      Q.conservativeResize(Eigen::NoChange, Q.cols() + 1);
      Q.col(Q.cols() - 1) = res / rn;
      kept.push_back(static_cast<int>(j));
    } else {
      dependent.push_back(static_cast<int>(j));
    }
  }

  // Dependencies spread over many columns can pass the one-by-one test.
  std::vector<int> nearly;
  while (kept.size() > 1) {
    Eigen::MatrixXd K(J.rows(), kept.size());
    for (size_t k = 0; k < kept.size(); ++k) K.col(k) = J.col(kept[k]) / norms[kept[k]];
    const Eigen::JacobiSVD<Eigen::MatrixXd> svd(K, Eigen::ComputeThinV);
    const Eigen::VectorXd& s = svd.singularValues();
    if (s.size() < static_cast<Eigen::Index>(kept.size()) || s[s.size() - 1] < tol * s[0]) {
      const Eigen::VectorXd v =
          svd.matrixV().col(std::min<Eigen::Index>(s.size(), kept.size()) - 1).cwiseAbs();
      const double vmax = v.maxCoeff();
      for (int k = static_cast<int>(kept.size()) - 1; k >= 0; --k) {
        if (v[k] > 0.1 * vmax) {
          nearly.push_back(kept[k]);
          kept.erase(kept.begin() + k);
          break;
        }
      }
      continue;
    }
    result.normalised_condition_number = s[0] / s[s.size() - 1];
    break;
  }
  if (kept.size() == 1) result.normalised_condition_number = 1.0;

  // Name the partners of each removed column: its least-squares expansion over the kept ones.
  Eigen::MatrixXd K(J.rows(), kept.size());
  for (size_t k = 0; k < kept.size(); ++k) K.col(k) = J.col(kept[k]);
  const Eigen::ColPivHouseholderQR<Eigen::MatrixXd> qr(K);
  auto describe = [&](int j, bool near) {
    RemovedParameter r;
    r.column = j;
    r.name = names[j];
    if (!kept.empty()) {
      const Eigen::VectorXd c = qr.solve(J.col(j));
      std::vector<std::pair<double, int>> contributions;
      for (size_t k = 0; k < kept.size(); ++k) {
        const double share = std::fabs(c[k]) * norms[kept[k]] / norms[j];
        if (share > 0.05) contributions.emplace_back(share, static_cast<int>(k));
      }
      std::sort(contributions.rbegin(), contributions.rend());
      for (const auto& [share, k] : contributions) {
        r.partners.push_back(kept[k]);
        r.coefficients.push_back(c[k]);
      }
    }
    if (r.partners.size() == 1) {
      const std::string& p = names[r.partners[0]];
      const double c = r.coefficients[0];
      if (std::fabs(c - 1.0) < 1e-3)
        r.reason = names[j] + " and " + p + " are redundant (only their sum is identifiable)";
      else if (std::fabs(c + 1.0) < 1e-3)
        r.reason =
            names[j] + " and " + p + " are redundant (only their difference is identifiable)";
      else
        r.reason = names[j] + " and " + p + " are redundant (only " + p + " + " +
                   format_coefficient(1.0 / c) + " * " + names[j] + " is identifiable)";
    } else if (!r.partners.empty()) {
      r.reason = names[j] + " is a linear combination of ";
      const size_t shown = std::min<size_t>(r.partners.size(), 5);
      for (size_t k = 0; k < shown; ++k)
        r.reason += (k == 0                                         ? ""
                     : k + 1 == shown && shown == r.partners.size() ? " and "
                                                                    : ", ") +
                    names[r.partners[k]];
      if (shown < r.partners.size())
        r.reason += " and " + std::to_string(r.partners.size() - shown) + " more";
      r.reason += " (not identifiable separately)";
    } else {
      r.reason = names[j] + " is not identifiable with these poses";
    }
    if (near) r.reason += " [nearly: sigma_min/sigma_max below the rank tolerance]";
    result.removed.push_back(r);
  };
  for (int j : dependent) describe(j, false);
  for (int j : nearly) describe(j, true);
  std::sort(kept.begin(), kept.end());
  result.identifiable = kept;
  return result;
}

// ------------------------------------------------------------------------------------------
// Pose selection

namespace {

// The index of information matrix A (= J^T J) of m poses; for O1 the regularised log det
// (monotone in O1 at fixed m, and defined while A is rank-deficient).
double objective(const Eigen::MatrixXd& A, ObservabilityIndex index, double eps) {
  const Eigen::Index L = A.rows();
  if (index == ObservabilityIndex::O1) {
    const Eigen::LLT<Eigen::MatrixXd> llt(A + eps * Eigen::MatrixXd::Identity(L, L));
    if (llt.info() != Eigen::Success) return -std::numeric_limits<double>::infinity();
    return 2.0 * llt.matrixLLT().diagonal().array().log().sum();
  }
  const Eigen::SelfAdjointEigenSolver<Eigen::MatrixXd> es(A, Eigen::EigenvaluesOnly);
  const double lmin = std::max(es.eigenvalues()[0], 0.0), lmax = es.eigenvalues()[L - 1];
  if (!(lmax > 0)) return 0.0;
  switch (index) {
    case ObservabilityIndex::O2: return std::sqrt(lmin / lmax);
    case ObservabilityIndex::O3: return std::sqrt(lmin);
    default: return lmin / std::sqrt(lmax);
  }
}

// log det(I + B^T B) with B = L^-1 J^T: the gain in log det(A) from adding J's rows.
double log_det_gain(const Eigen::LLT<Eigen::MatrixXd>& llt, const Eigen::MatrixXd& Jc) {
  const Eigen::MatrixXd B = llt.matrixL().solve(Jc.transpose());
  Eigen::MatrixXd S = B.transpose() * B;
  S.diagonal().array() += 1.0;
  const Eigen::LLT<Eigen::MatrixXd> small(S);
  return 2.0 * small.matrixLLT().diagonal().array().log().sum();
}

}  // namespace

ObservabilityIndices subset_indices(const std::vector<Eigen::MatrixXd>& pose_jacobians,
                                    const std::vector<int>& subset) {
  if (subset.empty() || pose_jacobians.empty()) return {};
  Eigen::Index rows = 0;
  for (int c : subset) rows += pose_jacobians.at(c).rows();
  Eigen::MatrixXd J(rows, pose_jacobians[subset[0]].cols());
  Eigen::Index r = 0;
  for (int c : subset) {
    J.middleRows(r, pose_jacobians[c].rows()) = pose_jacobians[c];
    r += pose_jacobians[c].rows();
  }
  return observability_indices(J, static_cast<int>(subset.size()));
}

PoseSelectionResult select_poses(const std::vector<Eigen::MatrixXd>& pose_jacobians, int count,
                                 const PoseSelectionOptions& options) {
  const int C = static_cast<int>(pose_jacobians.size());
  if (C == 0) throw Error("pose selection: no candidate poses");
  if (count < 1 || count > C)
    throw Error("pose selection: cannot choose " + std::to_string(count) + " of " +
                std::to_string(C) + " candidate poses");
  const Eigen::Index L = pose_jacobians[0].cols();
  if (L == 0) throw Error("pose selection: the Jacobian blocks have no columns");
  double trace = 0.0;
  for (const Eigen::MatrixXd& J : pose_jacobians) {
    if (J.cols() != L) throw Error("pose selection: candidate Jacobian blocks differ in width");
    trace += J.squaredNorm();
  }
  const double eps = 1e-9 * std::max(trace / C / static_cast<double>(L), 1e-300);

  PoseSelectionResult result;
  std::vector<char> chosen(C, 0);
  std::vector<int> selected;
  Eigen::MatrixXd A = Eigen::MatrixXd::Zero(L, L);
  const Eigen::MatrixXd I = Eigen::MatrixXd::Identity(L, L);
  for (int step = 0; step < count; ++step) {
    const Eigen::LLT<Eigen::MatrixXd> llt(A + eps * I);
    int best = -1;
    double best_gain = -std::numeric_limits<double>::infinity();
    for (int c = 0; c < C; ++c) {
      if (chosen[c]) continue;
      const double gain = log_det_gain(llt, pose_jacobians[c]);
      if (gain > best_gain) {
        best_gain = gain;
        best = c;
      }
    }
    chosen[best] = 1;
    selected.push_back(best);
    A.noalias() += pose_jacobians[best].transpose() * pose_jacobians[best];
  }
  result.greedy_value = subset_indices(pose_jacobians, selected).value(options.index);

  double f = objective(A, options.index, eps);
  for (int pass = 0; pass < options.max_passes; ++pass) {
    ++result.passes;
    bool improved = false;
    for (size_t i = 0; i < selected.size(); ++i) {
      const int out = selected[i];
      const Eigen::MatrixXd A_minus = A - pose_jacobians[out].transpose() * pose_jacobians[out];
      int best = -1;
      double best_f = f;
      if (options.index == ObservabilityIndex::O1) {
        const Eigen::LLT<Eigen::MatrixXd> llt(A_minus + eps * I);
        if (llt.info() != Eigen::Success) continue;
        const double base = 2.0 * llt.matrixLLT().diagonal().array().log().sum();
        for (int c = 0; c < C; ++c) {
          if (chosen[c]) continue;
          const double fc = base + log_det_gain(llt, pose_jacobians[c]);
          if (fc > best_f + 1e-10 * std::fabs(best_f) + 1e-12) {
            best_f = fc;
            best = c;
          }
        }
      } else {
        for (int c = 0; c < C; ++c) {
          if (chosen[c]) continue;
          const double fc = objective(A_minus + pose_jacobians[c].transpose() * pose_jacobians[c],
                                      options.index, eps);
          if (fc > best_f * (1.0 + 1e-10) + 1e-300) {
            best_f = fc;
            best = c;
          }
        }
      }
      if (best < 0) continue;
      chosen[out] = 0;
      chosen[best] = 1;
      selected[i] = best;
      A = A_minus + pose_jacobians[best].transpose() * pose_jacobians[best];
      f = best_f;
      ++result.exchanges;
      improved = true;
    }
    if (!improved) break;
  }
  std::sort(selected.begin(), selected.end());
  result.selected = selected;
  result.indices = subset_indices(pose_jacobians, selected);
  result.value = result.indices.value(options.index);
  return result;
}

}  // namespace trajcal
