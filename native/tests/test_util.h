// Shared test helpers: relative-error matrix comparison, central finite differences, random inputs.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <random>
#include <sstream>
#include <string>

#include <Eigen/Core>
#include <gtest/gtest.h>

#include "grammar/rotation.h"

namespace grammar::test {

// |a - b| / max(|a|, |b|, floor): relative error, absolute once both norms are below `floor`.
template <class A, class B>
double relative_error(const Eigen::MatrixBase<A>& a, const Eigen::MatrixBase<B>& b, double floor = 1.0) {
  const double scale = std::max({a.norm(), b.norm(), floor});
  return scale > 0.0 ? (a - b).norm() / scale : 0.0;  // scale 0: both are zero
}

// For EXPECT_TRUE(matrices_near(a, b, tol)): passes when relative_error(a, b, floor) <= tol.
template <class A, class B>
::testing::AssertionResult matrices_near(const Eigen::MatrixBase<A>& a, const Eigen::MatrixBase<B>& b,
                                         double tol, double floor = 1.0) {
  if (a.rows() != b.rows() || a.cols() != b.cols()) {
    return ::testing::AssertionFailure() << "shapes differ: " << a.rows() << "x" << a.cols() << " vs "
                                         << b.rows() << "x" << b.cols();
  }
  const double err = relative_error(a, b, floor);
  if (err <= tol) return ::testing::AssertionSuccess();
  std::ostringstream s;
  s << "relative error " << err << " > " << tol << "\n got:\n" << a << "\n expected:\n" << b;
  return ::testing::AssertionFailure() << s.str();
}

// Central differences of f: R^n -> R^m at x, as an m x n Jacobian. f takes and returns
// Eigen::VectorXd.
template <class F>
Eigen::MatrixXd numeric_jacobian(F f, const Eigen::VectorXd& x, double h = 1e-6) {
  const Eigen::VectorXd f0 = f(x);
  Eigen::MatrixXd J(f0.size(), x.size());
  for (Eigen::Index k = 0; k < x.size(); ++k) {
    Eigen::VectorXd xp = x, xm = x;
    xp[k] += h;
    xm[k] -= h;
    J.col(k) = (f(xp) - f(xm)) / (2.0 * h);
  }
  return J;
}

// Central-difference gradient of a scalar f: R^n -> R.
template <class F>
Eigen::VectorXd numeric_gradient(F f, const Eigen::VectorXd& x, double h = 1e-6) {
  Eigen::VectorXd g(x.size());
  for (Eigen::Index k = 0; k < x.size(); ++k) {
    Eigen::VectorXd xp = x, xm = x;
    xp[k] += h;
    xm[k] -= h;
    g[k] = (f(xp) - f(xm)) / (2.0 * h);
  }
  return g;
}

// Central differences of a matrix-valued function of a rotation on the tangent space:
// column k of the result is d vec(f(R exp(eps e_k))) / d eps at eps = 0.
template <class F>
Eigen::MatrixXd tangent_jacobian(F f, const Mat3& R, double h = 1e-6) {
  const Eigen::VectorXd f0 = f(R);
  Eigen::MatrixXd J(f0.size(), 3);
  for (int k = 0; k < 3; ++k) {
    const Vec3 e = Vec3::Unit(k) * h;
    J.col(k) = (f(R * exp_so3(e)) - f(R * exp_so3(-e))) / (2.0 * h);
  }
  return J;
}

// Uniformly distributed values in [-scale, scale].
inline Eigen::MatrixXd random_matrix(std::mt19937& rng, int rows, int cols, double scale = 1.0) {
  std::uniform_real_distribution<double> u(-scale, scale);
  Eigen::MatrixXd m(rows, cols);
  for (int i = 0; i < rows; ++i)
    for (int j = 0; j < cols; ++j) m(i, j) = u(rng);
  return m;
}

// Normally distributed float values (network weights, inputs, loss weights).
inline Eigen::MatrixXf random_normal(std::mt19937& rng, int rows, int cols, float scale = 1.0f) {
  std::normal_distribution<float> normal(0.0f, scale);
  Eigen::MatrixXf m(rows, cols);
  for (Eigen::Index k = 0; k < m.size(); ++k) m.data()[k] = normal(rng);
  return m;
}

// Checks the analytic gradient of a scalar loss() with respect to a matrix m (float or double,
// nn::Matrix of either flavour) by central differences over every entry, step h * max(1, |m_k|)
// (divided by the difference of the two values m actually held), loss in double: returns the
// worst |numeric - analytic| / max(1, |numeric|), and its entry's index in *where when given.
// With the networks in double (gradcheck_*.cpp) its error is the truncation, about
// h^2 |f'''| / 6, plus the rounding, about 1e-16 |loss| / h.
template <class M, class F>
double worst_gradient_error(M* m, const M& analytic, F loss, double h, Eigen::Index* where = nullptr) {
  using S = typename M::Scalar;
  EXPECT_EQ(analytic.rows(), m->rows());
  EXPECT_EQ(analytic.cols(), m->cols());
  if (analytic.size() != m->size()) return 1e300;
  double worst = 0.0;
  for (Eigen::Index k = 0; k < m->size(); ++k) {
    const S v = m->data()[k];
    const S up_value = static_cast<S>(v + h * std::max(1.0, std::abs(static_cast<double>(v))));
    const S down_value = static_cast<S>(v - (up_value - v));
    m->data()[k] = up_value;
    const double up = loss();
    m->data()[k] = down_value;
    const double down = loss();
    m->data()[k] = v;
    const double numeric = (up - down) / (static_cast<double>(up_value) - static_cast<double>(down_value));
    const double err = std::abs(numeric - analytic.data()[k]) / std::max(1.0, std::abs(numeric));
    if (err > worst) {
      worst = err;
      if (where) *where = k;
    }
  }
  return worst;
}

// Prints a finite-difference check's worst error beside its tolerance (the margin shows in the
// test's output) and expects it below.
inline void expect_fd_error_below(double worst, double tolerance, const std::string& what) {
  std::printf("[ fd error ] %-52s worst %.2e, tolerance %.1e\n", what.c_str(), worst, tolerance);
  EXPECT_LT(worst, tolerance) << what;
}

// A random unit vector.
inline Vec3 random_unit(std::mt19937& rng) {
  std::normal_distribution<double> n;
  Vec3 v(n(rng), n(rng), n(rng));
  return v.normalized();
}

// An axis-angle vector with a random axis and the given angle.
inline Vec3 random_axis_angle(std::mt19937& rng, double angle) { return random_unit(rng) * angle; }

}  // namespace grammar::test
