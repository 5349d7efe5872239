// Bindings for grammar/pose_prior.h, grammar/init.h and grammar/fit.h: the pose prior, the
// initialiser, the rollout objective (for tests and benchmarks) and the whole fit. Joints are
// T x 22 x 3 arrays (NaN where missing); options and weights are dicts of the struct fields.
#include <pybind11/eigen.h>
#include <pybind11/functional.h>
#include <pybind11/numpy.h>
#include <pybind11/stl.h>

#include "convert.h"
#include "grammar/fit.h"
#include "fit_options.h"

namespace py = pybind11;
using namespace grammar;
using namespace grammar::py_convert;
using namespace pybind11::literals;

namespace {

RowMatrix joints_argument(const Array& a, const char* what) {
  if (a.ndim() != 3 || a.shape(1) != kNumJoints || a.shape(2) != 3)
    throw InvalidArgument(std::string(what) + ": expected T x 22 x 3 joints, got " + shape_string(a));
  return to_rows(a);
}

}  // namespace

FitWeights py_convert::weights_from(const py::dict& d, const FitWeights& base) {
  return options_over<FitWeights>(base, d, {}, {}, "fit weight", [](FitWeights& w, const std::string& key, py::handle v) {
    for (const auto& [name, field] : kFitWeightFields)
      if (key == name) {
        w.*field = option_number(v, kNonNegative, false, "fit weight", key);
        return true;
      }
    return false;
  });
}

namespace {

InitOptions init_from(const py::dict& d) {
  using I = InitOptions;
  return options_from_dict<I>(d,
                              {{"joint_sigma", &I::joint_sigma, kPositive},
                               {"pose_prior_weight", &I::pose_prior_weight, kNonNegative},
                               {"translation_smoothness", &I::translation_smoothness, kPositive},
                               {"rotation_smoothness", &I::rotation_smoothness, kPositive},
                               {"function_tolerance", &I::function_tolerance, {0.0, 1.0}},
                               {"rest_pose_sigma", &I::rest_pose_sigma, kPositive}},
                              {{"max_iterations", &I::max_iterations, kIterations},
                               {"chunk_frames", &I::chunk_frames, kChunk},
                               {"bone_frames", &I::bone_frames, {1.0, kHuge}},
                               {"threads", &I::threads, {0.0, 1024.0}}},
                              "initialiser option");
}

ContactCleanupOptions cleanup_from(const py::dict& d) {
  using C = ContactCleanupOptions;
  return options_from_dict<C>(d,
                              {{"threshold", &C::threshold, {0.0, 1.0}},
                               {"toe_height", &C::toe_height, {0.0, 1.0}},
                               {"other_height", &C::other_height, {0.0, 1.0}},
                               {"stay_sigma", &C::stay_sigma, kPositive},
                               {"contact_sigma", &C::contact_sigma, kPositive},
                               {"slide_sigma", &C::slide_sigma, kPositive},
                               {"translation_smoothness", &C::translation_smoothness, kPositive},
                               {"rotation_smoothness", &C::rotation_smoothness, kPositive}},
                              {{"max_iterations", &C::max_iterations, kIterations},
                               {"chunk_frames", &C::chunk_frames, kChunk}},
                              "contact clean-up option");
}

}  // namespace

// (0, 1e12]: 1e9 switches the fallback off (grammar.eval.fits --no-fallback); 1e-9 forces it.
constexpr Range kFallbackRatio{0.0, 1e12, true};

FitOptions py_convert::fit_options_from(const py::dict& d, const FitOptions& base) {
  using F = FitOptions;
  return options_over<F>(
      base, d, {{"start_smoothing", &F::start_smoothing, {0.0, 1000.0}}, {"fallback_ratio", &F::fallback_ratio, kFallbackRatio}},
      {{"window", &F::window, {2.0, 100000.0}},
       {"overlap", &F::overlap, {0.0, 100000.0}},
       {"warmup_frames", &F::warmup_frames, {0.0, 100000.0}},
       {"warmup_iterations", &F::warmup_iterations, kIterations},
       {"iterations", &F::iterations, kIterations},
       {"lbfgs_rank", &F::lbfgs_rank, {1.0, 1000.0}},
       {"batch_windows", &F::batch_windows, {1.0, 10000.0}}},
      "fit option", [](F& o, const std::string& key, py::handle value) {
        if (key == "weights") o.weights = weights_from(option_dict(value, "fit option", key), o.weights);
        else if (key == "init") o.init = init_from(option_dict(value, "fit option", key));
        else if (key == "cleanup") o.cleanup = cleanup_from(option_dict(value, "fit option", key));
        else if (key == "clean_contacts") o.clean_contacts = option_bool(value, "fit option", key);
        else if (key == "normalise_size") o.normalise_size = option_bool(value, "fit option", key);
        else if (key == "single_window_bones") o.single_window_bones = option_bool(value, "fit option", key);
        else return false;
        return true;
      });
}

namespace {

py::dict terms_dict(const FitTerms& t) { return fields_dict(t, kFitTermFields); }

}  // namespace

