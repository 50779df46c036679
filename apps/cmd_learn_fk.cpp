// trajcal learn-fk: a one-hidden-layer network learning a chain's forward kinematics
// (calibration/learned_fk.hpp), optionally as a residual on top of the analytic FK (hybrid)
// with a perturbed or calibrated robot standing in for measurements. Writes DIR/network.json
// and DIR/report.json (each through a temp file and a rename).
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <optional>

#include "apps/cli_common.hpp"
#include "apps/commands.hpp"
#include "calibration/learned_fk.hpp"
#include "problems/error.hpp"

namespace fs = std::filesystem;

namespace trajcal::cli {
namespace {

struct LearnFkOptions : CommonOptions {
  std::string chain;
  std::string joints = "auto";
  int samples = 0;
  std::string hidden = "auto";
  int epochs = 1000;
  double goal_mse = 1e-6;
  int restarts = 1;
  double range = 1.0;
  bool orientation = false;
  std::uint64_t seed = 1;
  std::string hybrid_truth;
  std::string out;
};

int parse_int(const std::string& text, const std::string& what) {
  size_t used = 0;
  int v = 0;
  try {
    v = std::stoi(text, &used);
  } catch (const std::exception&) {
    used = 0;
  }
  if (used == 0 || used != text.size()) throw Error(what + ": '" + text + "' is not an integer");
  return v;
}

int parse_hidden(const std::string& text) {
  if (text == "auto") return 0;
  const int h = parse_int(text, "--hidden");
  if (h < 1 || h > MlpFk::kMaxHidden)
    throw Error("--hidden: expected 'auto' or a hidden size 1.." +
                std::to_string(MlpFk::kMaxHidden) + ", got '" + text + "'");
  return h;
}

int parse_joints(const std::string& text, int dof) {
  if (text == "auto") return -1;
  if (text == "all") return 0;
  const int n = parse_int(text, "--joints");
  if (n < 1 || n > dof)
    throw Error("--joints: expected auto, all or 1.." + std::to_string(dof) + " (the chain's " +
                "joints), got '" + text + "'");
  return n;
}

void write_atomic(const fs::path& target, const std::string& content) {
  const fs::path temp = target.parent_path() /
                        ("." + target.filename().string() + ".tmp-" + std::to_string(::getpid()));
  {
    std::ofstream f(temp, std::ios::binary | std::ios::trunc);
    f << content;
    f.flush();
    if (!f) {
      std::error_code ec;
      fs::remove(temp, ec);
      throw Error("cannot write " + temp.string());
    }
  }
  std::error_code ec;
  fs::rename(temp, target, ec);
  if (ec) {
    fs::remove(temp, ec);
    throw Error("cannot rename " + temp.string() + " to " + target.string());
  }
}

// Nanoseconds per call of f(column), best of 5 rounds over the configurations.
template <class F>
double time_per_call(const Eigen::MatrixXd& Q, F&& f) {
  using Clock = std::chrono::steady_clock;
  double best = 1e300;
  for (int round = 0; round < 5; ++round) {
    const int reps = 20;
    const Clock::time_point t0 = Clock::now();
    for (int r = 0; r < reps; ++r)
      for (Eigen::Index c = 0; c < Q.cols(); ++c) f(c);
    const double ns = std::chrono::duration<double, std::nano>(Clock::now() - t0).count();
    best = std::min(best, ns / (reps * static_cast<double>(Q.cols())));
  }
  return best;
}

nlohmann::json search_json(const LearnedFkSearch& s) {
  nlohmann::json candidates = nlohmann::json::array();
  for (const HiddenCandidate& c : s.search.candidates)
    candidates.push_back({{"hidden", c.hidden},
                          {"weights", c.weights},
                          {"train_mse", number_or_null(c.train.train_mse)},
                          {"validation_mse", number_or_null(c.validation_mse)},
                          {"epochs", c.train.epochs},
                          {"status", to_string(c.train.status)},
                          {"message", c.train.message},
                          {"seconds", c.train.seconds}});
  const HiddenCandidate& best = s.search.candidates[s.search.best_index];
  return {{"hidden", best.hidden},
          {"weights", best.weights},
          {"train_mse", number_or_null(best.train.train_mse)},
          {"validation_mse", number_or_null(best.validation_mse)},
          {"candidates", candidates},
          {"accuracy", to_json(s.accuracy)},
          {"seconds", s.seconds}};
}

std::string accuracy_text(const FkAccuracy& a) {
  char line[256];
  std::snprintf(line, sizeof line, "mean %.3f mm, max %.3f mm, RMSE %.3f mm", a.mean_mm, a.max_mm,
                a.rmse_mm);
  std::string s = line;
  if (a.orientation) {
    std::snprintf(line, sizeof line, "; orientation mean %.4f deg, max %.4f deg", a.mean_deg,
                  a.max_deg);
    s += line;
  }
  return s;
}

void print_candidates(const char* title, const LearnedFkSearch& s) {
  std::printf("%s\n  %6s %7s %12s %12s %7s  %s\n", title, "hidden", "weights", "train MSE",
              "val MSE", "epochs", "status");
  for (size_t i = 0; i < s.search.candidates.size(); ++i) {
    const HiddenCandidate& c = s.search.candidates[i];
    std::printf("  %6d %7d %12.4e %12.4e %7d  %s%s\n", c.hidden, c.weights, c.train.train_mse,
                c.validation_mse, c.train.epochs, to_string(c.train.status),
                static_cast<int>(i) == s.search.best_index ? "  <- chosen" : "");
  }
}

}  // namespace

Runner register_learn_fk(CLI::App& app) {
  auto o = std::make_shared<LearnFkOptions>();
  CLI::App* cmd = app.add_subcommand(
      "learn-fk",
      "learn a chain's forward kinematics with a one-hidden-layer tanh network (Levenberg-"
      "Marquardt), optionally as a residual on the analytic FK; writes DIR/network.json and "
      "DIR/report.json");
  add_common(*cmd, *o);
  cmd->add_option("--chain,-c", o->chain, "chain NAME or BASE:TIP (default: the first chain)");
  cmd->add_option("--joints", o->joints,
                  "network inputs: auto (the joints that move the outputs: a spherical wrist "
                  "does not move its centre), all, or N (the first N joints; the rest at 0)")
      ->capture_default_str();
  cmd->add_option("--samples", o->samples,
                  "training samples (default: 10 per weight of the largest network); "
                  "validation and test sets are drawn separately")
      ->check(CLI::NonNegativeNumber);
  cmd->add_option("--hidden", o->hidden,
                  "hidden size, or auto: search floor(sqrt(in+out))+1 .. +10 by validation MSE")
      ->capture_default_str();
  cmd->add_option("--epochs", o->epochs, "maximum Levenberg-Marquardt epochs (accepted steps)")
      ->capture_default_str()
      ->check(CLI::PositiveNumber);
  cmd->add_option("--goal-mse", o->goal_mse, "stop at this training MSE (normalised outputs)")
      ->capture_default_str()
      ->check(CLI::NonNegativeNumber);
  cmd->add_option("--restarts", o->restarts, "initialisations per hidden size (best kept)")
      ->capture_default_str()
      ->check(CLI::PositiveNumber);
  cmd->add_option("--range", o->range,
                  "fraction of each joint interval that is sampled, about its middle")
      ->capture_default_str()
      ->check(CLI::Range(1e-6, 1.0));
  cmd->add_flag("--orientation", o->orientation,
                "learn the orientation too (first two columns of the rotation matrix)");
  cmd->add_option("--seed", o->seed, "seed of the samples and the initialisation")
      ->capture_default_str();
  cmd->add_option("--hybrid-truth", o->hybrid_truth,
                  "robot (name or file) whose FK stands in for measurements: train a pure and a "
                  "hybrid network (analytic FK of --robot + learned residual) on it and write "
                  "the hybrid");
  cmd->add_option("--out,-o", o->out, "output directory")->required();
  return [o] {
    const int hidden = parse_hidden(o->hidden);
    Robot robot = load_robot(o->robot);
    if (o->chain.empty() && robot.chains.empty())
      throw Error("robot '" + robot.name + "' has no chains; give --chain BASE:TIP");
    const std::string spec = o->chain.empty() ? robot.chains.front().name : o->chain;
    const Chain chain = robot.resolve_chain(spec);

    LearnedFkOptions lo;
    lo.samples = o->samples;
    lo.hidden = hidden;
    lo.joints = parse_joints(o->joints, chain.dof());
    lo.orientation = o->orientation;
    lo.range_fraction = o->range;
    lo.seed = o->seed;
    lo.train.max_epochs = o->epochs;
    lo.train.goal_mse = o->goal_mse;
    lo.train.restarts = o->restarts;

    std::optional<Robot> truth_robot;
    std::optional<Chain> truth;
    if (!o->hybrid_truth.empty()) {
      truth_robot = load_robot(o->hybrid_truth);
      try {
        truth = truth_robot->find_chain(spec)
                    ? truth_robot->resolve_chain(spec)
                    : truth_robot->resolve_chain(chain.base_frame() + ":" + chain.tip_frame());
      } catch (const Error& e) {
        throw Error("--hybrid-truth " + o->hybrid_truth + ": " + e.what());
      }
      if (truth->joint_names() != chain.joint_names())
        throw Error("--hybrid-truth " + o->hybrid_truth + ": chain " + truth->base_frame() +
                    " -> " + truth->tip_frame() + " does not have the joints of " + robot.name +
                    "'s chain " + spec);
    }
    try {
      check_learned_fk_options(chain, lo);
    } catch (const Error& e) {
      throw Error(
          std::string("learn-fk: ") + e.what() +
          (std::string(e.what()).find("samples") != std::string::npos ? " (--samples)" : ""));
    }
    const fs::path out_dir(o->out);
    {
      std::error_code ec;
      fs::create_directories(out_dir, ec);
      if (!fs::is_directory(out_dir)) throw Error("--out " + o->out + ": not a directory");
    }

    lo.progress = [](const std::string& stage, const HiddenCandidate& c) {
      std::fprintf(stderr,
                   "learn-fk: %s hidden %3d (%4d weights): train MSE %.3e, validation MSE "
                   "%.3e, %d epochs (%s), %.2f s\n",
                   stage.c_str(), c.hidden, c.weights, c.train.train_mse, c.validation_mse,
                   c.train.epochs, to_string(c.train.status), c.train.seconds);
    };
    const LearnedFkResult r = learn_fk(chain, lo, truth ? &*truth : nullptr);
    if (!r.skipped_hidden.empty())
      warn("hidden sizes " + std::to_string(r.skipped_hidden.front()) + ".." +
           std::to_string(r.skipped_hidden.back()) +
           " skipped: " + std::to_string(r.train_samples) + " samples are fewer than 5 per weight");
    LearnedFk model = r.model;
    model.robot = robot.name;

    // Evaluation time beside the analytic FK on the same configurations.
    const Eigen::MatrixXd Q = sample_configurations(chain, 1024, o->seed + 99, o->range);
    LearnedFkData data(model);
    Eigen::VectorXd y(model.output_size());
    double sink = 0.0;
    const double learned_ns = time_per_call(Q, [&](Eigen::Index c) {
      model.evaluate(Q.col(c), y, data);
      sink += y[0];
    });
    const double analytic_ns = time_per_call(
        Q, [&](Eigen::Index c) { sink += chain.tip_pose(Q.col(c)).translation().x(); });
    if (!std::isfinite(sink)) warn("non-finite outputs while timing");

    nlohmann::json input_names = nlohmann::json::array(), fixed = nlohmann::json::object();
    std::vector<bool> is_input(chain.dof(), false);
    for (int j : r.input_joints) {
      input_names.push_back(chain.joint_names()[j]);
      is_input[j] = true;
    }
    for (int j = 0; j < chain.dof(); ++j)
      if (!is_input[j]) fixed[chain.joint_names()[j]] = model.q_fixed[j];
    const auto range =
        hidden_size_range(static_cast<int>(r.input_joints.size()), fk_output_size(o->orientation));
    const fs::path network_path = out_dir / "network.json", report_path = out_dir / "report.json";
    nlohmann::json report = {
        {"robot", robot.name},
        {"source", robot.source},
        {"chain", {{"spec", spec}, {"base", chain.base_frame()}, {"tip", chain.tip_frame()}}},
        {"joint_names", chain.joint_names()},
        {"inputs", input_names},
        {"fixed_joints", fixed},
        {"outputs", fk_output_names(o->orientation)},
        {"samples",
         {{"train", r.train_samples},
          {"validation", r.validation_samples},
          {"test", r.test_samples},
          {"range_fraction", o->range},
          {"distribution", "uniform within the joint limits"}}},
        {"training",
         {{"method", "Levenberg-Marquardt (Ceres), one residual block per sample"},
          {"max_epochs", o->epochs},
          {"goal_mse", o->goal_mse},
          {"restarts", o->restarts},
          {"seed", o->seed},
          {"initialisation", "Nguyen-Widrow"}}},
        {"hidden_range", hidden > 0 ? std::vector<int>{hidden, hidden}
                                    : std::vector<int>{range.first, range.second}},
        {"skipped_hidden", r.skipped_hidden},
        {"pure", search_json(r.pure)},
        {"model", r.has_hybrid ? "hybrid" : "pure"},
        {"timing",
         {{"learned_fk_ns", learned_ns},
          {"analytic_fk_ns", analytic_ns},
          {"ratio", learned_ns / analytic_ns},
          {"what",
           "per call, best of 5 rounds over 1024 configurations; analytic = "
           "Chain::tip_pose"}}},
        {"files", {{"network", network_path.string()}, {"report", report_path.string()}}},
        {"seconds", r.seconds}};
    report["pure"]["reference"] =
        r.has_hybrid ? "truth (" + o->hybrid_truth + ")" : "analytic FK of " + robot.name;
    if (r.has_hybrid) {
      report["hybrid"] = search_json(r.hybrid);
      report["hybrid"]["reference"] = "truth (" + o->hybrid_truth + ")";
      report["hybrid"]["truth_robot"] = truth_robot->name;
      report["hybrid"]["truth_source"] = truth_robot->source;
      report["analytic_vs_truth"] = to_json(r.analytic_vs_truth);
    }
    write_atomic(network_path, to_json(model).dump(1) + "\n");
    write_atomic(report_path, report.dump(2) + "\n");

    if (o->json) {
      std::cout << report.dump(2) << "\n";
      return 0;
    }
    std::printf("robot %s, chain %s -> %s; inputs:", robot.name.c_str(), chain.base_frame().c_str(),
                chain.tip_frame().c_str());
    for (int j : r.input_joints) std::printf(" %s", chain.joint_names()[j].c_str());
    std::printf("; samples %d train / %d validation / %d test\n\n", r.train_samples,
                r.validation_samples, r.test_samples);
    const std::string pure_ref = r.has_hybrid ? "truth" : "analytic FK";
    print_candidates("pure network (hidden-size search)", r.pure);
    std::printf("  held-out vs %s: %s\n", pure_ref.c_str(), accuracy_text(r.pure.accuracy).c_str());
    if (r.has_hybrid) {
      std::printf("\n");
      print_candidates("hybrid: analytic FK + learned residual", r.hybrid);
      std::printf("  held-out vs truth: %s\n", accuracy_text(r.hybrid.accuracy).c_str());
      std::printf("  analytic FK alone vs truth: %s\n", accuracy_text(r.analytic_vs_truth).c_str());
    }
    std::printf("\nevaluation: learned %.1f ns, analytic Chain::tip_pose %.1f ns (ratio %.2f)\n",
                learned_ns, analytic_ns, learned_ns / analytic_ns);
    std::printf("wrote %s and %s\n", network_path.string().c_str(), report_path.string().c_str());
    return 0;
  };
}

}  // namespace trajcal::cli
