// The whole fit of a track: windows planned, fitted batch by batch with the rollout objective
// (rollout_objective.cpp), kept or fallen back from, stitched and cleaned; fit_joints3d on top.
#include "grammar/fit.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <memory>
#include <string>

#include <ceres/ceres.h>
#include <omp.h>

#include "grammar/errors.h"
#include "grammar/init2d.h"
#include "grammar/state.h"
#include "fit_windows.h"

namespace grammar {

using fit_internal::Clock;
using fit_internal::seconds_since;

std::vector<int> window_starts(int frames, int window, int overlap) {
  if (window < 2 || overlap < 0 || overlap >= window)
    throw InvalidArgument("windows need at least 2 frames and an overlap smaller than the window");
  std::vector<int> starts;
  if (frames <= window) return {0};
  for (int s = 0; s + window < frames; s += window - overlap) starts.push_back(s);
  starts.push_back(frames - window);
  return starts;
}

namespace {

// Cross-fades window motions into one track: weights ramp linearly over each overlap; root
// translation and contacts are blended linearly, rotations as sign-aligned quaternions; joints
// are FK on the given offsets.
void stitch(const std::vector<int>& starts, const std::vector<MotionClip>& clips, const std::vector<RowMatrix>& contacts,
            int frames, const Offsets& offsets, MotionClip* out, RowMatrix* out_contacts) {
  const int W = clips[0].num_frames();
  out->fps = 30.0;
  out->offsets = offsets;
  out->trans = RowMatrix::Zero(frames, 3);
  out->rotations.resize(frames, 3 * kNumJoints);
  out->joints.resize(frames, 3 * kNumJoints);
  *out_contacts = RowMatrix::Zero(frames, kNumContactJoints);
  RowMatrix quats = RowMatrix::Zero(frames, 4 * kNumJoints);
  Eigen::VectorXd total = Eigen::VectorXd::Zero(frames);
  const int K = static_cast<int>(starts.size());
  for (int k = 0; k < K; ++k) {
    const int s = starts[k];
    const int left = k > 0 ? starts[k - 1] + W - s : 0;        // frames shared with the window before
    const int right = k + 1 < K ? s + W - starts[k + 1] : 0;   // and with the one after
    for (int i = 0; i < W; ++i) {
      double wgt = 1.0;
      if (left > 0 && i < left) wgt = std::min(wgt, (i + 0.5) / left);
      if (right > 0 && i >= W - right) wgt = std::min(wgt, (W - i - 0.5) / right);
      const int f = s + i;
      total(f) += wgt;
      out->trans.row(f) += wgt * clips[k].trans.row(i);
      out_contacts->row(f) += wgt * contacts[k].row(i);
      for (int j = 0; j < kNumJoints; ++j) {
        Vec4 q = axis_angle_to_quaternion(clips[k].rotations.block<1, 3>(i, 3 * j).transpose());
        const Vec4 acc = quats.block<1, 4>(f, 4 * j).transpose();
        if (acc.dot(q) < 0) q = -q;
        quats.block<1, 4>(f, 4 * j) += wgt * q.transpose();
      }
    }
  }
  for (int f = 0; f < frames; ++f) {
    out->trans.row(f) /= total(f);
    out_contacts->row(f) /= total(f);
    for (int j = 0; j < kNumJoints; ++j)
      out->rotations.block<1, 3>(f, 3 * j) =
          quaternion_to_axis_angle(quats.block<1, 4>(f, 4 * j).transpose().normalized()).transpose();
  }
  update_joints(*out);
}

}  // namespace

namespace {

// Contact labels of a motion without the model: motion.h's height and speed thresholds, on the
// motion smoothed over a few frames first (a noisy track's speeds are mostly noise).
RowMatrix heuristic_contacts(const MotionClip& clip) { return contact_labels(smooth_motion(clip, 3.0)); }

// Mean distance of joints (T x 66) to the observed ones (NaN where missing).
double observed_distance(const RowMatrix& joints, const RowMatrix& observed) {
  double sum = 0;
  int n = 0;
  for (Eigen::Index t = 0; t < joints.rows(); ++t)
    for (int j = 0; j < kNumJoints; ++j)
      if (!std::isnan(observed(t, 3 * j))) {
        sum += (joints.block<1, 3>(t, 3 * j) - observed.block<1, 3>(t, 3 * j)).norm();
        ++n;
      }
  return n ? sum / n : 0.0;
}

}  // namespace

void FitOptions::validate() const {
  constexpr double kMaxFrames = 1e6, kMaxIterations = 1e6;
  const char* what = "fit options";
  check_range(what, "window", window, 2, kMaxFrames);
  check_range(what, "overlap", overlap, 0, window - 1);
  check_range(what, "warmup_frames", warmup_frames, 0, kMaxFrames);
  check_range(what, "warmup_iterations", warmup_iterations, 0, kMaxIterations);
  check_range(what, "iterations", iterations, 0, kMaxIterations);
  check_range(what, "lbfgs_rank", lbfgs_rank, 1, 1000);
  check_range(what, "batch_windows", batch_windows, 1, 1e4);
  check_range(what, "start_smoothing", start_smoothing, 0, 1e3);
  check_range(what, "fallback_ratio", fallback_ratio, 0, 1e12);  // 0: every window falls back
  for (const auto& [name, field] : kFitWeightFields)
    check_range(what, ("weights." + std::string(name)).c_str(), weights.*field, 0, 1e12);
}

std::string describe(const WindowReport& window) {
  switch (window.outcome) {
    case WindowOutcome::kKept: return "kept";
    case WindowOutcome::kRanAway: {
      if (!std::isfinite(window.error_ratio)) return "ran away from the observations";
      char text[96];
      std::snprintf(text, sizeof text, "ran away: data error %.3g times the initialiser's", window.error_ratio);
      return text;
    }
    case WindowOutcome::kNonFinite: return "non-finite rollout";
    case WindowOutcome::kCancelled: return "cancelled";
    case WindowOutcome::kNotFitted: return "not fitted";
  }
  return "unknown";
}

namespace fit_internal {

void scale_motion(MotionClip* clip, double s) {
  if (s == 1.0) return;
  clip->trans *= s;
  clip->offsets *= s;
  clip->joints *= s;
}

MotionClip moved(const MotionClip& clip, const Eigen::Isometry3d& A) {
  MotionClip c = clip;
  for (int t = 0; t < c.num_frames(); ++t) {
    c.trans.row(t) = (A * Vec3(clip.trans.row(t).transpose())).transpose();
    c.rotations.block<1, 3>(t, 0) =
        log_so3(A.linear() * exp_so3(clip.rotations.block<1, 3>(t, 0).transpose())).transpose();
    for (int j = 0; j < kNumJoints; ++j)
      c.joints.block<1, 3>(t, 3 * j) = (A * Vec3(clip.joints.block<1, 3>(t, 3 * j).transpose())).transpose();
  }
  return c;
}

double pixel_distance(const RowMatrix& joints, const WindowData& data, const Camera& camera, int first) {
  double sum = 0, total = 0;
  for (Eigen::Index t = 0; t < joints.rows(); ++t)
    for (int j = 0; j < kNumJoints; ++j) {
      const double w = data.weights(first + t, j);
      if (!(w > 0)) continue;
      const Eigen::Vector2d uv = camera.project(joints.block<1, 3>(t, 3 * j).transpose());
      sum += w * (uv - data.points.block<1, 2>(first + t, 2 * j).transpose()).norm();
      total += w;
    }
  return total > 0 ? sum / total : 0.0;
}

namespace {

// Ceres's view of the objective over the first `frames` frames.
struct RolloutFunction : ceres::FirstOrderFunction {
  RolloutObjective* objective = nullptr;
  int frames = 0;
  bool Evaluate(const double* p, double* cost, double* gradient) const override {
    *cost = objective->evaluate(p, gradient, frames);
    return std::isfinite(*cost);
  }
  int NumParameters() const override { return objective->num_parameters(); }
};

// Passes each L-BFGS iteration on to the fit's callback, and stops the solver when it says so.
struct Progress : ceres::IterationCallback {
  const FitCallback* callback = nullptr;
  FitReport report;
  bool cancelled = false;
  ceres::CallbackReturnType operator()(const ceres::IterationSummary& s) override {
    report.iteration = s.iteration;
    report.cost = s.cost;
    if (*callback && !(*callback)(report)) {
      cancelled = true;
      return ceres::SOLVER_ABORT;
    }
    return ceres::SOLVER_CONTINUE;
  }
};

// A batch of windows [first, last) of the track: what they are fitted to, and where they start.
struct Batch {
  int index = 0, first = 0, last = 0;
  std::vector<RowMatrix> joints, points, weights;  // points and weights: 2D data only
  LiftedOffsets lifted;                            // 2D data with a lifted track only
  std::vector<MotionClip> starts;                  // the smoothed initialiser's motion, per window
  int size() const { return last - first; }
};

// The batches of windows solved together, batch_windows at most in each.
std::vector<Batch> plan_batches(int windows, int batch_windows) {
  std::vector<Batch> batches;
  for (int first = 0; first < windows; first += batch_windows) {
    Batch b;
    b.index = static_cast<int>(batches.size());
    b.first = first;
    b.last = std::min(windows, first + batch_windows);
    batches.push_back(b);
  }
  return batches;
}

// start_motion: the initialiser's motion smoothed by FitOptions::start_smoothing, the whole track
// (smoothed once, not per batch: a long track has hundreds of batches).
void fill_batch(const WindowData& data, const MotionClip& start_motion, const std::vector<int>& starts, int W,
                Batch* batch) {
  const bool keypoints = data.points.size() > 0;
  for (int k = batch->first; k < batch->last; ++k) {
    batch->joints.push_back(data.joints.middleRows(starts[k], W));
    batch->starts.push_back(slice(start_motion, starts[k], starts[k] + W));
    if (keypoints) {
      batch->points.push_back(data.points.middleRows(starts[k], W));
      batch->weights.push_back(data.weights.middleRows(starts[k], W));
    }
    if (!data.lifted.offsets.empty()) {
      batch->lifted.offsets.push_back(data.lifted.offsets[0].middleRows(starts[k], W));
      batch->lifted.per_metre.push_back(data.lifted.per_metre[0].segment(starts[k], W));
    }
  }
  batch->lifted.weight = data.lifted.weight;
  batch->lifted.sigma = data.lifted.sigma;
}

// The horizons (frames, iterations) of the stages: warmup_frames, twice that, ... while shorter
// than the window W; then all W frames.
std::vector<std::pair<int, int>> plan_stages(const FitOptions& options, int W) {
  std::vector<std::pair<int, int>> stages;
  for (int h = std::max(2, options.warmup_frames); options.warmup_frames > 0 && h < W; h *= 2)
    stages.push_back({h, options.warmup_iterations});
  stages.push_back({W, options.iterations});
  return stages;
}

// Solves a batch stage by stage from *params. Returns what the batch's windows share of the
// solver's summaries (their costs are filled in by the caller); *cancelled says whether the
// callback stopped it. *solver_seconds grows by the solver's own time (evaluations not counted).
FitSummary solve_batch(RolloutObjective* objective, const Batch& batch, int batches, const FitOptions& options,
                       const FitCallback& callback, Eigen::VectorXd* params, double* solver_seconds, bool* cancelled) {
  FitSummary summary;
  const auto stages = plan_stages(options, objective->frames());
  for (size_t stage_index = 0; stage_index < stages.size(); ++stage_index) {
    const auto [frames, iterations] = stages[stage_index];
    if (iterations == 0) continue;
    // The frames this stage adds start from latents re-encoded at the rollout as it now is.
    if (stage_index > 0) objective->reencode(params->data(), batch.starts, stages[stage_index - 1].first, frames);
    auto* function = new RolloutFunction;  // the problem owns it
    function->objective = objective;
    function->frames = frames;
    ceres::GradientProblem problem(function);
    ceres::GradientProblemSolver::Options so;
    so.line_search_direction_type = ceres::LBFGS;
    so.max_lbfgs_rank = options.lbfgs_rank;
    so.max_num_iterations = iterations;
    so.logging_type = ceres::SILENT;
    Progress progress;
    progress.callback = &callback;
    progress.report = {batch.index, batches, stage_index + 1 < stages.size() ? 1 : 2, 0, iterations, 0.0,
                       static_cast<int>(stage_index), static_cast<int>(stages.size())};
    so.callbacks.push_back(&progress);
    ceres::GradientProblemSolver::Summary solved;
    const FitTimings before = objective->timings();
    const auto solve_start = Clock::now();
    ceres::Solve(so, problem, params->data(), &solved);
    const FitTimings& after = objective->timings();
    *solver_seconds += seconds_since(solve_start) - (after.forward - before.forward) - (after.backward - before.backward);
    ++summary.stages;
    summary.iterations += std::max(0, static_cast<int>(solved.iterations.size()) - 1);  // 0 is the start
    summary.termination = std::string(ceres::TerminationTypeToString(solved.termination_type)) + ": " + solved.message;
    if ((*cancelled = progress.cancelled)) break;
  }
  return summary;
}

// Whether each window of the batch keeps its fitted rollout. A rollout that ran away (it happens
// on a few percent of 3D clips, mostly on rigs unlike the training data, and more often on 2D
// ones) is worse than what it started from: such a window keeps the initialiser's. 2D windows
// compare pixels, each motion seen by its own camera.
std::vector<WindowReport> judge_windows(const Batch& batch, const std::vector<MotionClip>& clips,
                                        const std::vector<RowMatrix>& contacts, const MotionClip& init,
                                        const WindowData& data, const Camera& fitted_camera,
                                        const std::vector<int>& starts, int W, double fallback_ratio) {
  const bool keypoints = data.points.size() > 0;
  std::vector<WindowReport> reports(batch.size());
  for (int i = 0; i < batch.size(); ++i) {
    const int k = batch.first + i;
    const MotionClip window_init = slice(init, starts[k], starts[k] + W);
    double fitted, initial;
    if (keypoints) {
      fitted = pixel_distance(clips[i].joints, data, fitted_camera, starts[k]);
      initial = pixel_distance(window_init.joints, data, data.camera, starts[k]);
    } else {
      fitted = observed_distance(clips[i].joints, batch.joints[i]);
      initial = observed_distance(window_init.joints, batch.joints[i]);
    }
    WindowReport& report = reports[i];
    report.error_ratio = fitted / initial;
    if (!std::isfinite(fitted) || !clips[i].joints.allFinite() || !contacts[i].allFinite())
      report.outcome = WindowOutcome::kNonFinite;
    else if (!(fitted <= fallback_ratio * initial))
      report.outcome = WindowOutcome::kRanAway;
  }
  return reports;
}

// The fitted camera stands if most windows stand: the initialiser's motion then moves with it
// (it stays where its camera saw it) and data's camera becomes the fitted one. Otherwise the
// camera stays and the windows that stand must move to it: returns that motion (else identity).
Eigen::Isometry3d accept_camera(const Camera& fitted, const std::vector<WindowReport>& reports, WindowData* data,
                                MotionClip* init) {
  const auto kept = std::count_if(reports.begin(), reports.end(), [](const WindowReport& r) { return r.kept(); });
  Eigen::Isometry3d before = Eigen::Isometry3d::Identity(), after = Eigen::Isometry3d::Identity();
  before.linear() = data->camera.R, before.translation() = data->camera.t;
  after.linear() = fitted.R, after.translation() = fitted.t;
  if (2 * kept >= static_cast<long>(reports.size())) {
    *init = moved(*init, after.inverse() * before);
    data->camera = fitted;
    return Eigen::Isometry3d::Identity();
  }
  return before.inverse() * after;
}

// Records each window's report in result; a window that did not stand gets the initialiser's
// motion (and contacts from it) in place of its rollout, one that stands is moved by to_kept.
void settle_windows(const Batch& batch, const std::vector<WindowReport>& reports, const MotionClip& init,
                    const std::vector<int>& starts, int W, const Eigen::Isometry3d& to_kept,
                    std::vector<MotionClip>* clips, std::vector<RowMatrix>* contacts, FitResult* result) {
  for (int i = 0; i < batch.size(); ++i) {
    const int k = batch.first + i;
    result->window_reports.push_back(reports[i]);
    if (!reports[i].kept()) {
      (*clips)[i] = slice(init, starts[k], starts[k] + W);
      (*contacts)[i] = heuristic_contacts((*clips)[i]);
      ++result->fallbacks;
    } else if (!to_kept.isApprox(Eigen::Isometry3d::Identity())) {
      (*clips)[i] = moved((*clips)[i], to_kept);
    }
  }
}

// The batch's 2D data term, handed to the objective (null for 3D data). The camera is fitted with
// the first batch and held for the others.
const Keypoints2DTerm* set_keypoint_term(const WindowData& data, const Batch& batch, RolloutObjective* objective) {
  if (data.points.size() == 0) return nullptr;
  auto term = std::make_unique<Keypoints2DTerm>(batch.points, batch.weights, data.camera, data.pixel_sigma,
                                                data.optimise_camera && batch.index == 0, batch.lifted);
  const Keypoints2DTerm* view = term.get();
  objective->set_data_term(std::move(term));
  return view;
}

// Each window's solver summary: the batch's, with the window's own costs before and after.
void record_summaries(const FitSummary& solved, const std::vector<double>& initial_costs,
                      const std::vector<double>& final_costs, std::vector<WindowReport>* reports) {
  for (size_t i = 0; i < reports->size(); ++i) {
    (*reports)[i].summary = solved;
    (*reports)[i].summary.initial_cost = initial_costs[i];
    (*reports)[i].summary.final_cost = final_costs[i];
  }
}

void add_objective_timings(const FitTimings& objective, FitTimings* total) {
  total->forward += objective.forward;
  total->backward += objective.backward;
  total->evaluations += objective.evaluations;
  total->forward_steps += objective.forward_steps;
  total->backward_steps += objective.backward_steps;
}

}  // namespace

void fit_windows(const MotionModel* model, const PosePrior& prior, WindowData* data, MotionClip* init,
                 const FitOptions& options, const FitCallback& callback, FitResult* result) {
  const int T = init->num_frames();
  auto finish = [&](const MotionClip& fitted, const RowMatrix& contacts) {
    result->clip = fitted;
    if (options.clean_contacts && !result->cancelled) {
      const auto cleanup_start = Clock::now();
      result->clip = clean_contacts(fitted, contacts, options.cleanup);
      result->timings.cleanup = seconds_since(cleanup_start);
    }
    result->contacts = contacts;
  };
  if (!model) return finish(*init, heuristic_contacts(*init));
  const std::vector<int> starts = window_starts(T, options.window, options.overlap);
  result->windows = static_cast<int>(starts.size());
  // Every window keeps the initialiser's motion, for one reason.
  auto fall_back = [&](WindowOutcome why) {
    WindowReport report;
    report.outcome = why;
    result->window_reports.assign(starts.size(), report);
    result->fallbacks = result->windows;
    return finish(*init, heuristic_contacts(*init));
  };
  if (result->cancelled) return fall_back(WindowOutcome::kCancelled);
  if (T < 2 || options.iterations == 0) return fall_back(WindowOutcome::kNotFitted);
  const int W = std::min(T, options.window);
  const bool single = starts.size() == 1;
  std::vector<MotionClip> window_clips;
  std::vector<RowMatrix> window_contacts;
  std::vector<Batch> batches = plan_batches(result->windows, options.batch_windows);
  MotionClip start_motion = smooth_motion(*init, options.start_smoothing);
  for (Batch& batch : batches) {
    fill_batch(*data, start_motion, starts, W, &batch);
    // A few windows are a chain of matrix-vector products: splitting them or their loops over a
    // second thread only makes it wait (and slows everything down whenever another process wants
    // the core). What the second thread does pay for is the prior beside the decoder in each
    // rollout step (set_step_threads).
    const int fit_threads = Eigen::nbThreads();
    const ScopedThreads threads(batch.size() < 8 ? 1 : fit_threads);
    RolloutObjective objective(model, prior, batch.joints, options.weights, single && options.single_window_bones);
    objective.set_step_threads(fit_threads);
    const Keypoints2DTerm* keypoint_term = set_keypoint_term(*data, batch, &objective);
    const bool optimise_camera = keypoint_term && keypoint_term->num_parameters() > 0;
    Eigen::VectorXd params = objective.initial_parameters(batch.starts);
    const std::vector<double> initial_costs = objective.window_costs(params.data());
    bool cancelled = false;
    const FitSummary solved = solve_batch(&objective, batch, static_cast<int>(batches.size()), options, callback,
                                          &params, &result->timings.solver, &cancelled);
    if (cancelled) {
      result->cancelled = true;
      return fall_back(WindowOutcome::kCancelled);
    }
    const std::vector<double> final_costs = objective.window_costs(params.data());
    std::vector<MotionClip> clips;
    std::vector<RowMatrix> contacts;
    objective.motions(params.data(), &clips, &contacts);
    const Camera fitted_camera =
        optimise_camera ? keypoint_term->camera(objective.data_parameters(params.data())) : data->camera;
    std::vector<WindowReport> reports =
        judge_windows(batch, clips, contacts, *init, *data, fitted_camera, starts, W, options.fallback_ratio);
    const Eigen::Isometry3d to_kept = optimise_camera ? accept_camera(fitted_camera, reports, data, init)
                                                      : Eigen::Isometry3d::Identity();
    if (optimise_camera) start_motion = smooth_motion(*init, options.start_smoothing);  // it may have moved
    record_summaries(solved, initial_costs, final_costs, &reports);
    settle_windows(batch, reports, *init, starts, W, to_kept, &clips, &contacts, result);
    for (auto& c : clips) window_clips.push_back(std::move(c));
    for (auto& c : contacts) window_contacts.push_back(std::move(c));
    add_objective_timings(objective.timings(), &result->timings);
  }
  MotionClip clip;
  RowMatrix contacts;
  if (single) {
    clip = window_clips[0];
    contacts = window_contacts[0];
  } else {
    stitch(starts, window_clips, window_contacts, T, init->offsets, &clip, &contacts);
  }
  finish(clip, contacts);
}

}  // namespace fit_internal

using namespace fit_internal;

FitResult fit_joints3d(const MotionModel* model, const PosePrior& prior, const RowMatrix& observed, const Plane& ground,
                       const FitOptions& options, const FitCallback& callback) {
  const auto start = Clock::now();
  if (observed.cols() != 3 * kNumJoints)
    throw InvalidArgument("observed joints: expected T x 66 (22 joints x 3), got " + std::to_string(observed.cols()) +
                          " columns");
  if (observed.rows() < 1) throw InvalidArgument("observed joints: no frames");
  options.validate();
  check_model(model, prior);
  const Eigen::Isometry3d to_plane = plane_frame(ground);
  const int T = static_cast<int>(observed.rows());
  WindowData data;
  data.joints.resize(T, 3 * kNumJoints);
  for (int t = 0; t < T; ++t)
    for (int j = 0; j < kNumJoints; ++j) {
      const Vec3 p = observed.block<1, 3>(t, 3 * j).transpose();
      const Vec3 q = p.array().isNaN().any() ? Vec3::Constant(std::nan("")) : Vec3(to_plane * p);
      data.joints.block<1, 3>(t, 3 * j) = q.transpose();
    }

  FitResult result;
  result.init = fit_initial(data.joints, 30.0, prior, options.init, [&](int solve, int solves) {
    FitReport report;  // stage 0: the initialiser, its solves counted as batches
    report.batch = solve;
    report.batches = solves;
    return !callback || callback(report);
  });
  result.timings.initialiser = seconds_since(start);
  result.cancelled = result.init.cancelled;
  if (model && options.normalise_size) {
    result.body_scale = leg_length(result.init.clip.offsets) / leg_length(mean_skeleton(prior));
    if (!(result.body_scale > 0.2 && result.body_scale < 5.0)) result.body_scale = 1.0;  // not a body: leave it
  }
  const double s = result.body_scale;
  data.joints /= s;
  scale_motion(&result.init.clip, 1.0 / s);
  fit_windows(model, prior, &data, &result.init.clip, options, callback, &result);
  scale_motion(&result.clip, s);
  scale_motion(&result.init.clip, s);
  result.clip = moved(result.clip, to_plane.inverse());
  result.init.clip = moved(result.init.clip, to_plane.inverse());
  result.timings.total = seconds_since(start);
  return result;
}

}  // namespace grammar
