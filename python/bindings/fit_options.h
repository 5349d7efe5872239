// Option dicts of the fits, shared by bind_fit.cpp and bind_fit2d.cpp: FitOptions and its weights
// from dicts of their fields (laid over a base), and FitTimings as a dict.
#pragma once

#include <pybind11/pybind11.h>

#include "grammar/fit.h"

namespace grammar::py_convert {

FitWeights weights_from(const pybind11::dict& d, const FitWeights& base = {});
FitOptions fit_options_from(const pybind11::dict& d, const FitOptions& base = {});
pybind11::dict timings_dict(const FitTimings& t);

}  // namespace grammar::py_convert
