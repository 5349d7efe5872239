// A static pinhole camera in OpenCV's axes (x right, y down, z forward from the lens): intrinsics
// K and the pose from world to camera, p_camera = R p_world + t. No lens distortion.
//
//   Camera c = Camera::from_image_size(1920, 1080);   // f = 1920 px, principal point at the centre
//   Eigen::Vector2d uv = c.project(Eigen::Vector3d(0.1, 0.2, 3.0));
#pragma once

#include "grammar/rotation.h"

namespace grammar {

struct Camera {
  Mat3 K = Mat3::Identity();
  Mat3 R = Mat3::Identity();
  Vec3 t = Vec3::Zero();

  // The default intrinsics for an image of width x height pixels when the user gives none: a
  // focal length of the image's larger side (a 53 degree field of view across a landscape
  // image, typical of phone and webcam video) and the principal point at the image's centre.
  static Camera from_image_size(int width, int height);

  // Pixel coordinates of a world point (in front of the camera).
  Eigen::Vector2d project(const Vec3& world) const;
};

}  // namespace grammar
