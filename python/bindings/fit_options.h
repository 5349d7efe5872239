// Dicts of the fits, shared by bind_fit.cpp and bind_fit2d.cpp: FitOptions and its weights from
// dicts of their fields (laid over a base); weights, progress reports, timings and results as dicts.
#pragma once

#include <pybind11/pybind11.h>

#include "grammar/fit.h"

namespace grammar::py_convert {

FitWeights weights_from(const pybind11::dict& d, const FitWeights& base = {});
FitOptions fit_options_from(const pybind11::dict& d, const FitOptions& base = {});
pybind11::dict weights_dict(const FitWeights& w);
pybind11::dict timings_dict(const FitTimings& t);
pybind11::dict report_dict(const FitReport& r);  // what the Python callback receives
// Either initialiser's result (fit_initial, fit_initial_2d): clip, iterations, final_cost, cancelled.
pybind11::dict init_result_dict(const InitResult& r);
// clip, contacts, init_clip, timings, cancelled, windows, fallbacks, and per window window_kept
// (bools), window_reason (describe()'s words) and window_error_ratio.
pybind11::dict fit_result_dict(const FitResult& r);

}  // namespace grammar::py_convert
