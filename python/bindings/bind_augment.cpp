// Bindings for grammar/augment.h (training-data augmentation) and train.h's TrainingClips.
#include <pybind11/eigen.h>
#include <pybind11/stl.h>

#include "convert.h"
#include "grammar/augment.h"
#include "grammar/train.h"

namespace py = pybind11;
using namespace grammar;
using namespace grammar::py_convert;

namespace grammar {
// One AugmentOptions from a dict of its fields (unknown keys refused); shared with bind_model.
AugmentOptions augment_options_from(const py::dict& d) {
  AugmentOptions o;
  for (auto item : d) {
    const std::string key = py::str(item.first);
    if (key == "keep_leg_length") {
      o.keep_leg_length = item.second.cast<bool>();
      continue;
    }
    const double v = item.second.cast<double>();
    if (key == "mirror_probability") o.mirror_probability = v;
    else if (key == "skeleton_probability") o.skeleton_probability = v;
    else if (key == "stature_min") o.stature_min = v;
    else if (key == "stature_max") o.stature_max = v;
    else if (key == "bone_jitter") o.bone_jitter = v;
    else if (key == "spine3_min") o.spine3_min = v;
    else if (key == "spine3_max") o.spine3_max = v;
    else if (key == "collar_shift") o.collar_shift = v;
    else if (key == "speed_probability") o.speed_probability = v;
    else if (key == "speed_min") o.speed_min = v;
    else if (key == "speed_max") o.speed_max = v;
    else throw InvalidArgument("unknown augment option '" + key + "'");
  }
  o.validate();
  return o;
}
}  // namespace grammar

void wrap_augment(py::module_& m) {
  m.def("mirror", &mirror, py::arg("clip"), "The clip's mirror image: x negated, left and right swapped.");
  m.def("mirror_contacts", [](const Array& c) { return Eigen::MatrixXd(mirror_contacts(to_rows(c))); },
        py::arg("contacts"), "Contact labels (T x 9) with left and right columns swapped.");
  m.def("leg_length", [](const Array& offsets) {
    expect_shape(offsets, {kNumJoints, 3}, "offsets", "22 x 3");
    return leg_length(Eigen::Map<const Offsets>(offsets.data()));
  }, py::arg("offsets"), "The pelvis's height (m) above the lowest ankle or toe joint in the rest pose.");
  m.def("sample_skeleton", [](const Array& offsets, const py::dict& options, uint64_t seed) {
    expect_shape(offsets, {kNumJoints, 3}, "offsets", "22 x 3");
    expect_finite(offsets, "offsets");
    std::mt19937_64 rng(seed);
    return Eigen::MatrixXd(sample_skeleton(Eigen::Map<const Offsets>(offsets.data()), augment_options_from(options), rng));
  }, py::arg("offsets"), py::arg("options"), py::arg("seed"), "A skeleton (22 x 3 offsets) drawn around these.");
  m.def("with_skeleton", [](const MotionClip& clip, const Array& offsets) {
    expect_shape(offsets, {kNumJoints, 3}, "offsets", "22 x 3");
    expect_finite(offsets, "offsets");
    return with_skeleton(clip, Eigen::Map<const Offsets>(offsets.data()));
  }, py::arg("clip"), py::arg("offsets"), "The clip's rotations on other bones, the root path scaled, floor at 0.");
  m.def("change_speed", &change_speed, py::arg("clip"), py::arg("factor"),
        "The clip played factor times faster, at its own frame rate.");
  m.def("augment", [](const MotionClip& clip, const py::dict& options, uint64_t seed) {
    std::mt19937_64 rng(seed);
    const AugmentedClip a = augment(clip, augment_options_from(options), rng);
    py::dict d;
    d["clip"] = a.clip;
    d["contacts"] = Eigen::MatrixXd(a.contacts);
    d["mirrored"] = a.mirrored;
    d["speed"] = a.speed;
    return d;
  }, py::arg("clip"), py::arg("options"), py::arg("seed"),
     "One random augmentation: dict of clip, contacts (re-derived), mirrored, speed.");

  py::class_<TrainingClips, std::shared_ptr<TrainingClips>>(
      m, "TrainingClips", "Clips a training run draws its augmented epochs from, each with a weight.")
      .def(py::init<>())
      .def("add", [](TrainingClips& s, const MotionClip& clip, const Array& contacts, double weight) {
        expect_shape(contacts, {clip.num_frames(), kNumContactJoints}, "contacts", "T x 9 (T the clip's frames)");
        s.add(clip, to_rows(contacts), weight);
      }, py::arg("clip"), py::arg("contacts"), py::arg("weight") = 1.0)
      .def_property_readonly("size", &TrainingClips::size)
      .def("__len__", &TrainingClips::size)
      .def("sample", [](const TrainingClips& s, const py::dict& options, uint64_t seed) {
        const AugmentOptions o = augment_options_from(options);
        py::gil_scoped_release release;
        return std::make_shared<TransitionSet>(s.sample(o, seed));
      }, py::arg("options"), py::arg("seed"), "One epoch's augmented TransitionSet.");
}
