// trajcal calibrate arm: link (kinematic) calibration of a serial chain from marker positions
// measured by a tracker (calibration/link_calibration.hpp). Writes the calibrated robot
// (robot.yaml, + robot.urdf / robot.srdf for URDF models) and report.json into --out, and prints
// a table or (--json) the report.
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <iostream>
#include <memory>

#include "apps/calibrate_commands.hpp"
#include "apps/cli_common.hpp"
#include "calibration/link_calibration.hpp"
#include "calibration/measurements_csv.hpp"
#include "problems/configuration.hpp"
#include "problems/error.hpp"
#include "problems/text_files.hpp"

namespace trajcal::cli {
namespace {

struct CalibrateArmOptions : CommonOptions {
  std::string chain;
  std::string data;
  std::string model;  // default: dh for DH robots, urdf otherwise
  double holdout = 0.3;
  std::uint64_t seed = 1;
  int markers = 0;  // 0: from the file
  std::vector<std::string> marker_guess;
  std::string loss = "huber";
  double loss_scale_mm = 0.1;
  std::vector<std::string> masks;
  std::string free;
  std::string joint_unit, length_unit;
  double rank_tolerance = 1e-6;
  bool no_hayati = false;
  int max_iterations = 200;
  std::string out;
};

constexpr double kMmPerM = 1e3;
constexpr double kDegPerRad = 180.0 / M_PI;

// Display units of the table: mm and deg.
double display(const CalibrationParameter& p, double si) {
  return si * (p.unit == ParameterUnit::Length ? kMmPerM : kDegPerRad);
}
const char* display_unit(const CalibrationParameter& p) {
  return p.unit == ParameterUnit::Length ? "mm" : "deg";
}

nlohmann::json stats_json(const PositionErrorStats& s) {
  return {{"points", s.points}, {"rmse_m", s.rmse}, {"mean_m", s.mean}, {"max_m", s.max}};
}

const char* group_name(ParameterGroup g) {
  return g == ParameterGroup::Base ? "base" : g == ParameterGroup::Marker ? "marker" : "joint";
}

std::string chain_of(const Robot& robot, const std::string& given) {
  if (!given.empty()) return given;
  if (robot.chains.size() == 1) return robot.chains[0].name;
  std::string names;
  for (const NamedChain& c : robot.chains) names += (names.empty() ? "" : ", ") + c.name;
  throw Error("robot '" + robot.name + "' has " + std::to_string(robot.chains.size()) +
              " chains (" + names + "): choose one with --chain NAME or BASE:TIP");
}

int run(const CalibrateArmOptions& o) {
  if (o.data.empty()) throw Error("--data: give the measurement CSV");
  if (o.out.empty()) throw Error("--out: give the output directory");
  if (!(o.holdout >= 0.0 && o.holdout < 1.0))
    throw Error("--holdout must lie in [0, 1), got " + format_number(o.holdout, 3));
  if (o.markers < 0 || o.markers > 3) throw Error("--markers must be 1, 2 or 3");
  if (!(o.loss_scale_mm > 0) || !std::isfinite(o.loss_scale_mm))
    throw Error("--loss-scale must be a positive number of mm");
  if (!(o.rank_tolerance > 0 && o.rank_tolerance < 1)) throw Error("--rank-tol must lie in (0, 1)");
  const RobustLoss loss = parse_robust_loss(o.loss);

  const Robot robot = load_robot(o.robot);
  const std::string chain_spec = chain_of(robot, o.chain);
  const Chain chain = robot.resolve_chain(chain_spec);
  const LinkModel kind = o.model.empty() ? default_link_model(robot) : parse_link_model(o.model);

  MeasurementColumns columns;
  columns.joint_names = chain.joint_names();
  for (JointType t : chain.joint_types()) columns.prismatic.push_back(t == JointType::Prismatic);
  for (const std::string& name : robot.model->q_names())
    if (std::find(columns.joint_names.begin(), columns.joint_names.end(), name) ==
        columns.joint_names.end())
      columns.ignored_joint_names.push_back(name);
  MeasurementCsvOptions csv;
  if (!o.joint_unit.empty()) csv.joint_unit = parse_angle_unit(o.joint_unit, "--joint-unit");
  if (!o.length_unit.empty()) csv.length_unit = parse_length_unit(o.length_unit, "--length-unit");
  csv.expected_markers = o.markers;
  const MeasurementTable table = load_measurements_csv(o.data, columns, csv);

  ArmModelOptions mo;
  mo.model = kind;
  mo.num_markers = table.num_markers;
  mo.hayati = !o.no_hayati;
  for (const std::string& text : o.marker_guess) {
    const Eigen::VectorXd v = parse_vector(text, "--marker");
    if (v.size() != 3 || !v.allFinite())
      throw Error("--marker: expected 3 finite numbers (x y z in m, tip frame), got '" + text +
                  "'");
    mo.marker_guess.emplace_back(v[0], v[1], v[2]);
  }
  if (!mo.marker_guess.empty() && static_cast<int>(mo.marker_guess.size()) != table.num_markers)
    throw Error("--marker: given " + std::to_string(mo.marker_guess.size()) + " times, but " +
                o.data + " has " + std::to_string(table.num_markers) + " marker(s)");
  const ArmCalibrationModel model(robot, chain_spec, mo);

  LinkCalibrationOptions lo;
  lo.loss = loss;
  lo.loss_scale = o.loss_scale_mm / kMmPerM;
  lo.rank_tolerance = o.rank_tolerance;
  lo.max_iterations = o.max_iterations;
  for (const std::string& m : o.masks) {
    const ParameterMask mask = parse_parameter_mask(m);
    lo.fixed.insert(lo.fixed.end(), mask.fixed.begin(), mask.fixed.end());
    lo.free.insert(lo.free.end(), mask.free.begin(), mask.free.end());
  }
  if (!o.free.empty()) {
    const ParameterMask mask = parse_parameter_mask(o.free);
    lo.free.insert(lo.free.end(), mask.fixed.begin(), mask.fixed.end());
  }

  std::vector<ArmMeasurement> calibration, holdout;
  split_holdout(table.rows, o.holdout, o.seed, calibration, holdout);
  const LinkCalibrationResult r = calibrate_links(model, calibration, holdout, lo);

  const std::string description = "calibrated by trajcal calibrate arm (chain " + chain_spec +
                                  ", model " + to_string(kind) + ") from " + o.data;
  const ExportedModel ex = export_calibrated_robot(r.model, r.x, o.out, description);
  const std::string report_path = (std::filesystem::path(o.out) / "report.json").string();

  nlohmann::json parameters = nlohmann::json::array(), removed = nlohmann::json::array();
  int n_identified = 0, n_removed = 0, n_fixed = 0;
  for (const ParameterEstimate& e : r.parameters) {
    const CalibrationParameter& p = e.parameter;
    nlohmann::json j = {
        {"name", p.name},
        {"group", group_name(p.group)},
        {"unit", p.unit == ParameterUnit::Length ? "m" : "rad"},
        {"status", to_string(e.status)},
        {"value", e.value},
        {"stddev", e.status == ParameterStatus::Identified ? nlohmann::json(e.stddev)
                                                           : nlohmann::json(nullptr)}};
    if (p.group == ParameterGroup::Joint) {
      j["nominal"] = p.nominal;
      j["calibrated"] = p.nominal + e.value;
    }
    if (!e.note.empty()) j["note"] = e.note;
    parameters.push_back(j);
    n_identified += e.status == ParameterStatus::Identified;
    n_removed += e.status == ParameterStatus::Removed;
    n_fixed += e.status == ParameterStatus::Fixed;
  }
  for (const RemovedParameter& p : r.removed) {
    nlohmann::json partners = nlohmann::json::array();
    for (int k : p.partners) partners.push_back(r.model.parameters()[k].name);
    removed.push_back({{"name", p.name}, {"reason", p.reason}, {"partners", partners}});
  }
  nlohmann::json markers = nlohmann::json::array();
  for (int k = 0; k < r.model.num_markers(); ++k)
    markers.push_back({r.x[6 + 3 * k], r.x[7 + 3 * k], r.x[8 + 3 * k]});
  const ObservabilityIndices& ix = r.indices;
  nlohmann::json report = {
      {"robot", robot.name},
      {"robot_source", robot.source},
      {"chain", chain_spec},
      {"base_frame", chain.base_frame()},
      {"tip_frame", chain.tip_frame()},
      {"model", to_string(kind)},
      {"hayati", mo.hayati},
      {"data", o.data},
      {"rows", table.rows.size()},
      {"calibration_rows", calibration.size()},
      {"holdout_rows", holdout.size()},
      {"holdout_fraction", o.holdout},
      {"seed", o.seed},
      {"markers", table.num_markers},
      {"loss", {{"type", to_string(loss)}, {"scale_m", lo.loss_scale}}},
      {"status", to_string(r.status)},
      {"solver_message", r.message},
      {"iterations", r.iterations},
      {"errors",
       {{"calibration",
         {{"before", stats_json(r.calibration_before)},
          {"after", stats_json(r.calibration_after)}}},
        {"holdout", r.holdout_after ? nlohmann::json{{"before", stats_json(*r.holdout_before)},
                                                     {"after", stats_json(*r.holdout_after)}}
                                    : nlohmann::json(nullptr)}}},
      {"sigma_m", r.sigma},
      {"downweighted_points", r.downweighted},
      {"identifiability",
       {{"identified", n_identified},
        {"removed", n_removed},
        {"fixed", n_fixed},
        {"rank_tolerance", lo.rank_tolerance},
        {"characteristic_length_m", r.model.characteristic_length()},
        {"condition_number", number_or_null(ix.condition_number)},
        {"O1", ix.o1},
        {"O2", ix.o2},
        {"O3", ix.o3},
        {"O4", ix.o4}}},
      {"parameters", parameters},
      {"removed", removed},
      {"base", pose_to_json(r.model.base_pose(r.x))},
      {"markers_m", markers},
      {"files",
       {{"robot", ex.robot_yaml},
        {"urdf", ex.urdf.empty() ? nlohmann::json(nullptr) : nlohmann::json(ex.urdf)},
        {"report", report_path}}},
      {"export",
       {{"dh_table", ex.dh_table},
        {"max_fk_difference_m", ex.max_fk_difference},
        {"warnings", ex.warnings}}}};
  write_file_atomically(report_path, report.dump(2) + "\n");
  for (const std::string& w : ex.warnings) warn(w);
  if (r.status != CalibrationStatus::Converged) warn("the solver did not converge: " + r.message);

  if (o.json) {
    std::cout << report.dump(2) << "\n";
    return 0;
  }
  std::printf("calibrate arm: %s, chain %s (%s -> %s), model %s%s, %d marker%s\n",
              robot.name.c_str(), chain_spec.c_str(), chain.base_frame().c_str(),
              chain.tip_frame().c_str(), to_string(kind), mo.hayati ? "" : " (no Hayati)",
              table.num_markers, table.num_markers == 1 ? "" : "s");
  std::printf("data: %s: %zu rows, %zu for calibration, %zu held out (seed %llu)\n", o.data.c_str(),
              table.rows.size(), calibration.size(), holdout.size(),
              static_cast<unsigned long long>(o.seed));
  std::printf("solver: %s after %d iterations; %s loss, scale %s mm; %d points downweighted\n",
              r.status == CalibrationStatus::Converged ? "converged" : "NOT converged",
              r.iterations, to_string(loss), format_number(o.loss_scale_mm, 3).c_str(),
              r.downweighted);
  std::printf("\nposition error [mm]        RMSE       mean        max   points\n");
  auto row = [](const char* label, const PositionErrorStats& s) {
    std::printf("  %-22s %9s  %9s  %9s   %6d\n", label, format_number(s.rmse * kMmPerM, 4).c_str(),
                format_number(s.mean * kMmPerM, 4).c_str(),
                format_number(s.max * kMmPerM, 4).c_str(), s.points);
  };
  row("calibration, before", r.calibration_before);
  row("calibration, after", r.calibration_after);
  if (r.holdout_after) {
    row("held out, before", *r.holdout_before);
    row("held out, after", *r.holdout_after);
  }
  std::printf("  (before: nominal joints with the base and markers fitted; residual sigma %s mm)\n",
              format_number(r.sigma * kMmPerM, 4).c_str());
  std::printf("\nidentified parameters (%d): corrections of joints and base, marker positions\n",
              n_identified);
  std::printf("  %-22s %12s %12s %12s  unit\n", "name", "nominal", "value", "std dev");
  for (const ParameterEstimate& e : r.parameters) {
    if (e.status != ParameterStatus::Identified) continue;
    const CalibrationParameter& p = e.parameter;
    const std::string nominal =
        p.group == ParameterGroup::Joint ? format_number(display(p, p.nominal), 4) : "";
    std::printf("  %-22s %12s %12s %12s  %s\n", p.name.c_str(), nominal.c_str(),
                format_number(display(p, e.value), 5).c_str(),
                format_number(display(p, e.stddev), 5).c_str(), display_unit(p));
  }
  if (n_removed > 0) {
    std::printf("\nremoved (%d, held at nominal):\n", n_removed);
    for (const RemovedParameter& p : r.removed) std::printf("  %s\n", p.reason.c_str());
  }
  if (n_fixed > 0) {
    std::printf("\nfixed by the mask (%d):", n_fixed);
    for (const ParameterEstimate& e : r.parameters)
      if (e.status == ParameterStatus::Fixed) std::printf(" %s", e.parameter.name.c_str());
    std::printf("\n");
  }
  const Eigen::Isometry3d base = r.model.base_pose(r.x);
  const Eigen::Matrix3d& R = base.linear();  // URDF rpy: R = Rz(yaw) Ry(pitch) Rx(roll)
  const Eigen::Vector3d ypr(std::atan2(R(1, 0), R(0, 0)) * kDegPerRad,
                            std::atan2(-R(2, 0), std::hypot(R(0, 0), R(1, 0))) * kDegPerRad,
                            std::atan2(R(2, 1), R(2, 2)) * kDegPerRad);
  std::printf("\nbase pose (tracker frame -> %s): xyz [m] %s %s %s, rpy [deg] %s %s %s\n",
              chain.base_frame().c_str(), format_number(base.translation().x(), 6).c_str(),
              format_number(base.translation().y(), 6).c_str(),
              format_number(base.translation().z(), 6).c_str(), format_number(ypr[2], 4).c_str(),
              format_number(ypr[1], 4).c_str(), format_number(ypr[0], 4).c_str());
  std::printf(
      "identifiability: condition number %s, O1 %.4g, O2 %.4g, O3 %.4g, O4 %.4g (angle columns x "
      "%s m)\n",
      std::isfinite(ix.condition_number) ? format_number(ix.condition_number, 2).c_str() : "inf",
      ix.o1, ix.o2, ix.o3, ix.o4, format_number(r.model.characteristic_length(), 3).c_str());
  std::printf("\nwrote %s%s%s, %s\n", ex.robot_yaml.c_str(), ex.dh_table ? " (DH table)" : "",
              ex.urdf.empty() ? "" : (", " + ex.urdf).c_str(), report_path.c_str());
  return 0;
}

}  // namespace

std::pair<CLI::App*, Runner> add_calibrate_arm(CLI::App& calibrate) {
  auto o = std::make_shared<CalibrateArmOptions>();
  CLI::App* cmd = calibrate.add_subcommand(
      "arm", "link calibration of a serial chain from tracker measurements of 1-3 markers");
  add_common(*cmd, *o);
  cmd->add_option("--chain,-c", o->chain,
                  "chain NAME or BASE:TIP (default: the robot's only chain)");
  cmd->add_option("--data", o->data,
                  "measurement CSV: joint columns and m<k>_x/y/z marker columns "
                  "(examples/calibration/README.md)")
      ->required();
  cmd->add_option("--model", o->model,
                  "dh | mdh | urdf (default: dh for DH-table robots, urdf otherwise)");
  cmd->add_option("--holdout", o->holdout, "fraction of the rows held out for validation")
      ->capture_default_str();
  cmd->add_option("--seed", o->seed, "seed of the hold-out split")->capture_default_str();
  cmd->add_option("--markers", o->markers, "number of markers (default: from the file's columns)");
  cmd->add_option("--marker", o->marker_guess,
                  "initial marker position \"x y z\" in m in the tip frame (once per marker; "
                  "default 0 0 0)");
  cmd->add_option("--loss", o->loss, "robust loss: huber | cauchy | none")->capture_default_str();
  cmd->add_option("--loss-scale", o->loss_scale_mm, "robust loss scale in mm (3-D marker error)")
      ->capture_default_str();
  cmd->add_option("--mask", o->masks,
                  "parameters held fixed: comma-separated patterns (joint1.*,base.z) or a YAML "
                  "file with lists fixed / free (repeatable)");
  cmd->add_option("--free", o->free, "only estimate these patterns (comma-separated)");
  cmd->add_option("--joint-unit", o->joint_unit, "rad | deg, when the file does not declare it");
  cmd->add_option("--length-unit", o->length_unit, "m | mm, when the file does not declare it");
  cmd->add_option("--rank-tol", o->rank_tolerance,
                  "relative singular-value threshold of the identifiability test")
      ->capture_default_str();
  cmd->add_flag("--no-hayati", o->no_hayati,
                "plain d corrections also on nearly parallel axes (dh/mdh models)");
  cmd->add_option("--max-iterations", o->max_iterations, "solver iterations")
      ->capture_default_str();
  cmd->add_option("--out,-o", o->out, "output directory (robot.yaml, robot.urdf, report.json)")
      ->required();
  return {cmd, [o] { return run(*o); }};
}

}  // namespace trajcal::cli