py::dict py_convert::weights_dict(const FitWeights& w) { return fields_dict(w, kFitWeightFields); }

py::dict py_convert::report_dict(const FitReport& f) {
  return py::dict("batch"_a = f.batch, "batches"_a = f.batches, "stage"_a = f.stage, "iteration"_a = f.iteration,
                  "iterations"_a = f.iterations, "cost"_a = f.cost, "stage_index"_a = f.stage_index,
                  "stages"_a = f.stages);
}

py::dict py_convert::init_result_dict(const InitResult& r) {
  return py::dict("clip"_a = r.clip, "iterations"_a = r.iterations, "final_cost"_a = r.final_cost,
                  "cancelled"_a = r.cancelled);
}

py::dict py_convert::fit_result_dict(const FitResult& r) {
  py::dict d;
  d["clip"] = r.clip;
  d["contacts"] = Eigen::MatrixXd(r.contacts);
  d["init_clip"] = r.init.clip;
  d["timings"] = timings_dict(r.timings);
  d["cancelled"] = r.cancelled;
  d["windows"] = r.windows;
  d["fallbacks"] = r.fallbacks;
  d["body_scale"] = r.body_scale;
  py::list kept, reasons, ratios, terminations, iterations, initial_costs, final_costs;
  for (const WindowReport& w : r.window_reports) {
    kept.append(w.kept());
    reasons.append(describe(w));
    ratios.append(w.error_ratio);
    terminations.append(w.summary.termination);
    iterations.append(w.summary.iterations);
    initial_costs.append(w.summary.initial_cost);
    final_costs.append(w.summary.final_cost);
  }
  d["window_kept"] = kept;
  d["window_reason"] = reasons;
  d["window_error_ratio"] = ratios;
  d["window_termination"] = terminations;
  d["window_iterations"] = iterations;
  d["window_initial_cost"] = initial_costs;
  d["window_final_cost"] = final_costs;
  return d;
}

py::dict py_convert::timings_dict(const FitTimings& t) {
  return py::dict("initialiser"_a = t.initialiser, "forward"_a = t.forward, "backward"_a = t.backward,
                  "solver"_a = t.solver, "cleanup"_a = t.cleanup, "total"_a = t.total, "evaluations"_a = t.evaluations,
                  "forward_steps"_a = t.forward_steps, "backward_steps"_a = t.backward_steps);
}

