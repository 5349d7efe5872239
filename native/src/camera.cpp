// The pinhole camera (camera.h): default intrinsics from an image size, projection.
#include "grammar/camera.h"

#include <algorithm>
#include <string>

#include "grammar/errors.h"

namespace grammar {

Camera Camera::from_image_size(int width, int height) {
  if (width < 1 || height < 1)
    throw InvalidArgument("image size must be positive, got " + std::to_string(width) + " x " + std::to_string(height));
  Camera c;
  const double f = std::max(width, height);
  c.K << f, 0, 0.5 * width, 0, f, 0.5 * height, 0, 0, 1;
  return c;
}

Eigen::Vector2d Camera::project(const Vec3& world) const {
  const Vec3 q = K * (R * world + t);
  return q.head<2>() / q(2);
}

}  // namespace grammar
