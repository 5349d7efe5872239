// Bindings for grammar/model.h and grammar/train.h. Python sees samples as rows (B x 339 states,
// B x 44 interaction states, B x L latents); the native side keeps samples as columns.
#include <chrono>
#include <limits>

#include <omp.h>
#include <pybind11/functional.h>
#include <pybind11/numpy.h>
#include <pybind11/stl.h>

#include "convert.h"
#include "grammar/model.h"
#include "grammar/train.h"

namespace py = pybind11;
using namespace grammar;
using namespace grammar::py_convert;
using namespace pybind11::literals;

namespace {

// B x D rows -> D x B columns, checking the width.
nn::Matrix columns(const FloatArray& a, int width, const char* what) {
  if (a.ndim() != 2 || (width > 0 && a.shape(1) != width))
    throw InvalidArgument(std::string(what) + ": expected B x " + std::to_string(width) + ", got " +
                          shape_string(a));
  const float* p = a.data();
  for (py::ssize_t i = 0; i < a.size(); ++i)
    if (!std::isfinite(p[i])) throw InvalidArgument(std::string(what) + " holds NaN or infinite values");
  return Eigen::Map<const RowMatrixXf>(p, a.shape(0), a.shape(1)).transpose();
}

FloatArray rows(const nn::Matrix& m) {
  FloatArray a(std::vector<py::ssize_t>{static_cast<py::ssize_t>(m.cols()), static_cast<py::ssize_t>(m.rows())});
  Eigen::Map<RowMatrixXf>(a.mutable_data(), m.cols(), m.rows()) = m.transpose();
  return a;
}

py::tuple gaussian(const Gaussian& g) { return py::make_tuple(rows(g.mean), rows(g.log_var)); }

py::dict prediction(const Prediction& p) {
  py::dict d;
  d["x"] = rows(p.x);
  d["g"] = rows(p.g);
  d["contact_logits"] = rows(p.contact_logits);
  return d;
}

// The fields as (Python name, member) tables, so that dicts and structs convert in one loop.
constexpr std::pair<const char*, int ModelConfig::*> kConfigFields[] = {
    {"hidden", &ModelConfig::hidden},
    {"depth", &ModelConfig::depth},
    {"decoder_hidden", &ModelConfig::decoder_hidden},
    {"decoder_depth", &ModelConfig::decoder_depth},
    {"interaction_hidden", &ModelConfig::interaction_hidden},
    {"latent_motion", &ModelConfig::latent_motion},
    {"latent_interaction", &ModelConfig::latent_interaction}};

py::dict losses(const LossTerms& l) { return fields_dict(l, kLossTermFields); }

ModelConfig config_from(const py::dict& d) {
  ModelConfig c;
  for (auto item : d) {
    const std::string key = py::str(item.first);
    if (key == "interaction") {
      c.interaction = item.second.cast<bool>();
      continue;
    }
    bool known = false;
    for (const auto& [name, field] : kConfigFields)
      if (key == name) {
        c.*field = item.second.cast<int>();
        known = true;
      }
    if (!known) throw InvalidArgument("unknown model option '" + key + "'");
  }
  return c;
}

py::dict config_to(const ModelConfig& c) {
  py::dict d;
  d["interaction"] = c.interaction;
  for (const auto& [name, field] : kConfigFields) d[name] = c.*field;
  return d;
}

}  // namespace
namespace grammar {
AugmentOptions augment_options_from(const py::dict& d);  // bind_augment.cpp
}  // namespace grammar
namespace {

TrainOptions options_from(const py::dict& d) {
  TrainOptions o;
  for (auto item : d) {
    const std::string key = py::str(item.first);
    const py::handle v = item.second;
    if (key == "epochs") o.epochs = v.cast<int>();
    else if (key == "teacher_forcing_epochs") o.teacher_forcing_epochs = v.cast<int>();
    else if (key == "scheduled_sampling_epochs") o.scheduled_sampling_epochs = v.cast<int>();
    else if (key == "rollout_steps") o.rollout_steps = v.cast<int>();
    else if (key == "batch_sequences") o.batch_sequences = v.cast<int>();
    else if (key == "windows_per_epoch") o.windows_per_epoch = v.cast<int>();
    else if (key == "learning_rate") o.learning_rate = v.cast<float>();
    else if (key == "kl_weight") o.kl_weight = v.cast<float>();
    else if (key == "kl_anneal_epochs") o.kl_anneal_epochs = v.cast<int>();
    else if (key == "clip_norm") o.clip_norm = v.cast<float>();
    else if (key == "seed") o.seed = v.cast<uint64_t>();
    else if (key == "validation_transitions") o.validation_transitions = v.cast<int>();
    else if (key == "checkpoint_path") o.checkpoint_path = v.cast<std::string>();
    else if (key == "best_path") o.best_path = v.cast<std::string>();
    else if (key == "augment") o.augment = augment_options_from(v.cast<py::dict>());
    else if (key == "conditioning_noise") o.conditioning_noise = v.cast<double>();
    else if (key == "metadata") o.metadata = v.cast<std::vector<std::pair<std::string, std::string>>>();
    else if (key == "reconstruction_x") o.weights.reconstruction_x = v.cast<float>();
    else if (key == "reconstruction_g") o.weights.reconstruction_g = v.cast<float>();
    else if (key == "consistency") o.weights.consistency = v.cast<float>();
    else if (key == "contact") o.weights.contact = v.cast<float>();
    else if (key == "joint_consistency") o.weights.joint_consistency = v.cast<float>();
    else throw InvalidArgument("unknown training option '" + key + "'");
  }
  return o;
}

py::dict epoch_report(const EpochReport& r) {
  return py::dict("epoch"_a = r.epoch, "seconds"_a = r.seconds, "sampling_probability"_a = r.sampling_probability,
                  "kl_weight"_a = r.kl_weight, "learning_rate"_a = r.learning_rate,
                  "gradient_norm"_a = r.gradient_norm, "train"_a = losses(r.train),
                  "validation"_a = losses(r.validation), "validation_rollout"_a = losses(r.validation_rollout),
                  "best"_a = r.best);
}

// The trainer keeps references to its sets; the Python object keeps them alive.
struct PyTrainer {
  std::shared_ptr<TransitionSet> train, val;
  std::shared_ptr<TrainingClips> clips;
  std::unique_ptr<Trainer> trainer;
};

}  // namespace

