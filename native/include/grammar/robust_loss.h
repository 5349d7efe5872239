// The robust loss that both 2D fits put on a keypoint's squared pixel error: Geman-McClure, one
// definition for the initialiser (a Ceres LossFunction around it) and the rollout's data term.
#pragma once

namespace grammar {

// rho(s) = w s sigma^2 / (s + sigma^2) of a squared residual norm s, with w the weight and
// sigma2 = sigma^2: about w s for small errors, at most w sigma^2 for outliers. rho[1] and rho[2]
// are its first and second derivatives in s (Ceres's LossFunction convention).
inline void geman_mcclure(double s, double sigma2, double w, double rho[3]) {
  const double d = s + sigma2;
  rho[0] = w * s * sigma2 / d;
  rho[1] = w * sigma2 * sigma2 / (d * d);
  rho[2] = -2.0 * w * sigma2 * sigma2 / (d * d * d);
}

}  // namespace grammar
