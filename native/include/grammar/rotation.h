// Rotation helpers: axis-angle (the exponential map of SO(3)), rotation matrices, the 6D
// representation, unit quaternions and BVH Euler angles, each with the derivatives the
// optimiser needs. Derivatives are on the tangent space: for R = exp(w), a change dw moves R
// to R * exp(J_r(w) dw), so d(R v)/dw = -R hat(v) J_r(w).
//
//   Mat3 R = exp_so3(Vec3(0.1, -0.2, 0.3));
//   Vec3 w = log_so3(R);                       // back to (0.1, -0.2, 0.3)
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>

namespace grammar {

using Vec3 = Eigen::Vector3d;
using Mat3 = Eigen::Matrix3d;
using Vec6 = Eigen::Matrix<double, 6, 1>;
using Vec4 = Eigen::Vector4d;

// The skew-symmetric matrix with hat(a) * b == a.cross(b).
Mat3 hat(const Vec3& a);

// Rodrigues' formula; exact and smooth at w = 0.
Mat3 exp_so3(const Vec3& w);

// The inverse of exp_so3 with |result| <= pi; stable near 0 and near pi.
Vec3 log_so3(const Mat3& R);

// Right Jacobian of exp_so3: exp(w + dw) ~= exp(w) * exp(J_r(w) dw).
Mat3 right_jacobian_so3(const Vec3& w);
// Its inverse: log(exp(w) * exp(e)) ~= w + J_r^{-1}(w) e.
Mat3 right_jacobian_inverse_so3(const Vec3& w);

// Derivative of exp_so3(w) * v with respect to w (3x3): -exp(w) hat(v) J_r(w).
Mat3 rotate_derivative(const Vec3& w, const Vec3& v);

// The 6D representation (Zhou et al.): the first two columns of R, stacked [c0; c1].
Vec6 matrix_to_rot6d(const Mat3& R);
// Gram-Schmidt back to a rotation. If jacobian is given, it receives d vec(R) / d r (9x6),
// vec() column-major as Eigen stores Mat3.
Mat3 rot6d_to_matrix(const Vec6& r, Eigen::Matrix<double, 9, 6>* jacobian = nullptr);

// Unit quaternions as (w, x, y, z), the order Blender uses.
Vec4 axis_angle_to_quaternion(const Vec3& w);
Vec3 quaternion_to_axis_angle(const Vec4& q);
Mat3 quaternion_to_matrix(const Vec4& q);
Vec4 matrix_to_quaternion(const Mat3& R);  // w >= 0

// Projects a nearly orthonormal matrix onto SO(3) (closest rotation, via SVD).
Mat3 project_to_rotation(const Mat3& M);

// Rotations by angle a about one axis, and their derivatives d/da.
Mat3 rot_x(double a);
Mat3 rot_y(double a);
Mat3 rot_z(double a);
Mat3 rot_x_derivative(double a);
Mat3 rot_y_derivative(double a);
Mat3 rot_z_derivative(double a);

// dL/dw for R = exp_so3(w), from the Euclidean gradient dL/dR: since dR = R hat(J_r(w) dw), it is
// J_r(w)^T vee(M - M^T) with M = R^T dL/dR. R is exp_so3(w), given where the caller has it.
Vec3 axis_angle_gradient(const Vec3& w, const Mat3& R, const Mat3& dR);
inline Vec3 axis_angle_gradient(const Vec3& w, const Mat3& dR) { return axis_angle_gradient(w, exp_so3(w), dR); }

}  // namespace grammar