void wrap_model(py::module_& m) {
  m.def("set_num_threads", [](int n) {
    if (n < 1) throw InvalidArgument("threads: expected at least 1, got " + std::to_string(n));
    omp_set_num_threads(n);
    Eigen::setNbThreads(n);
  }, py::arg("n"), "Threads for the native code (default: all cores).");
  m.def("num_threads", [] { return Eigen::nbThreads(); });
  m.def(
      "matmul_seconds",
      [](int rows, int inner, int cols, int repeats) {
        if (rows < 1 || inner < 1 || cols < 1 || repeats < 1)
          throw InvalidArgument("matmul_seconds: sizes and repeats must be at least 1");
        py::gil_scoped_release release;
        const nn::Matrix A = nn::Matrix::Random(rows, inner), B = nn::Matrix::Random(inner, cols);
        nn::Matrix C(rows, cols);
        double best = std::numeric_limits<double>::infinity();
        for (int r = 0; r < repeats; ++r) {
          const auto start = std::chrono::steady_clock::now();
          C.noalias() = A * B;
          best = std::min(best, std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count());
        }
        return best;
      },
      py::arg("rows"), py::arg("inner"), py::arg("cols"), py::arg("repeats") = 20,
      "The fastest of `repeats` float32 products (rows x inner) (inner x cols) by the Eigen build the\n"
      "networks use, in seconds, on set_num_threads' threads: the machine's GEMM (cols large) and\n"
      "GEMV (cols 1) limits for bench/fit_speed.py.");
  m.attr("RESIDUAL_SIZE") = kResidualSize;
  m.def("residual_targets", [](const FloatArray& a, const FloatArray& b) {
    return rows(residual_targets(columns(a, kMotionStateSize, "x_prev"), columns(b, kMotionStateSize, "x_next")));
  }, py::arg("x_prev"), py::arg("x_next"), "B x 207 physical residuals from x_prev to x_next.");
  m.def("apply_residuals", [](const FloatArray& a, const FloatArray& r) {
    return rows(apply_residuals(columns(a, kMotionStateSize, "x_prev"), columns(r, kResidualSize, "residuals")));
  }, py::arg("x_prev"), py::arg("residuals"));
  m.def(
      "recanonicalize",
      [](const FloatArray& x) {
        nn::Matrix c = columns(x, kMotionStateSize, "x");
        std::vector<Mat3> yaw;
        std::vector<Vec3> origin;
        recanonicalize(&c, &yaw, &origin);
        py::array_t<double> Y({static_cast<py::ssize_t>(yaw.size()), py::ssize_t(3), py::ssize_t(3)});
        py::array_t<double> O({static_cast<py::ssize_t>(yaw.size()), py::ssize_t(3)});
        for (size_t b = 0; b < yaw.size(); ++b)
          for (int r = 0; r < 3; ++r) {
            O.mutable_at(b, r) = origin[b][r];
            for (int k = 0; k < 3; ++k) Y.mutable_at(b, r, k) = yaw[b](r, k);
          }
        return py::make_tuple(rows(c), Y, O);
      },
      py::arg("x"),
      "Motion states predicted in the previous step's frame, rewritten in their own canonical frame.\n"
      "Returns (x, yaw B x 3 x 3, origin B x 3): previous-frame point = yaw @ own-frame point + origin.");

  py::class_<TransitionSet, std::shared_ptr<TransitionSet>>(m, "TransitionSet",
                                                           "The transitions of a set of 30 Hz clips (floor z = 0).")
      .def(py::init<>())
      .def("add_clip", [](TransitionSet& s, const MotionClip& clip, const Array& contacts) {
        expect_shape(contacts, {clip.num_frames(), kNumContactJoints}, "contacts", "T x 9 (T the clip's frames)");
        s.add_clip(clip, to_rows(contacts));
      }, py::arg("clip"), py::arg("contacts"))
      .def_property_readonly("size", &TransitionSet::size)
      .def_property_readonly("num_clips", &TransitionSet::num_clips)
      .def("window_starts", &TransitionSet::window_starts, py::arg("steps"))
      .def("gather", [](const TransitionSet& s, const std::vector<int>& idx) {
        const Transitions t = s.gather(idx);
        py::dict d;
        d["x_prev"] = rows(t.x_prev);
        d["x_next"] = rows(t.x_next);
        d["g_prev"] = rows(t.g_prev);
        d["g_next"] = rows(t.g_next);
        d["contacts"] = rows(t.contacts);
        d["offsets"] = rows(t.offsets);
        return d;
      }, py::arg("indices"), "The transitions with these indices as a dict of B x D float32 arrays.")
      .def("__len__", &TransitionSet::size);

  py::class_<MotionModel>(m, "MotionModel",
                          "The CVAE transition model (GraMMaR, or the HuMoR baseline when interaction is off).")
      .def_static("create", [](const py::dict& config, const TransitionSet& stats, uint64_t seed) {
        MotionModel model(config_from(config), compute_normalization(stats.all()));
        model.init(seed);
        return model;
      }, py::arg("config"), py::arg("statistics"), py::arg("seed"),
         "A new model sized by config (keys of ModelConfig), normalised by the statistics of a TransitionSet.")
      .def_static("load", [](const std::string& path) {
        return MotionModel::from_weight_file(read_weight_file(path), path);
      }, py::arg("path"))
      .def("save", [](const MotionModel& model, const std::string& path,
                      const std::vector<std::pair<std::string, std::string>>& metadata) {
        write_weight_file(path, model.to_weight_file(metadata));
      }, py::arg("path"), py::arg("metadata") = std::vector<std::pair<std::string, std::string>>{})
      .def_property_readonly("config", [](const MotionModel& model) { return config_to(model.config()); })
      .def_property_readonly("description", [](const MotionModel& model) { return model.config().describe(); })
      .def_property_readonly("latent_size", &MotionModel::latent_size)
      .def_property_readonly("parameter_count", [](MotionModel& model) { return model.parameter_count(); })
      .def("encode_motion", [](const MotionModel& model, const FloatArray& a, const FloatArray& b) {
        return gaussian(model.encode_motion(columns(a, kMotionStateSize, "x_prev"), columns(b, kMotionStateSize, "x_next")));
      }, py::arg("x_prev"), py::arg("x_next"), "Posterior q(z^m | x_prev, x_next): (mean, log_var), B x L each.")
      .def("prior_motion", [](const MotionModel& model, const FloatArray& a) {
        return gaussian(model.prior_motion(columns(a, kMotionStateSize, "x_prev")));
      }, py::arg("x_prev"), "Conditional prior p(z^m | x_prev): (mean, log_var).")
      .def("encode_interaction", [](const MotionModel& model, const FloatArray& a, const FloatArray& b) {
        return gaussian(model.encode_interaction(columns(a, kInteractionStateSize, "g_prev"),
                                                 columns(b, kInteractionStateSize, "g_next")));
      }, py::arg("g_prev"), py::arg("g_next"))
      .def("prior_interaction", [](const MotionModel& model, const FloatArray& a) {
        return gaussian(model.prior_interaction(columns(a, kInteractionStateSize, "g_prev")));
      }, py::arg("g_prev"))
      .def("decode", [](const MotionModel& model, const FloatArray& z, const FloatArray& x, py::object g) {
        nn::Matrix gm;
        if (model.config().interaction) {
          if (g.is_none()) throw InvalidArgument("decode: GraMMaR needs g_prev");
          gm = columns(g.cast<FloatArray>(), kInteractionStateSize, "g_prev");
        }
        return prediction(model.decode(columns(z, model.latent_size(), "z"), columns(x, kMotionStateSize, "x_prev"), gm));
      }, py::arg("z"), py::arg("x_prev"), py::arg("g_prev") = py::none(),
         "Decoder: dict of x (B x 339, in x_prev's frame), g (B x 44) and contact_logits (B x 9).");

  m.def("rollout_loss", [](MotionModel& model, const TransitionSet& set, int steps, int max_transitions,
                           float kl_weight) {
    LossWeights w;
    w.kl = kl_weight;
    LossTerms l;
    {
      py::gil_scoped_release release;
      l = rollout_loss(model, set, steps, max_transitions, w);
    }
    return losses(l);
  }, py::arg("model"), py::arg("set"), py::arg("steps") = 10, py::arg("max_transitions") = 20000,
     py::arg("kl_weight") = 0.01f,
     "Validation loss over rollouts of `steps` steps that feed back the predictions (dict of terms).");

  py::class_<PyTrainer>(m, "Trainer", "The native trainer (see grammar.train for the command).")
      .def(py::init([](const MotionModel& model, std::shared_ptr<TransitionSet> train,
                       std::shared_ptr<TransitionSet> val, const py::dict& options) {
        auto t = std::make_unique<PyTrainer>();
        t->train = std::move(train);
        t->val = std::move(val);
        t->trainer = std::make_unique<Trainer>(model, *t->train, *t->val, options_from(options));
        return t;
      }), py::arg("model"), py::arg("train"), py::arg("validation"), py::arg("options"))
      .def(py::init([](const MotionModel& model, std::shared_ptr<TrainingClips> clips,
                       std::shared_ptr<TransitionSet> val, const py::dict& options) {
        auto t = std::make_unique<PyTrainer>();
        t->clips = std::move(clips);
        t->val = std::move(val);
        const TrainOptions o = options_from(options);
        py::gil_scoped_release release;  // drawing the first epoch takes a while
        t->trainer = std::make_unique<Trainer>(model, *t->clips, *t->val, o);
        return t;
      }), py::arg("model"), py::arg("train"), py::arg("validation"), py::arg("options"),
         "A trainer whose epochs are drawn from TrainingClips (options['augment']).")
      .def("resume", [](PyTrainer& t, const std::string& path) { t.trainer->resume(path); }, py::arg("checkpoint"))
      .def("run", [](PyTrainer& t, const py::object& callback) {
        std::vector<EpochReport> reports;
        PythonProgress progress(callback);  // Ctrl-C stops cleanly: the trainer saves a checkpoint
        {
          py::gil_scoped_release release;
          reports = t.trainer->run([&](const TrainProgress& p) {
            return progress(p, [](const TrainProgress& p) {
              return py::dict("epoch"_a = p.epoch, "epochs"_a = p.epochs, "step"_a = p.step, "steps"_a = p.steps,
                              "elapsed"_a = p.elapsed, "eta"_a = p.eta,
                              "report"_a = p.report ? py::object(epoch_report(*p.report)) : py::object(py::none()));
            });
          });
        }
        progress.finish();
        py::list out;
        for (const auto& r : reports) out.append(epoch_report(r));
        return out;
      }, py::arg("callback"),
         "Trains the remaining epochs; callback(progress dict) after every update, False stops.\n"
         "Returns the epoch reports.")
      .def("validate", [](PyTrainer& t) { return losses(t.trainer->validate()); })
      .def("validate_rollout", [](PyTrainer& t) { return losses(t.trainer->validate_rollout()); })
      .def("step", [](PyTrainer& t, const std::vector<int>& starts, double p, float kl, uint64_t seed) {
        py::gil_scoped_release release;
        const LossTerms l = t.trainer->step(starts, p, kl, seed);
        py::gil_scoped_acquire acquire;
        return losses(l);
      }, py::arg("starts"), py::arg("sampling_probability"), py::arg("kl_weight"), py::arg("seed"),
         "One update on the sequences starting at these transitions.")
      .def_property_readonly("model", [](PyTrainer& t) { return t.trainer->model(); })
      .def_property_readonly("epoch", [](const PyTrainer& t) { return t.trainer->epoch(); });
}