void wrap_fit(py::module_& m) {
  py::class_<PosePrior>(m, "PosePrior",
                        "Gaussian mixture over the 63 local body rotations, with the rest pose they are relative to.")
      .def_static("load", [](const std::string& path) {
        py::gil_scoped_release release;
        return PosePrior::from_weight_file(read_weight_file(path), path);
      }, py::arg("path"), "Reads a grammar-pose-prior weight file (python -m grammar.pose_prior).")
      .def_static("standard_normal", []() { return PosePrior::standard_normal(); })
      .def_property_readonly("components", &PosePrior::components)
      .def("cost", [](const PosePrior& p, const Array& x) {
        expect_shape(x, {63}, "body rotations", "63");
        return p.cost(Eigen::Map<const Eigen::VectorXd>(x.data(), 63));
      }, py::arg("body"), "min_k of the components' negative log densities at 63 axis-angle numbers.")
      .def_property_readonly("bone_directions", [](const PosePrior& p) { return Eigen::MatrixXd(p.bone_directions()); })
      .def_property_readonly("mean_bone_lengths", [](const PosePrior& p) { return Eigen::VectorXd(p.mean_bone_lengths()); });

  m.def("fit_initial", [](const Array& joints, double fps, const PosePrior& prior, const py::dict& options) {
    const RowMatrix obs = joints_argument(joints, "fit_initial");
    const InitOptions o = init_from(options);
    InitResult r;
    {
      py::gil_scoped_release release;
      r = fit_initial(obs, fps, prior, o);
    }
    return init_result_dict(r);
  }, py::arg("joints"), py::arg("fps"), py::arg("prior"), py::arg("options") = py::dict(),
     "The initialiser alone: the skeleton fitted to T x 22 x 3 joints (NaN where missing).\n"
     "Returns dict(clip=MotionClip, iterations, final_cost, cancelled (always False: no callback)).");

  m.def("clean_contacts", [](const MotionClip& clip, const Eigen::MatrixXd& contacts, const py::dict& options) {
    const ContactCleanupOptions o = cleanup_from(options);
    const RowMatrix c = contacts;
    py::gil_scoped_release release;
    return clean_contacts(clip, c, o);
  }, py::arg("clip"), py::arg("contacts"), py::arg("options") = py::dict(),
     "The contact clean-up alone (floor z = 0): contact joints (T x 9 probabilities) held at their\n"
     "contact height and still; every joint near the clip's. Returns the cleaned MotionClip.");

  m.def("fit_joints3d", [](MotionModel* model, const PosePrior& prior, const Array& joints, const Array& ground,
                           const py::dict& options, const py::object& callback) {
    const RowMatrix obs = joints_argument(joints, "fit_joints3d");
    expect_shape(ground, {4}, "ground", "4 (nx, ny, nz, d)");
    const Plane plane(ground.data()[0], ground.data()[1], ground.data()[2], ground.data()[3]);
    const FitOptions o = fit_options_from(options);
    PythonProgress progress(callback);
    return fit_result_dict(progress.run([&] {
      return fit_joints3d(model, prior, obs, plane, o,
                          [&](const FitReport& report) { return progress(report, report_dict); });
    }));
  }, py::arg("model").none(true), py::arg("prior"), py::arg("joints"), py::arg("ground"),
     py::arg("options") = py::dict(), py::arg("callback") = py::none(),
     "The whole fit at 30 Hz (grammar.fit_joints3d is the friendly front end). model None: the\n"
     "initialiser alone. callback(dict(batch, batches, stage, iteration, iterations (the stage's\n"
     "budget), cost)) after each L-BFGS iteration; returning False cancels (the result is then the\n"
     "initialiser's, cancelled=True).\n"
     "Returns dict(clip, contacts T x 9, init_clip, timings, cancelled, windows, fallbacks, window_kept,\n"
     "window_reason, window_error_ratio, and the solver's window_termination, window_iterations,\n"
     "window_initial_cost, window_final_cost (per window)). Raises ValueError for a model that fails\n"
     "check_rollout. Releases the GIL.");

  py::class_<RolloutObjective>(m, "RolloutObjective",
                               "The fitter's objective on a batch of equal-length windows, for tests and benchmarks.")
      .def(py::init([](MotionModel* model, const PosePrior& prior, const std::vector<Array>& windows,
                       const py::dict& weights, bool optimise_bones) {
             std::vector<RowMatrix> w;
             for (const Array& a : windows) w.push_back(joints_argument(a, "RolloutObjective window"));
             return std::make_unique<RolloutObjective>(model, prior, w, weights_from(weights), optimise_bones);
           }),
           py::arg("model"), py::arg("prior"), py::arg("windows"), py::arg("weights") = py::dict(),
           py::arg("optimise_bones") = true, py::keep_alive<1, 2>(), py::keep_alive<1, 3>())
      .def_property_readonly("num_parameters", &RolloutObjective::num_parameters)
      .def_property_readonly("parameters_per_window", &RolloutObjective::parameters_per_window)
      .def_property_readonly("frames", &RolloutObjective::frames)
      .def("initial_parameters", [](RolloutObjective& o, const std::vector<MotionClip>& clips) {
        return Eigen::VectorXd(o.initial_parameters(clips));
      }, py::arg("clips"), "Parameters from initialiser motions of the windows (their states and encoder means).")
      .def("evaluate", [](RolloutObjective& o, const Array& params, int frames, bool gradient) {
        expect_shape(params, {o.num_parameters()}, "parameters", "num_parameters");
        Eigen::VectorXd g(gradient ? o.num_parameters() : 0);
        double value;
        {
          py::gil_scoped_release release;
          value = o.evaluate(params.data(), gradient ? g.data() : nullptr, frames);
        }
        if (!gradient) return py::object(py::float_(value));
        return py::object(py::make_tuple(value, g));
      }, py::arg("parameters"), py::arg("frames") = 0, py::arg("gradient") = true,
         "The loss over the first `frames` frames (0: all), and its gradient unless gradient=False.")
      .def_property_readonly("terms", [](const RolloutObjective& o) { return terms_dict(o.last_terms()); })
      .def_property_readonly("timings", [](const RolloutObjective& o) { return timings_dict(o.timings()); })
      .def("motions", [](RolloutObjective& o, const Array& params) {
        expect_shape(params, {o.num_parameters()}, "parameters", "num_parameters");
        std::vector<MotionClip> clips;
        std::vector<RowMatrix> contacts;
        o.motions(params.data(), &clips, &contacts);
        std::vector<Eigen::MatrixXd> c(contacts.begin(), contacts.end());
        return py::make_tuple(clips, c);
      }, py::arg("parameters"), "The rolled-out motions (MotionClip per window) and contact probabilities.");

  m.def("check_rollout", [](MotionModel* model, const PosePrior& prior) {
    RolloutCheck c;
    {
      py::gil_scoped_release release;
      c = check_rollout(model, prior);
    }
    py::dict d;
    d["ok"] = c.ok();
    d["problem"] = c.problem;
    d["max_distance"] = c.max_distance;
    d["max_speed"] = c.max_speed;
    d["frames"] = c.frames;
    d["distance_limit"] = c.distance_limit;
    d["speed_limit"] = c.speed_limit;
    return d;
  }, py::arg("model"), py::arg("prior"),
     "The sanity check every fit runs first (fit.h's check_rollout): the model's rollout from a body\n"
     "standing still. Returns dict(ok, problem (words; empty when ok), max_distance (m), max_speed\n"
     "(m/s), frames, distance_limit, speed_limit).");

  m.def("window_starts", &window_starts, py::arg("frames"), py::arg("window"), py::arg("overlap"));
  m.attr("FIT_WINDOW") = FitOptions{}.window;    // the 3D fit's defaults (FitOptions)
  m.attr("FIT_OVERLAP") = FitOptions{}.overlap;
}
